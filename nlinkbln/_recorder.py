"""The recorder behind :mod:`nlinkbln.recording` and :meth:`SimulationResult.show
<nlinkbln.result.SimulationResult.show>`: a result as one self-contained meshcat HTML animation,
a video of it, or the animation shown in a notebook.

It reads from a result only what :class:`RecordableResult` names (duck typing), and imports no
:mod:`nlinkbln.result`: that module's ``show()`` imports this one, and :mod:`nlinkbln.recording`
(which also takes the path of a ``result.npz``) imports both.

A meshcat server is started on free local ports, waited for with a timeout, and always
stopped (also on errors, Ctrl-C, SIGTERM and SIGHUP; on Linux it also dies with the process
that started it, whatever ends that process). Pinocchio's MeshcatVisualizer loads the robot's
visual model; its placements, computed by Pinocchio at each frame, are written into a meshcat
animation. The page is then written by this module: the viewer's script, the scene's commands
applied one after the other in order and the animation last (meshcat's own ``static_html``
replays them through concurrent ``fetch`` calls, so the animation could bind to objects that
were replaced after it: the ghost stood still), and the title escaped.

What the page embeds is checked (:mod:`nlinkbln.meshes`): only files from the URDF's folder and
the package folders given, and only meshes and images.
"""

from __future__ import annotations

import base64
import contextlib
import html as html_lib
import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ._checks import output_file
from ._io import write_atomic
from .exceptions import ConfigurationError, NlinkblnError, ResultFileError
from .meshes import RecordingWarning

__all__ = [
    "CAMERAS",
    "MAX_FRAMES",
    "MAX_KEYFRAMES",
    "SIZE_BUDGET",
    "Look",
    "RecordableResult",
    "RecordingError",
    "RecordingWarning",
    "meshcat_server",
    "page_of",
    "record_result",
    "show_result",
]


class RecordableResult(Protocol):
    """What a recording reads from a result (a :class:`~nlinkbln.result.SimulationResult` has it
    all, and a crafted object may too): ``t`` (m,), ``q`` and ``qd`` (m, n), and ``config``, a
    table naming the robot (``config["plant"]["robot"]``, with ``locked_joints``, ``xacro_args``,
    ``package_dirs`` when set). The timeline panel also plots ``e1``, ``tau``, ``dq``, and the
    limits of ``bounds()``, ``effort_limits()``, ``velocity_limits()`` where the object has them;
    ``joint_names`` names the joints."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    config: dict[str, Any]


SERVER_TIMEOUT = 20.0
_GHOST_RGBA = (0.55, 0.8, 1.0, 0.3)
#: Budgets checked before the frames are computed: frames, and frames x drawn objects.
MAX_FRAMES = 20_000
MAX_KEYFRAMES = 1_000_000


class RecordingError(NlinkblnError):
    """The meshcat server or the scene could not be set up."""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _child_env() -> dict[str, str]:
    """The environment of a child Python: no working folder on its path (``PYTHONSAFEPATH``, and
    no relative or working-folder entry of ``PYTHONPATH``), so that a ``meshcat.py`` or
    ``zmq.py`` lying in the folder the user works in is not what the child imports."""
    env = dict(os.environ)
    env["PYTHONSAFEPATH"] = "1"
    cwd = os.path.realpath(os.getcwd())
    keep = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if os.path.isabs(p) and os.path.realpath(p) != cwd]
    if keep:
        env["PYTHONPATH"] = os.pathsep.join(keep)
    else:
        env.pop("PYTHONPATH", None)
    return env


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` asking Linux to send the child SIGTERM when its parent dies
    (PR_SET_PDEATHSIG), or None elsewhere. libc is looked up before the fork."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def preexec() -> None:
        prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before the request took effect
            os._exit(1)

    return preexec


@contextmanager
def meshcat_server(timeout: float = SERVER_TIMEOUT) -> Iterator[str]:
    """Run a meshcat ZMQ server on a free loopback port; yield its zmq URL; always stop it.

    The server runs with a clean path (``python -P``, from ``/``); it is stopped when the block
    ends, on SIGTERM and SIGHUP sent to this process (then handled as they were before), and on
    Linux also when this process dies.

    Raises:
        RecordingError: The server did not report ready within ``timeout`` seconds.
    """
    url = f"tcp://127.0.0.1:{_free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-P", "-u", "-m", "meshcat.servers.zmqserver", "--zmq-url", url],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        cwd=os.path.abspath(os.sep),
        env=_child_env(),
        preexec_fn=_die_with_parent(),  # noqa: PLW1509 - a prctl call, no Python objects touched
    )
    try:
        with _stop_on_signals(proc):
            _wait_ready(proc, timeout)
            yield url
    finally:
        _stop(proc)


@contextmanager
def _stop_on_signals(proc: subprocess.Popen) -> Iterator[None]:
    """While the block runs (main thread only): SIGTERM and SIGHUP stop the server first, then do
    what they did before (the default: end this process by that signal; a handler: run it).
    A signal that was ignored stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved: dict[int, Any] = {}

    def handler(signum: int, frame: Any) -> None:
        old = saved.get(signum, signal.SIG_DFL)
        if callable(old):
            old(signum, frame)  # a handler that raises ends the block, and the block stops the server
            return
        _stop(proc)
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)

    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is None:
            continue
        old = signal.getsignal(sig)
        if old is signal.SIG_IGN or old is None:
            continue
        saved[sig] = old
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in saved.items():
            signal.signal(sig, old)


