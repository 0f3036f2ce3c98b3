"""Atomic writes: a temporary file beside the target, renamed over it when complete."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def umask() -> int:
    """The process's umask (read by setting it and restoring it at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: Path, write: Callable[[IO[Any]], object], *, text: bool = False) -> None:
    """Call ``write(fh)`` on a temporary file beside ``path``, then rename it to ``path``.

    The file gets the mode an ordinary ``open()`` would give (0666 less the umask; mkstemp's
    own is 0600), and an interrupted write leaves no half-written target and no temporary.
    """
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~umask())
        if text:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                write(fh)
        else:
            with os.fdopen(fd, "wb") as fb:
                write(fb)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
