"""The hash of the package's own source, on which caches of compiled kernels and of runs key.

It sits low in the package (it imports only :mod:`nlinkbln.robot`, for the built-in URDFs' folder,
when first called): the numba cache (:mod:`nlinkbln._numba_cache`) stamps its kernels with it, and
:mod:`nlinkbln.result` writes it into every result, so neither depends on the other.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

__all__ = ["source_hash"]


@functools.cache
def source_hash() -> str:
    """SHA-256 (16 hex digits) of the package's own source and built-in URDFs.

    It changes with any edit of the code, where the version string does not, so caches of
    runs (``reproduce``, sweeps) key on it.
    """
    from .robot import builtin_urdf_dir

    h = hashlib.sha256()
    pkg = Path(__file__).resolve().parent
    files = sorted(pkg.rglob("*.py")) + sorted(builtin_urdf_dir().glob("*.urdf"))
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]