def _wait_ready(proc: subprocess.Popen, timeout: float) -> None:
    import selectors

    sel = selectors.DefaultSelector()
    assert proc.stdout is not None
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    seen = b""
    try:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RecordingError(
                    f"the meshcat server exited with code {proc.returncode}: "
                    f"{seen.decode(errors='replace').strip()[-300:]!r}"
                )
            if sel.select(timeout=0.1):
                chunk = os.read(proc.stdout.fileno(), 4096)  # unbuffered: select sees every byte
                seen += chunk
                if b"web_url=" in seen:
                    return
        raise RecordingError(f"the meshcat server did not start within {timeout:g} s")
    finally:
        sel.close()


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()


def _checked(res: RecordableResult, where: str) -> RecordableResult:
    """The result, its arrays and the configuration entries a recording reads checked: one
    :class:`ResultFileError` line for a crafted or damaged file, never a traceback later."""
    t, q, qd = (getattr(res, name, None) for name in ("t", "q", "qd"))
    for name, a, ndim in (("t", t, 1), ("q", q, 2), ("qd", qd, 2)):
        if not isinstance(a, np.ndarray) or a.ndim != ndim or a.dtype.kind not in "fiu":
            shape = getattr(a, "shape", None)
            dtype = getattr(a, "dtype", type(a).__name__)
            raise ResultFileError(f"{where}: {name} must be a {ndim}-D array of numbers, got shape {shape} of {dtype}")
    if t.size == 0:
        raise ResultFileError(f"{where}: the result holds no samples")
    if q.shape[1] == 0 or q.shape != qd.shape or q.shape[0] != t.size:
        raise ResultFileError(f"{where}: q {q.shape} and qd {qd.shape} must both be (len(t) = {t.size}, joints)")
    for name, a in (("t", t), ("q", q), ("qd", qd)):
        if not np.all(np.isfinite(a)):
            raise ResultFileError(f"{where}: {name} holds non-finite values")
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ResultFileError(f"{where}: the time axis t is not sorted")
    cfg = getattr(res, "config", None)
    plant = cfg.get("plant") if isinstance(cfg, dict) else None
    if not isinstance(plant, dict):
        raise ResultFileError(f"{where}: the result does not name its robot (config.plant is missing)")
    spec, locked = plant.get("robot"), plant.get("locked_joints") or {}
    if not spec or not isinstance(spec, str):
        raise ResultFileError(f"{where}: the result does not name its robot (config.plant.robot is missing)")
    if not isinstance(locked, (dict, list)) or not all(isinstance(k, str) for k in locked):
        raise ResultFileError(f"{where}: config.plant.locked_joints must be joint names, got {locked!r:.80}")
    if isinstance(locked, dict) and not all(isinstance(v, (int, float)) for v in locked.values()):
        raise ResultFileError(f"{where}: config.plant.locked_joints must map joint names to positions")
    return res


def _robot_of(result: RecordableResult) -> Any:
    from .robot import load_robot

    plant = result.config["plant"]
    spec = plant["robot"]
    try:
        return load_robot(
            spec,
            locked_joints=plant.get("locked_joints") or {},
            xacro_args=_strings(plant.get("xacro_args"), "config.plant.xacro_args"),
            package_dirs=_strings(plant.get("package_dirs"), "config.plant.package_dirs"),
        )
    except NlinkblnError as exc:
        raise ResultFileError(f"the result's robot {spec!r} cannot be loaded: {exc}") from None


def _strings(v: Any, where: str) -> tuple[str, ...]:
    """A result's list of strings (xacro arguments, package folders), checked."""
    if v is None:
        return ()
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
        raise ResultFileError(f"{where} must be a list of strings, got {v!r:.80}")
    return tuple(v)


