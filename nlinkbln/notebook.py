"""Recordings in a notebook: :func:`show` records a result (or its ``result.npz``) and shows it
inline; :meth:`SimulationResult.show <nlinkbln.result.SimulationResult.show>` is the same call on
a result.

In a Jupyter kernel (JupyterLab, Notebook, VS Code, Colab) the self-contained recording is
displayed as a sandboxed ``<iframe srcdoc>`` (:func:`nlinkbln._display.iframe`): no server, no file
beside the notebook, nothing fetched. Above ``max_inline_bytes`` (default
:data:`~nlinkbln._display.MAX_INLINE_BYTES`, 20 MB) the file is kept and offered instead.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from ._recorder import RecordableResult, show_result
from .recording import as_result

__all__ = ["show"]


def show(
    res: RecordableResult | str | os.PathLike[str],
    *,
    out: str | os.PathLike[str] | None = None,
    max_inline_bytes: int | None = None,
    display: Callable[[Any], Any] | None = None,
    **record_options: Any,
) -> None:
    """Record ``res`` (a result or its ``result.npz``) and show it: inline in a notebook, no file
    left (unless ``out`` is given); above ``max_inline_bytes``, or outside a notebook, the file is
    kept (``out``, or a new ``nlinkbln-recording-N.html`` in the working folder) and its path said.

    Args:
        res: What to record.
        out: Where to keep the recording, an ``.html`` file (default: nowhere when it is shown inline).
        max_inline_bytes: The largest recording shown inline [bytes] (default
            :data:`~nlinkbln._display.MAX_INLINE_BYTES`, 20 MB).
        display: Shows HTML (default: IPython's ``display`` in a notebook, none elsewhere).
        record_options: :func:`~nlinkbln.recording.record`'s ``fps``, ``speed``, ``ghost``,
            ``path_line``, ``visual``, ``package_dirs``, ``look``, ``size_budget``.

    Raises:
        ResultFileError: Missing, unreadable or malformed result.
        ConfigurationError: ``max_inline_bytes`` not a whole number >= 0, or a bad record option.
    """
    got, where = as_result(res)
    show_result(got, out=out, max_inline_bytes=max_inline_bytes, display=display, where=where, **record_options)
