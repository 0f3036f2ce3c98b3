"""A recording as a video, made without a display: the recording's page is opened in headless
Chromium (:mod:`nlinkbln._chromium`), paused at each frame's time (``window.nlinkbln.seek``),
screenshot, and the frames (JPEG) are piped into ffmpeg.

The encoder is the ffmpeg of the ``imageio-ffmpeg`` wheel (``pip install "nlinkbln[video]"``):
a pip dependency, no root, the same build (with libx264 and libvpx) on every machine and in CI.
An ``ffmpeg`` on the path (Debian's package) is used when the wheel is not installed.

A frame at time t is the page's own drawing at t: the same as a screenshot of
``motion.html#t=...&still`` (``still``: the page without meshcat's control panel), drawn without
WebGL's multisampling (``#video``), which a software rasteriser pays for at every frame.

Where a frame's time goes (20 s ur5 with its ghost, 960 x 540, SwiftShader): drawing the 290 000
triangles of the robot and its two-pass translucent ghost (2/3 of it), then the screenshot (the
page composited, read back, JPEG); the seek and ffmpeg are a few per cent. Multisampling tripled
the drawing; several Chromiums (one per core, at most :data:`MAX_RENDERERS`) draw alternate
frames at once, as one page's drawing is mostly one thread.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from .exceptions import ConfigurationError, NlinkblnError

__all__ = ["VIDEO_SIZE", "VideoError", "check_encoder", "check_size", "encoder_path", "render_video"]


class VideoError(NlinkblnError):
    """Chromium or ffmpeg failed while a video was rendered."""


#: Width and height of a video [pixels] (even, as H.264's 4:2:0 needs); ``--size`` chooses another.
VIDEO_SIZE = (960, 540)
#: The largest width and height of a video [pixels].
MAX_SIZE = (3840, 2160)
#: At most this many Chromiums render one video at once (one per core; each holds the page).
MAX_RENDERERS = 4
#: Frames per renderer at the least: a short video is not worth a second Chromium's start.
FRAMES_PER_RENDERER = 60

#: Quality of the frames Chromium hands to ffmpeg (JPEG: a third faster than PNG here, and the
#: video's codec is lossy after it anyway).
JPEG_QUALITY = 92

#: ffmpeg's output options per suffix: H.264 (yuv420p plays everywhere), VP9, a palette GIF.
_CODECS = {
    ".mp4": ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-preset", "veryfast", "-crf", "18", "-movflags", "+faststart"],
    ".webm": "-c:v libvpx-vp9 -pix_fmt yuv420p -b:v 0 -crf 33 -deadline realtime -cpu-used 8 -row-mt 1".split(),
    ".gif": ["-vf", "scale=640:-2:flags=lanczos,split[a][b];[a]palettegen=stats_mode=diff[p];[b][p]paletteuse"],
}
_ENCODERS = {".mp4": "libx264", ".webm": "libvpx-vp9", ".gif": "gif"}


def encoder_path() -> tuple[str, str]:
    """(ffmpeg's path, where it came from: ``"imageio-ffmpeg"`` or ``"PATH"``).

    Raises:
        ConfigurationError: Neither the wheel nor an ffmpeg on the path is there.
    """
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe(), "imageio-ffmpeg"
    except (ImportError, RuntimeError):
        pass
    found = shutil.which("ffmpeg")
    if found:
        return found, "PATH"
    raise ConfigurationError(
        'a video needs ffmpeg: pip install "nlinkbln[video]" (the imageio-ffmpeg wheel) or apt install ffmpeg; '
        "or write .html"
    )


def check_encoder(suffix: str) -> str:
    """The ffmpeg to use for a ``suffix`` video, checked before any work (it has the codec, and a
    Chromium is installed).

    Raises:
        ConfigurationError: No ffmpeg, an ffmpeg without the codec, or no Chromium.
    """
    from ._chromium import chromium_path

    if suffix not in _CODECS:
        raise ConfigurationError(f"a video ends in {', '.join(_CODECS)}, got {suffix!r}")
    exe, _ = encoder_path()
    try:
        listed = subprocess.run([exe, "-hide_banner", "-encoders"], capture_output=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ConfigurationError(f"{exe} does not run ({exc}); reinstall imageio-ffmpeg or ffmpeg") from None
    if f" {_ENCODERS[suffix]} ".encode() not in listed:
        raise ConfigurationError(f"{exe} has no {_ENCODERS[suffix]} encoder for {suffix}; install a full ffmpeg")
    chromium_path()
    return exe


def check_size(size: Any) -> tuple[int, int]:
    """``size`` as (width, height) in pixels, checked: two even whole numbers from 16 to
    :data:`MAX_SIZE` (a ``"WxH"`` string is read too).

    Raises:
        ConfigurationError: Anything else.
    """
    got = size
    if isinstance(size, str):
        parts = size.lower().replace(" ", "").split("x")
        size = tuple(int(p) for p in parts) if len(parts) == 2 and all(p.isdigit() for p in parts) else None
    ok = (
        isinstance(size, (tuple, list))
        and len(size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v % 2 == 0 for v in size)
        and 16 <= size[0] <= MAX_SIZE[0]
        and 16 <= size[1] <= MAX_SIZE[1]
    )
    if not ok:
        raise ConfigurationError(
            f"size must be WIDTHxHEIGHT in even pixels from 16x16 to {MAX_SIZE[0]}x{MAX_SIZE[1]} (e.g. 960x540), "
            f"got {got!r:.80}"
        )
    return int(size[0]), int(size[1])


def render_video(
    html: str, out: Path, *, fps: float, frames: int, progress: bool = False, size: Any = VIDEO_SIZE,
    timeout: float = 120.0, renderers: int | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Write ``out`` (its suffix: .mp4, .webm or .gif): ``frames`` frames of the page ``html`` (a
    recording, :func:`nlinkbln.recording.recording_html`) at ``fps``, frame k at playback time
    k / fps, ``size`` (width, height) pixels. Written to a temporary file that is then renamed.

    ``renderers`` Chromiums draw alternate frames at once (default: one per core, at most
    :data:`MAX_RENDERERS`, and one per :data:`FRAMES_PER_RENDERER` frames).

    Returns:
        ``{"encoder", "video_frames", "html_bytes", "size", "renderers"}``.

    Raises:
        ConfigurationError: A bad ``size`` or ``renderers``, or no encoder.
        VideoError: Chromium or ffmpeg failed.
    """
    from ._chromium import BrowserError

    suffix = out.suffix.lower()
    size = check_size(size)
    count = _renderers(frames) if renderers is None else renderers
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ConfigurationError(f"renderers must be a whole number >= 1, got {renderers!r}")
    exe = check_encoder(suffix)
    _, source = encoder_path()
    with tempfile.TemporaryDirectory(prefix="nlinkbln-video-") as tmp:
        page = Path(tmp) / "motion.html"
        page.write_text(html, encoding="utf-8")
        part = out.with_name(f".{out.name}.part{os.getpid()}{suffix}")
        cmd = [exe, "-hide_banner", "-loglevel", "error", "-y", "-f", "image2pipe", "-framerate", f"{fps:g}",
               "-c:v", "mjpeg", "-i", "-", *_CODECS[suffix], "-r", f"{fps:g}", str(part)]  # fmt: skip
        enc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        try:
            made = _frames(page.as_uri() + "#still&video", size, [k / fps for k in range(frames)], timeout, count)
            with contextlib.closing(made):  # the renderers stop at once when this loop ends early
                for jpeg in _bar(made, frames, progress):
                    assert enc.stdin is not None
                    enc.stdin.write(jpeg)
            err = enc.communicate(timeout=600)[1]
        except (BrowserError, BrokenPipeError, subprocess.TimeoutExpired) as exc:
            enc.kill()
            enc.wait()
            part.unlink(missing_ok=True)
            why = enc.stderr.read().decode(errors="replace").strip()[-300:] if enc.stderr else ""
            raise VideoError(f"could not render {out.name}: {exc} {why}".strip()) from None
        except BaseException:
            enc.kill()
            enc.wait()
            part.unlink(missing_ok=True)
            raise
        if enc.returncode != 0:
            part.unlink(missing_ok=True)
            raise VideoError(f"ffmpeg failed on {out.name}: {err.decode(errors='replace').strip()[-300:]}")
        os.replace(part, out)
    return {"encoder": f"ffmpeg ({source})", "video_frames": frames, "html_bytes": len(html.encode()),
            "size": size, "renderers": count}  # fmt: skip


def _renderers(frames: int) -> int:
    """How many Chromiums render ``frames`` frames: one per core this process may use, at most
    :data:`MAX_RENDERERS`, and at most one per :data:`FRAMES_PER_RENDERER` frames."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, MAX_RENDERERS, frames // FRAMES_PER_RENDERER))


def _frames(uri: str, size: tuple[int, int], times: Sequence[float], timeout: float, count: int) -> Iterator[bytes]:
    """The page ``uri`` as JPEG frames at playback ``times``, in order: ``count`` headless
    Chromiums render at once, frame k by renderer k mod count.

    The browsers are started here, one after the other, before their threads (a fork while
    other threads run may deadlock the child), and so die with this thread (PR_SET_PDEATHSIG).
    Ended early (an error, Ctrl-C), the browsers are stopped at once, so that no thread waits on one."""
    from ._chromium import headless_browser

    with contextlib.ExitStack() as stack:
        browsers = [stack.enter_context(headless_browser(timeout)) for _ in range(count)]
        line = _Line()
        threads = [
            threading.Thread(target=_render, args=(line, b, uri, size, times, i, count), name=f"nlinkbln-video-{i}")
            for i, b in enumerate(browsers)
        ]
        for th in threads:
            th.start()
        taken = 0
        try:
            for k in range(len(times)):
                yield line.take(k)
                taken += 1
        finally:
            line.stop()
            if taken < len(times):
                for b in browsers:
                    b.kill()
            for th in threads:
                th.join()


def _render(line: _Line, browser: Any, uri: str, size: tuple[int, int], times: Sequence[float], first: int,
            step: int) -> None:  # fmt: skip
    """One renderer's thread: frames ``first``, ``first + step``, ... of ``times`` into ``line``."""
    try:
        browser.open(uri, *size)
        browser.evaluate(_READY, await_promise=True)
        for k in range(first, len(times), step):
            if not line.claim(k):
                return
            browser.evaluate(f"nlinkbln.seekPlayback({times[k]!r})", await_promise=True)
            line.put(k, browser.screenshot("jpeg", quality=JPEG_QUALITY))
    except BaseException as exc:  # handed to the consumer, raised there
        line.fail(exc)


class _Line:
    """Frames from several renderers handed on in order; a renderer waits while it is
    :data:`AHEAD` frames ahead of the consumer (memory stays bounded)."""

    AHEAD = 48

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._ready: dict[int, bytes] = {}
        self._next = 0
        self._error: BaseException | None = None
        self._stopped = False

    def claim(self, k: int) -> bool:
        """Wait until frame ``k`` may be rendered; False once the line is stopped."""
        with self._cond:
            while not self._stopped and k - self._next >= self.AHEAD:
                self._cond.wait()
            return not self._stopped

    def put(self, k: int, frame: bytes) -> None:
        """Frame ``k`` is ready."""
        with self._cond:
            self._ready[k] = frame
            self._cond.notify_all()

    def fail(self, exc: BaseException) -> None:
        """A renderer failed: the consumer raises ``exc`` (the first one) at its next frame."""
        with self._cond:
            if self._error is None and not self._stopped:
                self._error = exc
            self._cond.notify_all()

    def take(self, k: int) -> bytes:
        """Frame ``k``, once it is ready.

        Raises:
            BaseException: What a renderer raised.
        """
        with self._cond:
            while k not in self._ready and self._error is None:
                self._cond.wait()
            if self._error is not None:
                raise self._error
            self._next = k + 1
            self._cond.notify_all()
            return self._ready.pop(k)

    def stop(self) -> None:
        """No more frames are taken: the renderers end at their next frame."""
        with self._cond:
            self._stopped = True
            self._cond.notify_all()


# waits until the page's scene is loaded and the viewer has drawn once
_READY = """new Promise(function (done) {
  function ready() {
    if (window.nlinkbln && window.viewer) requestAnimationFrame(function () { requestAnimationFrame(done); });
    else setTimeout(ready, 20);
  }
  ready();
})"""


def _bar(items: Iterator[bytes], frames: int, progress: bool) -> Iterator[bytes]:
    """``items`` (``frames`` of them), with a progress bar when ``progress``."""
    if not progress:
        return items
    from tqdm import tqdm

    return tqdm(items, total=frames, desc="frames", unit="frame", leave=False, dynamic_ncols=True)
