"""Where numba caches the compiled kernels, and the one-time "compiling" notice.

Imported by the package ``__init__`` before numba, because numba reads ``NUMBA_CACHE_DIR``
when it is first imported.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, MutableMapping
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def user_cache_dir(env: MutableMapping[str, str] = os.environ) -> Path:
    """``$XDG_CACHE_HOME/nlinkbln`` (default ``~/.cache/nlinkbln``)."""
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nlinkbln"


def choose_cache_dir(
    env: MutableMapping[str, str] = os.environ,
    package_dir: Path = PACKAGE_DIR,
    writable: Callable[[Path], bool] = lambda p: os.access(p, os.W_OK),
) -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to the user cache folder when it is unset and the package is read-only.

    numba caches beside the source (``__pycache__``) by default; an installation the user
    cannot write (a system site-packages) would then compile on every run. Returns the folder
    set, or None when nothing was changed.
    """
    if env.get("NUMBA_CACHE_DIR"):
        return None
    pycache = package_dir / "__pycache__"
    if writable(pycache if pycache.exists() else package_dir):
        return None
    folder = str(user_cache_dir(env) / "numba")
    env["NUMBA_CACHE_DIR"] = folder
    return folder


def cache_root() -> Path:
    """The folder numba writes its cache into for this package."""
    d = os.environ.get("NUMBA_CACHE_DIR")
    return Path(d) if d else PACKAGE_DIR / "__pycache__"


_announced = False


def announce_compilation() -> Callable[[], None]:
    """Say once on a TTY that the kernels are being compiled, when this source has no cache yet.

    Returns the function to call when compilation is done (it writes the marker that keeps
    later runs quiet).
    """
    global _announced
    from .result import source_hash

    marker = cache_root() / f"nlinkbln-{source_hash()}.compiled"
    if _announced or marker.exists():
        return lambda: None
    _announced = True
    if sys.stderr.isatty():
        print(
            f"nlinkbln: compiling the kernels (once for this version, about 10 s; cached in {cache_root()})",
            file=sys.stderr,
        )

    def done() -> None:
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.touch()
        except OSError:
            pass

    return done
