"""Headless Chromium driven over the DevTools protocol through a pipe (``--remote-debugging-pipe``:
JSON messages ended by a NUL byte, commands on the child's fd 3, answers on its fd 4), so that no
port is opened and no client library is needed. Used to render a recording's frames for a video
and by the tests that read a page's DOM.

The browser runs in its own process group with a temporary profile, dies with this process on
Linux, and is always stopped when the block ends.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from .exceptions import ConfigurationError, NlinkblnError

__all__ = ["Browser", "BrowserError", "chromium_path", "headless_browser"]

#: Flags of a headless, software-rendered (swiftshader), quiet Chromium.
FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--mute-audio",
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
)


class BrowserError(NlinkblnError):
    """Chromium did not start, did not answer in time, or a page failed."""


def chromium_path() -> str:
    """The Chromium to run: ``NLINKBLN_CHROMIUM``, else ``chromium``, ``chromium-browser`` or
    ``google-chrome`` on the path.

    Raises:
        ConfigurationError: None is found.
    """
    given = os.environ.get("NLINKBLN_CHROMIUM")
    if given:
        if shutil.which(given) is None:
            raise ConfigurationError(f"NLINKBLN_CHROMIUM={given!r:.120} is not an executable; unset it or fix the path")
        return given
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    raise ConfigurationError(
        "rendering a video needs headless Chromium: install it (Debian: apt install chromium) or set NLINKBLN_CHROMIUM"
    )


class Browser:
    """One page of a headless Chromium (see :func:`headless_browser`)."""

    def __init__(self, proc: subprocess.Popen, send_fd: int, recv_fd: int, timeout: float) -> None:
        self._proc, self._send, self._recv, self.timeout = proc, send_fd, recv_fd, timeout
        self._buf = b""
        self._next = 0
        self._events: list[dict[str, Any]] = []
        self._session: str | None = None

    def _message(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._recv], [], [], left)[0]:
                raise BrowserError(f"Chromium did not answer within {self.timeout:g} s")
            chunk = os.read(self._recv, 1 << 20)
            if not chunk:
                raise BrowserError(f"Chromium exited (code {self._proc.poll()})")
            self._buf += chunk
        raw, _, self._buf = self._buf.partition(b"\0")
        return json.loads(raw)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """Send a DevTools command (to the page once one is open) and return its result.

        Raises:
            BrowserError: No answer within ``timeout``, or the command failed.
        """
        self._next += 1
        msg: dict[str, Any] = {"id": self._next, "method": method, "params": params}
        if self._session is not None and not method.startswith("Target."):
            msg["sessionId"] = self._session
        data = json.dumps(msg).encode() + b"\0"
        while data:
            data = data[os.write(self._send, data) :]
        deadline = time.monotonic() + self.timeout
        while True:
            got = self._message(deadline)
            if got.get("id") == self._next:
                if "error" in got:
                    raise BrowserError(f"Chromium: {method} failed: {got['error'].get('message', got['error'])!s:.200}")
                return got.get("result", {})
            if "method" in got:
                self._events.append(got)

    def wait_event(self, method: str) -> dict[str, Any]:
        """The next event ``method`` (one that came already, or the next to come)."""
        deadline = time.monotonic() + self.timeout
        while True:
            for i, ev in enumerate(self._events):
                if ev.get("method") == method:
                    return self._events.pop(i)
            got = self._message(deadline)
            if "method" in got:
                self._events.append(got)

    def open(self, url: str, width: int, height: int) -> None:
        """Open ``url`` in a page of ``width`` x ``height`` CSS pixels and wait for its load."""
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self._session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        self.call("Page.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        self.call("Page.navigate", url=url)
        self.wait_event("Page.loadEventFired")

    def evaluate(self, expression: str, *, await_promise: bool = False) -> Any:
        """The value of a JavaScript expression in the page.

        Raises:
            BrowserError: The expression threw.
        """
        got = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=await_promise)
        if "exceptionDetails" in got:
            text = got["exceptionDetails"].get("exception", {}).get("description") or got["exceptionDetails"]
            raise BrowserError(f"the page's script failed: {text!s:.300}")
        return got.get("result", {}).get("value")

    def kill(self) -> None:
        """Stop the browser now: a call waiting on it (in another thread) fails at once."""
        if self._proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._proc.pid, signal.SIGTERM)

    def screenshot(self, fmt: str = "png", quality: int = 92) -> bytes:
        """The page as it is drawn now, as a PNG (``fmt="png"``) or a JPEG of ``quality``."""
        import base64

        extra = {"quality": quality} if fmt == "jpeg" else {}
        got = self.call("Page.captureScreenshot", format=fmt, optimizeForSpeed=True, **extra)
        return base64.b64decode(got["data"])


def _preexec(child_in: int, child_out: int) -> Any:
    """Put the pipe's ends on fds 3 and 4 in the child; on Linux the child dies with this process."""
    prctl = None
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            prctl = ctypes.CDLL(None, use_errno=True).prctl
        except (OSError, AttributeError):
            prctl = None

    def run() -> None:
        a, b = os.dup(child_in), os.dup(child_out)  # never clobbered by the first dup2
        os.dup2(a, 3)
        os.dup2(b, 4)
        os.set_inheritable(3, True)  # dup2 onto itself (a == 3) keeps close-on-exec
        os.set_inheritable(4, True)
        if prctl is not None:
            prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG

    return run


@contextmanager
def headless_browser(timeout: float = 60.0) -> Iterator[Browser]:
    """A headless Chromium for the block (see :class:`Browser`), always stopped at its end.

    Raises:
        ConfigurationError: No Chromium is installed.
        BrowserError: It does not start or answer within ``timeout`` seconds.
    """
    exe = chromium_path()
    profile = tempfile.mkdtemp(prefix="nlinkbln-chromium-")
    to_child, from_us = os.pipe()
    to_us, from_child = os.pipe()
    try:
        proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            close_fds=False,  # fds 3 and 4 are made in the child; the parent's other fds are close-on-exec
            start_new_session=True,
            preexec_fn=_preexec(to_child, from_child),  # noqa: PLW1509 - dup2 and prctl, no Python objects
        )
    except OSError as exc:
        shutil.rmtree(profile, ignore_errors=True)
        for fd in (to_child, from_us, to_us, from_child):
            os.close(fd)
        raise BrowserError(f"cannot start {exe}: {exc.strerror}") from None
    os.close(to_child)
    os.close(from_child)
    try:
        yield Browser(proc, from_us, to_us, timeout)
    finally:
        os.close(from_us)
        os.close(to_us)
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
        shutil.rmtree(profile, ignore_errors=True)
