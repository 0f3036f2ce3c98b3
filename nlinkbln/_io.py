"""Atomic writes: a temporary file beside the target, renamed over it when complete."""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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


def save_figure(fig: Any, path: Path, **kw: Any) -> None:
    """``fig.savefig`` to ``path`` atomically: a kill mid-write leaves the old file or none, never
    a truncated PNG beside a result that says completed."""
    fmt = path.suffix.lstrip(".") or "png"
    write_atomic(Path(path), lambda fh: fig.savefig(fh, format=fmt, **kw))


def write_json(path: Path, doc: Any) -> None:
    """JSON to ``path`` atomically, NaN and infinities written as null (JSON has neither)."""
    import json
    import math

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    text = json.dumps(clean(doc), indent=2, allow_nan=False, default=str) + "\n"
    write_atomic(Path(path), lambda fh: fh.write(text), text=True)


#: The marker a run leaves in its out folder until it ends (a killed run leaves it behind).
IN_PROGRESS = "IN_PROGRESS"
#: The files a run writes into its out folder (their atomic-write temporaries are ``NAME.*.tmp``).
RUN_FILES = ("result.npz", "summary.json", "motion.html", IN_PROGRESS)


def begin_run(folder: Path, what: str) -> None:
    """Mark ``folder`` as holding a run in progress and clear a killed run's temporaries."""
    import re
    import time

    ours = re.compile(r"(" + "|".join(re.escape(n) for n in RUN_FILES) + r"|[\w-]+\.png)(\.[^.]+)?\.tmp")
    for stale in folder.glob("*.tmp"):  # only the temporaries of our own files, never a user's
        if ours.fullmatch(stale.name):
            stale.unlink(missing_ok=True)
    write_atomic(
        folder / IN_PROGRESS, lambda fh: fh.write(f"{what}\nstarted {time.ctime()}, pid {os.getpid()}\n"), text=True
    )


def end_run(folder: Path) -> None:
    """The run in ``folder`` ended (completed, stopped early or interrupted): its files are whole."""
    (folder / IN_PROGRESS).unlink(missing_ok=True)


@contextmanager
def quiet_stderr() -> Iterator[Callable[[], str]]:
    """Capture what C++ code writes to file descriptor 2 (urdfdom's multi-line errors)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lambda: (tmp.seek(0), tmp.read().decode(errors="replace"))[1]
        finally:
            os.dup2(saved, 2)
            os.close(saved)