def _frames(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Sample indices of the frames: one per 1/fps of playback, i.e. speed/fps of sim time.

    Raises:
        ConfigurationError: More than :data:`MAX_FRAMES` frames (checked before they are made).
    """
    span = float(t[-1] - t[0])
    want = span / speed * fps + 1.0
    if not np.isfinite(want) or want > MAX_FRAMES:
        raise ConfigurationError(
            f"{span:.6g} s of motion at {fps:g} fps and speed {speed:g} makes {want:.3g} frames, beyond the budget "
            f"of {MAX_FRAMES}; lower fps (--fps) or raise speed (--speed)"
        )
    count = max(1, int(np.floor(want - 1.0 + 1e-9)) + 1)
    times = t[0] + np.arange(count) * speed / fps
    return np.clip(np.searchsorted(t, times - 1e-12), 0, t.size - 1)


#: A recording larger than this warns before it is written (``size_budget``) [bytes].
SIZE_BUDGET = 32 << 20
#: Camera directions (world frame, z up) of ``camera``: from where the camera looks at the motion.
CAMERAS = {
    "default": (0.35, -1.0, 0.45),
    "front": (1.0, 0.0, 0.2),
    "side": (0.0, -1.0, 0.2),
    "top": (0.0, -1e-3, 1.0),
    "iso": (1.0, -1.0, 1.0),
}
#: What ``record`` writes, by the suffix of ``out``.
VIDEO_SUFFIXES = (".mp4", ".webm", ".gif")


@dataclass(frozen=True)
class Look:
    """How a recording looks: the camera's direction (a key of :data:`CAMERAS`), the background
    colour (a matplotlib colour: ``"white"``, ``"#202020"``; None: meshcat's gradient), whether each
    link's frame is drawn as axes (x red, y green, z blue), and whether the timeline panel is drawn.

    Raises:
        ConfigurationError: An unknown camera or a colour matplotlib does not read.
    """

    camera: str = "default"
    background: str | None = None
    frames: bool = False
    panel: bool = True

    def __post_init__(self) -> None:
        if self.camera not in CAMERAS:
            raise ConfigurationError(f"camera must be one of {', '.join(CAMERAS)}, got {self.camera!r:.80}")
        if self.background is not None:
            self.background_rgb()

    def background_rgb(self) -> tuple[float, float, float] | None:
        """The background as (r, g, b) in [0, 1], or None for meshcat's own."""
        if self.background is None:
            return None
        from matplotlib.colors import to_rgb

        try:
            return tuple(float(c) for c in to_rgb(self.background))  # type: ignore[return-value]
        except (ValueError, TypeError):
            raise ConfigurationError(
                f"background must be a colour name or #rrggbb, got {self.background!r:.80}"
            ) from None


def page_of(
    res: RecordableResult,
    *,
    fps: float = 30.0,
    speed: float = 1.0,
    ghost: bool = True,
    path_line: bool = True,
    visual: str = "auto",
    package_dirs: Sequence[str | os.PathLike[str]] = (),
    look: Look = Look(),
    timeout: float = SERVER_TIMEOUT,
    where: str = "the result",
) -> str:
    """The recording of ``res`` as one self-contained HTML page (a string): what
    :func:`record_result` writes, with the same arguments (see there)."""
    return _build(res, where, fps, speed, ghost, path_line, visual, package_dirs, look, timeout)[0]


def record_result(
    res: RecordableResult,
    out: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    speed: float = 1.0,
    ghost: bool = True,
    path_line: bool = True,
    visual: str = "auto",
    package_dirs: Sequence[str | os.PathLike[str]] = (),
    look: Look = Look(),
    size_budget: int = SIZE_BUDGET,
    progress: bool = False,
    timeout: float = SERVER_TIMEOUT,
    size: tuple[int, int] | str | None = None,
    where: str = "the result",
) -> dict[str, Any]:
    """Write ``out``, the recording of ``res`` (see :func:`nlinkbln.recording.record`, which
    takes the same arguments and also the path of a ``result.npz``); ``where`` names the result
    in error messages."""
    t0 = time.perf_counter()
    out = Path(output_file("out", out))
    suffix = out.suffix.lower()
    if suffix not in (".html", ".htm", *VIDEO_SUFFIXES):
        raise ConfigurationError(
            f"out must end in .html, {', '.join(VIDEO_SUFFIXES)}, got {str(out)!r:.120}; name the file by what it is"
        )
    if suffix in VIDEO_SUFFIXES:
        from .video import VIDEO_SIZE, check_encoder, check_size

        size = check_size(VIDEO_SIZE if size is None else size)  # before the work, in one line
        check_encoder(suffix)
    elif size is not None:
        raise ConfigurationError(
            f"size is a video's (.mp4, .webm, .gif); {out.name} is an HTML page that fills its window"
        )
    html, info = _build(res, where, fps, speed, ghost, path_line, visual, package_dirs, look, timeout)
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix in VIDEO_SUFFIXES:
        from .video import render_video

        info.update(render_video(html, out, fps=fps, frames=info["frames"], progress=progress, size=size))
    else:
        _check_size(len(html.encode()), size_budget, out)
        write_atomic(out, lambda fh: fh.write(html), text=True)
    info["bytes"] = out.stat().st_size
    info["seconds"] = time.perf_counter() - t0
    if suffix in VIDEO_SUFFIXES:
        return info
    from ._display import Recording

    return Recording(out, info)


def _in_notebook() -> bool:
    """True in a Jupyter kernel (JupyterLab, Notebook, VS Code, Colab), where HTML is drawn."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    return shell is not None and hasattr(shell, "kernel")


def show_result(
    res: RecordableResult,
    *,
    out: str | os.PathLike[str] | None = None,
    max_inline_bytes: int | None = None,
    display: Callable[[Any], Any] | None = None,
    where: str = "the result",
    **record_options: Any,
) -> None:
    """Record ``res`` and show it: inline in a notebook, no file left (unless ``out`` is given);
    above ``max_inline_bytes``, or outside a notebook, the file is kept (``out``, or a new
    ``nlinkbln-recording-N.html`` in the working folder), offered as a link and its path said.
    What :meth:`SimulationResult.show <nlinkbln.result.SimulationResult.show>` and
    :func:`nlinkbln.notebook.show` do (see there).

    Raises:
        ConfigurationError: ``max_inline_bytes`` not a whole number >= 0, or a bad record option.
    """
    from ._display import MAX_INLINE_BYTES, iframe, offer

    limit = MAX_INLINE_BYTES if max_inline_bytes is None else max_inline_bytes
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 0:
        raise ConfigurationError(f"max_inline_bytes must be a whole number of bytes >= 0, got {max_inline_bytes!r}")
    if "size" in record_options or "progress" in record_options:
        raise ConfigurationError("show draws the HTML recording: size and progress are a video's (use record)")
    if display is None and _in_notebook():
        from IPython.display import display
    with tempfile.TemporaryDirectory(prefix="nlinkbln-show-") as tmp:
        target = Path(out) if out is not None else Path(tmp) / "motion.html"
        if target.suffix.lower() not in (".html", ".htm"):
            raise ConfigurationError(f"out must end in .html (show draws the HTML recording), got {str(target)!r:.120}")
        record_result(res, target, where=where, **record_options)
        size = target.stat().st_size
        if display is not None and size <= limit:
            display(_Inline(iframe(target.read_text(encoding="utf-8"))))
            return
        if out is None:
            target = _keep(target)
    if display is not None:
        display(_Inline(offer(target, size, limit)))
    else:
        print(f"recording written to {target} ({size / 1e6:.1f} MB); open it in a browser")


def _keep(tmp_file: Path) -> Path:
    """Move a recording out of its temporary folder to a new name in the working folder."""
    k = 1
    while (Path.cwd() / f"nlinkbln-recording-{k}.html").exists():
        k += 1
    dest = Path.cwd() / f"nlinkbln-recording-{k}.html"
    shutil.move(str(tmp_file), dest)
    return dest


class _Inline:
    """Ready HTML for IPython's ``display``."""

    def __init__(self, markup: str):
        self.markup = markup

    def _repr_html_(self) -> str:
        """The markup, as given."""
        return self.markup

    def __repr__(self) -> str:
        """What a terminal prints: not the page."""
        return "<nlinkbln recording (HTML; shown in a notebook)>"


def _check_size(nbytes: int, budget: int, out: Path) -> None:
    """A :class:`RecordingWarning` (before writing) when the page is beyond its size budget."""
    if nbytes > budget:
        warnings.warn(
            f"{out}: the recording is {nbytes / 1e6:.1f} MB, beyond its size budget of {budget / 1e6:.1f} MB "
            "(size_budget); to make it smaller: --no-ghost, a lower --fps, or --visual skeleton",
            RecordingWarning,
            stacklevel=3,
        )


def _build(
    res: RecordableResult, where: str, fps: float, speed: float, ghost: bool, path_line: bool, visual: str,
    package_dirs: Sequence[str | os.PathLike[str]], look: Look, timeout: float,
) -> tuple[str, dict[str, Any]]:  # fmt: skip
    """(the page, {"frames", "visual", "fallback_links"}): every check before the work."""
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise ConfigurationError(f"fps must be > 0, got {fps!r}")
    if not (isinstance(speed, (int, float)) and np.isfinite(speed) and speed > 0):
        raise ConfigurationError(f"speed must be > 0, got {speed!r}")
    if not isinstance(look, Look):
        raise ConfigurationError(f"look must be a nlinkbln.recording.Look, got {type(look).__name__}")
    res = _checked(res, where)
    idx = _frames(res.t, fps, speed)  # the budget before the robot is loaded
    robot = _robot_of(res)
    if robot.n != res.q.shape[1]:
        raise ResultFileError(f"the result has {res.q.shape[1]} joints but robot {robot.source!r} has {robot.n}")
    from .meshes import visual_model

    model, vmodel = visual_model(robot, visual, package_dirs, own=False)  # a result file's folders are not trusted
    missing = robot.fallback_links
    drawn = "skeleton" if visual == "skeleton" or not any(o.meshPath for o in vmodel.geometryObjects) else "meshes"
    nodes = vmodel.ngeoms * (2 if ghost else 1) + (model.nframes if look.frames else 0)
    if len(idx) * max(nodes, 1) > MAX_KEYFRAMES:
        raise ConfigurationError(
            f"{len(idx)} frames of {nodes} objects make {len(idx) * nodes} keyframes, beyond the budget of "
            f"{MAX_KEYFRAMES}; lower fps (--fps), raise speed (--speed) or drop the ghost (--no-ghost)"
        )
    q_pin = np.array([robot.to_pinocchio(q) for q in res.q[idx]])
    qd_pin = np.array([robot.to_pinocchio(q) for q in res.qd[idx]])
    lines = task_space_lines(res, robot) if path_line else []
    static = _scene(model, vmodel, q_pin, qd_pin, fps=fps, ghost=ghost, path_line=path_line, look=look,
                    timeout=timeout, lines=lines)  # fmt: skip
    label = res.config.get("label", "run")
    panel = ""
    if look.panel:
        from ._timeline import panel_html

        t_last = float(res.t[0] + (len(idx) - 1) * speed / fps)
        panel = panel_html(res, t0=float(res.t[0]), t1=max(t_last, float(res.t[-1])), speed=speed, fps=fps)
    page = _page(static, f"nlinkbln: {label if isinstance(label, str) else 'run'} on {robot.source}", panel)
    return page, {"frames": int(len(idx)), "visual": drawn, "fallback_links": missing}


def _scene(
    model: Any, vmodel: Any, q_pin: np.ndarray, qd_pin: np.ndarray, *, fps: float, ghost: bool, path_line: bool,
    look: Look, timeout: float, lines: Sequence[tuple[str, np.ndarray, int, float]] = (),
) -> str:  # fmt: skip
    """The meshcat server's static page of the robot, its ghost, the paths, the link frames and the
    animation."""
    import meshcat
    import meshcat.animation
    import meshcat.geometry as g
    import meshcat.transformations as tf
    from pinocchio.visualize import MeshcatVisualizer

    with meshcat_server(timeout) as url:
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the server URL
            vis = meshcat.Visualizer(zmq_url=url)
        vis.window.zmq_socket.setsockopt(__import__("zmq").RCVTIMEO, int(timeout * 1000))
        try:
            viz = MeshcatVisualizer(model, None, vmodel)
            viz.initViewer(viewer=vis)
            viz.loadViewerModel(rootNodeName="robot")
            ghost_viz = None
            if ghost:
                ghost_viz = _ghost_visualizer(model, vmodel.copy())
                ghost_viz.initViewer(viewer=vis)
                ghost_viz.loadViewerModel(rootNodeName="desired", visual_color=list(_GHOST_RGBA))
            centre, radius, tip, tip_d = _extent(model, vmodel, q_pin, qd_pin)
            if path_line:
                vis["paths/actual"].set_object(
                    g.Line(g.PointsGeometry(tip.T), g.LineBasicMaterial(color=0xE8731A, linewidth=2))
                )
                vis["paths/desired"].set_object(
                    g.Line(g.PointsGeometry(tip_d.T), g.LineBasicMaterial(color=0x7FB2E5, linewidth=1))
                )
            for name, pts, color, width in lines:  # a task-space path and its frame's trace
                vis[f"paths/{name}"].set_object(
                    g.Line(g.PointsGeometry(pts.T), g.LineBasicMaterial(color=color, linewidth=width))
                )
            _frame_camera(vis, centre, radius, tf, look)
            axes = _link_frames(model, q_pin) if look.frames else {}
            for name in axes:
                vis[f"frames/{name}"].set_object(g.triad(0.12 * radius))
            anim = meshcat.animation.Animation(default_framerate=fps)
            for k in range(len(q_pin)):
                with anim.at_frame(vis, k) as frame:
                    for v, q in ((viz, q_pin[k]), (ghost_viz, qd_pin[k])):
                        if v is None:
                            continue
                        v.viewer = frame
                        v.display(q)
                        v.viewer = vis
                    for name, placements in axes.items():
                        frame[f"frames/{name}"].set_transform(placements[k])
            for name, placements in axes.items():
                vis[f"frames/{name}"].set_transform(placements[0])
            viz.display(q_pin[0])
            if ghost_viz is not None:
                ghost_viz.display(qd_pin[0])
            vis.set_animation(anim, play=True, repetitions=1)
            return str(vis.static_html())
        except NlinkblnError:
            raise
        except Exception as exc:
            raise RecordingError(f"could not build the meshcat scene: {type(exc).__name__}: {exc!s:.300}") from None
        finally:
            vis.window.zmq_socket.close(linger=0)


def task_space_lines(res: RecordableResult, robot: Any) -> list[tuple[str, np.ndarray, int, float]]:
    """The lines a task-space run draws: ``task_path``, the path itself (green, over one period or
    the run), and ``task_frame``, its frame's actual trace (red), each (name, (N, 3) points, colour,
    width); none for a joint-space reference (or a path that cannot be rebuilt from the result)."""
    from ._serial import from_plain
    from .taskspace import TaskPath, frame_positions

    plain = (res.config.get("experiment") or {}).get("reference") if isinstance(res.config, dict) else None
    try:
        ref = from_plain(plain, where="result.config.experiment.reference") if isinstance(plain, dict) else None
        if not isinstance(ref, TaskPath) or not res.t.size:
            return []
        ref = ref.for_robot(robot)
        span = min(float(res.t[-1]), ref.extent(robot.n) or float(res.t[-1]))
        path = ref.desired_positions(np.linspace(0.0, span, 600))
        every = max(1, res.t.size // 3000)
        trace = frame_positions(robot, ref.frame, res.q[::every])
    except NlinkblnError:
        return []
    return [("task_path", path, 0x2CA02C, 2.0), ("task_frame", trace, 0xD62728, 2.0)]


def _ghost_visualizer(model: Any, vmodel: Any) -> Any:
    """A MeshcatVisualizer whose every object takes the colour it is loaded with, DAE meshes too.

    Pinocchio sends a DAE as a mesh *file object*, which the browser draws with the file's own
    materials whatever colour is asked (the ghost of ur5 was opaque); the ghost's DAEs are sent
    as mesh *geometry* instead (their textures removed), which takes the ghost's translucent
    material as STL and OBJ meshes do.
    """
    import meshcat.geometry as g
    from pinocchio.visualize import MeshcatVisualizer

    class GhostVisualizer(MeshcatVisualizer):  # type: ignore[misc]
        def loadMeshFromFile(self, geometry_object: Any) -> Any:  # noqa: N802 - Pinocchio's name
            path = Path(geometry_object.meshPath)
            if path.suffix.lower() == ".dae":
                return g.MeshGeometry(_untextured_dae(path), "dae")
            return super().loadMeshFromFile(geometry_object)

    return GhostVisualizer(model, None, vmodel)


def _untextured_dae(path: Path) -> str:
    """The DAE's text without its images: the file's own text when it has none (an empty
    ``library_images`` is no image), as the robot's copy sends it, so that the page stores the mesh
    once for both."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(path.read_bytes())
    ns = root.tag[1:].partition("}")[0] if root.tag.startswith("{") else ""
    if ns:
        ET.register_namespace("", ns)
    found = False
    for parent in list(root.iter()):
        for child in list(parent):
            if isinstance(child.tag, str) and child.tag.rpartition("}")[2] == "library_images":
                parent.remove(child)
                found = found or len(child) > 0
    if not found:
        with path.open() as fh:  # as Pinocchio reads it (text mode: the same newlines)
            return fh.read()
    return ET.tostring(root, encoding="unicode")


def _link_frames(model: Any, q_pin: np.ndarray) -> dict[str, list[np.ndarray]]:
    """The world placements (4 x 4) at each frame of every moving link's body frame, by a
    scene name made of its index (a link's name is shown only as data, never as a path)."""
    import pinocchio as pin

    data = model.createData()
    bodies = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY and f.parentJoint > 0]
    out: dict[str, list[np.ndarray]] = {f"link{i}": [] for i in bodies}
    for q in q_pin:
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        for i in bodies:
            out[f"link{i}"].append(data.oMf[i].homogeneous.copy())
    return out


def _corners(obj: Any) -> np.ndarray:
    """The 8 corners (8, 3) of a geometry object's box in its own frame (its origin when the
    geometry cannot tell its extent)."""
    try:
        obj.geometry.computeLocalAABB()
        lo = np.asarray(obj.geometry.aabb_local.min_, dtype=float) * obj.meshScale
        hi = np.asarray(obj.geometry.aabb_local.max_, dtype=float) * obj.meshScale
    except Exception:  # a geometry without a local box (none of Pinocchio's own)
        return np.zeros((1, 3))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return np.zeros((1, 3))
    return np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])


def _extent(
    model: Any, vmodel: Any, q_pin: np.ndarray, qd_pin: np.ndarray
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Centre and radius of what the motion sweeps (each visual's box, meshes and the skeleton's
    capsules and ellipsoids alike, at every frame), and the tip paths.

    The tip is the last visual of the outermost moving body (the paper arm's end mass, a
    flange or hand for the example robots).
    """
    import pinocchio as pin

    data = model.createData()
    gdata = vmodel.createData()
    corners = [_corners(o) for o in vmodel.geometryObjects]
    tip_gid = (
        max(range(vmodel.ngeoms), key=lambda i: (vmodel.geometryObjects[i].parentJoint, i)) if vmodel.ngeoms else None
    )
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    tip: list[np.ndarray] = []
    tip_d: list[np.ndarray] = []
    for qs, store in ((q_pin, tip), (qd_pin, tip_d)):
        for q in qs:
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacements(model, data)
            pin.updateGeometryPlacements(model, data, vmodel, gdata)
            pts = [data.oMf[i].translation[None, :] for i in range(model.nframes)]
            for i, c in enumerate(corners):
                m = gdata.oMg[i]
                pts.append(c @ m.rotation.T + m.translation)
            allp = np.concatenate(pts)
            lo, hi = np.minimum(lo, allp.min(axis=0)), np.maximum(hi, allp.max(axis=0))
            store.append(
                gdata.oMg[tip_gid].translation.copy()
                if tip_gid is not None
                else data.oMf[model.nframes - 1].translation.copy()
            )
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) * 1.05 + 0.02
    return centre, radius, np.array(tip), np.array(tip_d)


def _frame_camera(vis: Any, centre: np.ndarray, radius: float, tf: Any, look: Look) -> None:
    """Aim the camera (``look.camera``'s direction) at the robot so it fills a good part of the
    first frame, and set the background.

    meshcat-python's camera orbits the origin (it has no set_target), so the scene's roots
    are shifted to put the motion's centre there instead. The camera stands outside the sphere
    around everything the motion sweeps (meshcat's camera sees 75 degrees vertically).
    """
    for root in ("robot", "desired", "paths", "frames"):
        vis[root].set_transform(tf.translation_matrix(-centre))
    # the camera node is in meshcat's Y-up frame: world (x, y, z) -> (x, z, -y)
    d = radius / np.sin(np.radians(37.5)) * 1.05
    direction = np.array(CAMERAS[look.camera], dtype=float)
    direction = direction / np.linalg.norm(direction) * d
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", [float(direction[0]), float(direction[2]), float(-direction[1])]
    )
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    rgb = look.background_rgb()
    if rgb is not None:
        vis["/Background"].set_property("top_color", list(rgb))
        vis["/Background"].set_property("bottom_color", list(rgb))


_COMMAND = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)')
#: Strings and byte strings of a command at least this long are stored once per page (by content).
BLOB_BYTES = 1024


def _blobs_of(obj: Any, found: list[bytes]) -> None:
    """The long byte strings (mesh files, texture data, arrays) of a decoded command, in the order
    msgpack writes them."""
    import umsgpack

    if isinstance(obj, dict):
        for k, v in obj.items():
            _blobs_of(k, found)
            _blobs_of(v, found)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _blobs_of(v, found)
    elif isinstance(obj, umsgpack.Ext):
        _blobs_of(obj.data, found)
    elif isinstance(obj, str) and len(obj) >= BLOB_BYTES:
        found.append(obj.encode("utf-8"))
    elif isinstance(obj, bytes) and len(obj) >= BLOB_BYTES:
        found.append(obj)


def _deduplicated(commands: list[bytes]) -> dict[str, list[Any]]:
    """The scene as ``{"blobs": [base64], "commands": [[base64 or blob index, ...]]}``: each
    command's bytes cut around its long strings, each distinct string stored once (the ghost's and
    the robot's copy of a mesh, a mesh several links use). The animation goes last."""
    import hashlib

    import umsgpack

    decoded = [(raw, umsgpack.unpackb(raw)) for raw in commands]
    decoded.sort(key=lambda c: isinstance(c[1], dict) and c[1].get("type") == "set_animation")
    index: dict[bytes, int] = {}
    blobs: list[str] = []
    out: list[list[Any]] = []
    for raw, obj in decoded:
        found: list[bytes] = []
        _blobs_of(obj, found)
        parts: list[Any] = []
        pos = 0
        for blob in found:
            at = raw.find(blob, pos)
            if at < 0:
                continue
            key = hashlib.sha256(blob).digest()
            if key not in index:
                index[key] = len(blobs)
                blobs.append(base64.b64encode(blob).decode())
            parts += [base64.b64encode(raw[pos:at]).decode(), index[key]]
            pos = at + len(blob)
        parts.append(base64.b64encode(raw[pos:]).decode())
        out.append(parts)
    return {"blobs": blobs, "commands": out}


_PLAYER = r"""
var viewer = (function () {
  // motion.html#video (the video renderer's page): WebGL without multisampling, which costs a
  // software rasteriser (SwiftShader) 2-3 times the frame; the viewer's own renderer otherwise
  var pane = document.getElementById("meshcat-pane");
  if (!/(?:^#|&)video(?:&|$)/.test(window.location.hash)) return new MeshCat.Viewer(pane);
  var three = MeshCat.THREE, gl = new three.WebGLRenderer({ antialias: false, alpha: true });
  gl.shadowMap.enabled = true;
  gl.shadowMap.type = three.PCFSoftShadowMap;
  pane.appendChild(gl.domElement);
  return new MeshCat.Viewer(pane, true, gl);
})();
(function () {
  var pane = document.getElementById("meshcat-pane");
  var own = viewer.set_3d_pane_size.bind(viewer);
  viewer.set_3d_pane_size = function (w, h) {  // the pane's size, not the window's (the panel is below)
    own(w === undefined ? pane.offsetWidth : w, h === undefined ? pane.offsetHeight : h);
  };
  viewer.set_3d_pane_size();
  function bytes(b64) {
    var raw = atob(b64), out = new Uint8Array(raw.length);
    for (var k = 0; k < raw.length; k++) out[k] = raw.charCodeAt(k);
    return out;
  }
  var scene = JSON.parse(document.getElementById("nlinkbln-scene").textContent);
  var blobs = scene.blobs.map(bytes);
  for (var i = 0; i < scene.commands.length; i++) {
    var parts = scene.commands[i].map(function (p) { return typeof p === "number" ? blobs[p] : bytes(p); });
    var size = parts.reduce(function (s, p) { return s + p.length; }, 0), cmd = new Uint8Array(size), at = 0;
    for (var j = 0; j < parts.length; j++) { cmd.set(parts[j], at); at += parts[j].length; }
    viewer.handle_command_bytearray(cmd);
  }
})();
"""

_FRAGMENT = r"""
(function () {
  // motion.html#t=1.5 opens the recording paused at t = 1.5 s of playback; &still hides the controls
  var at = /(?:^#|&)t=([0-9]*\.?[0-9]+)/.exec(window.location.hash);
  if (at) {
    viewer.animator.pause();
    viewer.animator.seek(parseFloat(at[1]));
  }
  if (/(?:^#|&)still(?:&|$)/.test(window.location.hash)) document.body.classList.add("nlb-still");
})();
"""


def _page(static: str, title: str, panel: str = "") -> str:
    """The page: meshcat's viewer, the scene's commands applied in order (the animation last,
    once every object it moves exists) and synchronously, each long string stored once, the
    timeline panel (``panel``, markup from :func:`nlinkbln._timeline.panel_html`), the title
    escaped."""
    import json

    import meshcat

    from ._timeline import panel_script, panel_style

    viewer_js = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")
    commands = [base64.b64decode(c) for c in _COMMAND.findall(static)]
    if not commands:
        raise RecordingError("the meshcat server's page holds no scene commands (an unknown meshcat version?)")
    scene = json.dumps(_deduplicated(commands), separators=(",", ":"))  # base64 and integers: no markup
    style = panel_style() if panel else "#meshcat-pane { height: 100vh; }"
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{html_lib.escape(title, quote=True)}</title>
<style>body {{ margin: 0; overflow: hidden; }} #meshcat-pane {{ width: 100vw; overflow: hidden; }}
.nlb-still .dg {{ display: none !important; }}{style}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{viewer_js}
</script>
{panel}
<script id="nlinkbln-scene" type="application/json">{scene}</script>
<script>{_PLAYER}{panel_script()}{_FRAGMENT}</script>
</body>
</html>
"""
