"""Headless recordings: a result (or its saved ``result.npz``) as one self-contained meshcat HTML
animation with its timeline panel, or a video of it (``.mp4``, ``.webm``, ``.gif``; see
:mod:`nlinkbln.video`).

The work is done by :mod:`nlinkbln._recorder`, on anything that has what a recording reads from
a result (:class:`~nlinkbln._recorder.RecordableResult`); this module adds the path of a result
file, loaded and checked. :meth:`SimulationResult.show <nlinkbln.result.SimulationResult.show>`
shows a recording in a notebook.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from ._recorder import (
    CAMERAS,
    MAX_FRAMES,
    MAX_KEYFRAMES,
    SERVER_TIMEOUT,
    SIZE_BUDGET,
    VIDEO_SUFFIXES,
    Look,
    RecordableResult,
    RecordingError,
    meshcat_server,
    page_of,
    record_result,
    task_space_lines,
)
from .exceptions import ConfigurationError, NlinkblnError, ResultFileError
from .meshes import RecordingWarning
from .result import SimulationResult

__all__ = [
    "CAMERAS",
    "MAX_FRAMES",
    "MAX_KEYFRAMES",
    "SIZE_BUDGET",
    "VIDEO_SUFFIXES",
    "Look",
    "RecordableResult",
    "RecordingError",
    "RecordingWarning",
    "as_result",
    "meshcat_server",
    "record",
    "recording_html",
    "task_space_lines",
]

#: The default look (meshcat's camera and background, the panel, no link frames).
_LOOK = Look()


def as_result(result: Any) -> tuple[RecordableResult, str]:
    """(the result, how messages name it): a :class:`SimulationResult` (or an object with a
    result's arrays, :class:`~nlinkbln._recorder.RecordableResult`) as it is, or the path of a
    ``result.npz``, loaded.

    Raises:
        ResultFileError: The file is missing, unreadable or not a result.
        ConfigurationError: ``result`` is neither a result nor a path.
    """
    if not isinstance(result, (str, os.PathLike)):
        if all(hasattr(result, name) for name in ("t", "q", "qd", "config")):
            return result, "the result"
        raise ConfigurationError(
            f"result must be a SimulationResult or the path of its result.npz, got {type(result).__name__}"
        )
    try:
        res = SimulationResult.load(result)
    except NlinkblnError:
        raise
    except Exception as exc:  # a crafted file the loader does not check: keys of the wrong kind
        raise ResultFileError(
            f"{result} is not a readable nlinkbln result ({type(exc).__name__}: {exc!s:.200})"
        ) from None
    if not isinstance(res.config, dict):
        raise ResultFileError(f"{result}: its config is not a table")
    return res, str(result)


def recording_html(
    result: str | os.PathLike[str] | RecordableResult,
    *,
    fps: float = 30.0,
    speed: float = 1.0,
    ghost: bool = True,
    path_line: bool = True,
    visual: str = "auto",
    package_dirs: Sequence[str | os.PathLike[str]] = (),
    look: Look = _LOOK,
    timeout: float = SERVER_TIMEOUT,
) -> str:
    """The recording of ``result`` as one self-contained HTML page (a string): what
    :func:`record` writes, with the same arguments (see there). For a notebook's display."""
    res, where = as_result(result)
    return page_of(res, fps=fps, speed=speed, ghost=ghost, path_line=path_line, visual=visual,
                   package_dirs=package_dirs, look=look, timeout=timeout, where=where)  # fmt: skip


def record(
    result: str | os.PathLike[str] | RecordableResult,
    out: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    speed: float = 1.0,
    ghost: bool = True,
    path_line: bool = True,
    visual: str = "auto",
    package_dirs: Sequence[str | os.PathLike[str]] = (),
    look: Look = _LOOK,
    size_budget: int = SIZE_BUDGET,
    progress: bool = False,
    timeout: float = SERVER_TIMEOUT,
    size: tuple[int, int] | str | None = None,
) -> dict[str, Any]:
    """Write ``out``: the result's motion as a meshcat animation (``.html``) or a video rendered
    from it in headless Chromium (``.mp4``, ``.webm``, ``.gif``; see :mod:`nlinkbln.video`).

    The page plays on its own, with the timeline panel under the 3D view (``look.panel``);
    ``motion.html#t=1.5`` opens it paused at t = 1.5 s of playback. Each mesh is stored once
    however many objects draw it (the ghost, repeated links).

    Args:
        result: A :class:`SimulationResult` or the path of its ``result.npz``.
        out: The file to write (atomically); its suffix says what it is.
        fps: Frames per second of the animation (the result is down-sampled to it) and of a video.
        speed: Playback speed; 1 plays at real time, 0.5 at half speed.
        ghost: Draw the desired pose q_d as a translucent copy of the robot, moving with q_d.
        path_line: Draw the end effector's path (solid) and its desired path (light).
        visual: ``"auto"`` (the URDF's meshes, or the skeleton drawn from the model when some
            are missing), ``"meshes"`` or ``"skeleton"``; see :meth:`RobotModel.visual_model
            <nlinkbln.robot.RobotModel.visual_model>`.
        package_dirs: Folders to search for ``package://`` meshes, from which files may be
            embedded besides the URDF's folder (see :func:`nlinkbln.meshes.embed_roots`).
        look: Camera, background, link frames and panel (:class:`Look`).
        size_budget: An HTML page larger than this [bytes] is written after a
            :class:`RecordingWarning` saying how to make it smaller.
        progress: Show a progress bar over a video's frames.
        timeout: Seconds to wait for the meshcat server.
        size: A video's (width, height) in pixels, or ``"WxH"`` (default
            :data:`nlinkbln.video.VIDEO_SIZE`, 960 x 540); an HTML page fills its window.

    Returns:
        ``{"frames", "bytes", "seconds", "visual", "fallback_links"}``: ``visual`` is what was
        drawn (``"meshes"``, some links perhaps as the skeleton, or ``"skeleton"``),
        ``fallback_links`` the links drawn as the skeleton because their meshes were missing,
        unreadable or not allowed (each of the latter also named in a :class:`RecordingWarning`);
        a video adds ``"encoder"``, ``"html_bytes"``, ``"size"`` and ``"renderers"``. For an
        HTML page it is a :class:`~nlinkbln._display.Recording`: that dict, the file's ``path``,
        and in a notebook the recording itself, inline.

    Raises:
        ResultFileError: Missing, unreadable or malformed result, or its robot cannot be found.
        ConfigurationError: fps or speed not > 0, more frames than the budgets allow, an unknown
            suffix, a bad video size, or no video encoder.
        RobotModelError: The meshes to embed are beyond their budget.
        RecordingError: The meshcat server failed.
        nlinkbln.video.VideoError: Chromium or ffmpeg failed (a video).
    """
    res, where = as_result(result)
    return record_result(
        res, out, fps=fps, speed=speed, ghost=ghost, path_line=path_line, visual=visual, package_dirs=package_dirs,
        look=look, size_budget=size_budget, progress=progress, timeout=timeout, size=size, where=where,
    )  # fmt: skip
