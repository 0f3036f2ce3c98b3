"""Issue 31, the recording half: the timeline panel, each mesh stored once, video without a
display, camera and look."""

from __future__ import annotations

import base64
import io
import os
import re
import shutil
import signal
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_recording import HOSTILE, HOSTILE_IMG, _arm, _commands, _crafted_result, _dump_dom, _scene_json

import nlinkbln as nb
from nlinkbln._timeline import panel_html
from nlinkbln.cli import RECORD_CAMERAS, main
from nlinkbln.exceptions import ConfigurationError
from nlinkbln.recording import CAMERAS, Look, RecordingWarning, record, recording_html

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")


def _ffmpeg() -> str | None:
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


needs_ffmpeg = pytest.mark.skipif(_ffmpeg() is None, reason="needs ffmpeg (pip install 'nlinkbln[video]')")


def _swing(robot: str | Path, n: int, duration: float, m: int = 0, **config: object) -> nb.SimulationResult:
    """A crafted motion: every joint swings by 0.8 rad at 0.5 Hz, q_d a little ahead of q."""
    m = m or int(duration * 100) + 1
    t = np.linspace(0.0, duration, m)
    q = 0.8 * np.sin(np.pi * t)[:, None] * np.ones(n)
    qd = 0.8 * np.sin(np.pi * (t + 0.05))[:, None] * np.ones(n)
    return _crafted_result(robot, q, qd, t, **config)


def _polylines(markup: str) -> list[list[np.ndarray]]:
    """Per plot, each curve's points (k, 2) as the SVG holds them (x = t, y = -value)."""
    plots = re.findall(r'<div class="nlb-plot">(.*?)</svg></div>', markup, re.S)
    out = []
    for p in plots:
        curves = re.findall(r'<polyline class="nlb-curve" points="([^"]*)"', p)
        out.append([np.array([[float(v) for v in xy.split(",")] for xy in c.split()]) for c in curves])
    return out


def _strings(obj: object) -> list[str]:
    """Every string inside a decoded command."""
    if isinstance(obj, dict):
        return [s for v in obj.values() for s in _strings(v)]
    if isinstance(obj, (list, tuple)):
        return [s for v in obj for s in _strings(v)]
    return [obj] if isinstance(obj, str) else []


def _titles(markup: str) -> list[str]:
    import html

    return [html.unescape(x) for x in re.findall(r"<div class=\"nlb-title\">([^<]*)<", markup)]


# ---------------------------------------------------------------- the panel's curves
def test_the_panel_plots_e1_over_b_tau_over_its_limit_and_dq_over_v_max() -> None:
    n, t = 2, np.linspace(0.0, 1.0, 11)
    e1 = np.column_stack([0.05 * np.sin(3 * t), -0.15 * t])
    q = np.zeros((t.size, n))
    r = _crafted_result("paper-2dof", q, q - e1, t)
    r.bound = np.array([0.1, 0.2])
    r.tau = np.column_stack([4.0 * t, -30.0 * t])
    r.dq = np.column_stack([1.5 * t, 7.0 * t])
    r.config["plant"].update(effort_limits=[10.0, None], saturation=True)
    r.config["velocity_limit"] = [2.0, None]
    markup = panel_html(r, t0=0.0, t1=1.0, speed=1.0, fps=30.0)
    assert _titles(markup) == ["e1 / b ", "tau / effort limit ", "q' / v_max "]
    (e1_plot, tau_plot, dq_plot) = _polylines(markup)
    assert len(e1_plot) == 2 and len(tau_plot) == 1 and len(dq_plot) == 1  # joints without a limit are left out
    for i in range(2):
        np.testing.assert_allclose(e1_plot[i][:, 0], t, atol=1e-9)
        np.testing.assert_allclose(-e1_plot[i][:, 1], e1[:, i] / r.bound[i], atol=1e-3)
    np.testing.assert_allclose(-tau_plot[0][:, 1], 4.0 * t / 10.0, atol=1e-3)
    np.testing.assert_allclose(-dq_plot[0][:, 1], 1.5 * t / 2.0, atol=1e-3)
    r.config.pop("velocity_limit")  # a run without velocity limits has no q' plot
    assert len(_polylines(panel_html(r, t0=0.0, t1=1.0, speed=1.0, fps=30.0))) == 2


def test_the_panel_plots_e1_against_moving_bounds_side_by_side() -> None:
    """The joint-limit barrier's bounds -k_a(t) < e1 < k_b(t): e1 over the side it is on."""
    t = np.linspace(0.0, 1.0, 21)
    e1 = (0.3 * np.sin(2 * np.pi * t))[:, None]
    r = _crafted_result("paper-2dof", np.zeros((t.size, 2)), np.zeros((t.size, 2)), t)
    r.e1 = np.column_stack([e1[:, 0], e1[:, 0]])
    r.ka = np.column_stack([0.5 + t, 0.5 + t])
    r.kb = np.column_stack([2.0 - t, 2.0 - t])
    (e1_plot,) = _polylines(panel_html(r, t0=0.0, t1=1.0, speed=1.0, fps=30.0))
    want = np.where(r.e1[:, 0] > 0, r.e1[:, 0] / r.kb[:, 0], r.e1[:, 0] / r.ka[:, 0])
    np.testing.assert_allclose(-e1_plot[0][:, 1], want, atol=1e-3)
    assert "moving bound" in panel_html(r, t0=0.0, t1=1.0, speed=1.0, fps=30.0)


def test_the_panel_escapes_joint_names(tmp_path: Path) -> None:
    """Issue 34.2 in the panel: a joint named as markup is text in the legend."""
    r = _swing("paper-2dof", 2, 0.2)
    r.joint_names = [HOSTILE, HOSTILE_IMG]
    html = recording_html(r, ghost=False)
    legend = re.search(r'<div class="nlb-legend">(.*?)</div>', html, re.S).group(1)
    assert "&lt;/title&gt;&lt;script&gt;" in legend and "&lt;img src=x" in legend
    assert "<script>document" not in html and "<img src=x" not in html
    if CHROMIUM is not None:
        (tmp_path / "names.html").write_text(html)
        dom = _dump_dom(tmp_path / "names.html")
        assert 'id="nlinkbln-panel"' in dom and "data-pwned=" not in dom.replace("data-pwned','", "")


# ---------------------------------------------------------------- the cursor and scrubbing, in Chromium
@pytest.fixture(scope="module")
def six_seconds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("panel") / "six.html"
    record(_swing("paper-2dof", 2, 6.0), out, ghost=False)
    return out


def _cursor_time(browser: object) -> dict:
    """Where the first cursor is drawn, read from its box on the page, as sim time."""
    return browser.evaluate(  # type: ignore[attr-defined]
        """(function () {
          var svg = document.querySelector(".nlb-svg"), c = document.getElementById("nlb-cursor-0");
          var s = svg.getBoundingClientRect(), r = c.getBoundingClientRect();
          var t0 = nlinkbln.t0, t1 = nlinkbln.t1;
          return {cursor: t0 + (r.left + r.width / 2 - s.left) / s.width * (t1 - t0), width: s.width,
                  animation: Math.max.apply(null, viewer.animator.actions.map(function (a) { return a.time; }))};
        })()"""
    )


_FRAMES = "new Promise(function (done) { var k = 0; (function f() { if (++k > %d) done(); else requestAnimationFrame(f); })(); })"


@pytest.mark.browser
@needs_chromium
def test_the_cursor_follows_the_animation_to_5_s(six_seconds: Path) -> None:
    """The animation is moved to t = 5 s with meshcat's own animator; the cursor's drawn position
    (its box in the DOM) reads 5 s within one frame (1/30 s), and while the animation plays it
    stays within one frame of the animation's time."""
    from nlinkbln._chromium import headless_browser

    with headless_browser() as browser:
        browser.open(six_seconds.resolve().as_uri(), 900, 600)
        browser.evaluate("new Promise(function (d) { (function w() { window.nlinkbln ? d() : setTimeout(w, 20); })(); })",
                         await_promise=True)  # fmt: skip
        browser.evaluate("viewer.animator.pause(); viewer.animator.seek(5.0)")
        browser.evaluate(_FRAMES % 2, await_promise=True)
        at = _cursor_time(browser)
        assert at["width"] > 100 and abs(at["animation"] - 5.0) < 1e-9, at
        assert abs(at["cursor"] - 5.0) <= 1 / 30, at
        browser.evaluate("viewer.animator.seek(1.0); viewer.animator.play()")
        browser.evaluate(_FRAMES % 10, await_promise=True)
        playing = _cursor_time(browser)
        assert playing["animation"] > 1.0 and abs(playing["cursor"] - playing["animation"]) <= 1 / 30, playing
    print(f"cursor at {at['cursor']:.4f} s for the animation at 5 s; playing: {playing}")


@pytest.mark.browser
@needs_chromium
def test_the_page_opened_at_t_5_draws_the_cursor_at_5_s(six_seconds: Path) -> None:
    link = six_seconds.with_name("six-5.html")
    link.write_bytes(six_seconds.read_bytes())
    profile = tempfile.mkdtemp()
    try:
        cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--use-angle=swiftshader", "--no-first-run", f"--user-data-dir={profile}",
               "--virtual-time-budget=3000", "--dump-dom", link.resolve().as_uri() + "#t=5"]  # fmt: skip
        dom = subprocess.run(cmd, capture_output=True, timeout=120, start_new_session=True).stdout.decode()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    xs = [float(x) for x in re.findall(r'<line class="nlb-cursor" id="nlb-cursor-\d" x1="([^"]+)"', dom)]
    assert len(xs) == 1 and abs(xs[0] - 5.0) <= 1 / 30, xs  # one plot: e1/b (no limits in a crafted result)


@pytest.mark.browser
@needs_chromium
def test_scrubbing_the_plot_moves_the_robot(six_seconds: Path) -> None:
    """Pressing at 25 % of the plot and dragging to 75 % seeks the animation to 1.5 s and then to
    4.5 s: the robot's moving parts stand where the animation puts them at those times."""
    from nlinkbln._chromium import headless_browser

    pose = """(function () {
      var out = [];
      viewer.scene.updateMatrixWorld(true);
      viewer.scene.traverse(function (o) { if (o.isMesh) out.push(o.matrixWorld.elements.slice(12, 15)); });
      return out;
    })()"""
    with headless_browser() as browser:
        browser.open(six_seconds.resolve().as_uri(), 900, 600)
        browser.evaluate("new Promise(function (d) { (function w() { window.nlinkbln ? d() : setTimeout(w, 20); })(); })",
                         await_promise=True)  # fmt: skip
        box = browser.evaluate("(function () { var r = document.querySelector('.nlb-svg').getBoundingClientRect();"
                               " return [r.left, r.top, r.width, r.height]; })()")  # fmt: skip
        x = lambda f: box[0] + f * box[2]  # noqa: E731
        y = box[1] + box[3] / 2
        browser.call(
            "Input.dispatchMouseEvent", type="mousePressed", x=x(0.25), y=y, button="left", buttons=1, clickCount=1
        )
        browser.evaluate(_FRAMES % 2, await_promise=True)
        early, early_pose = browser.evaluate("nlinkbln.time()"), browser.evaluate(pose)
        browser.call("Input.dispatchMouseEvent", type="mouseMoved", x=x(0.75), y=y, button="left", buttons=1)
        browser.call(
            "Input.dispatchMouseEvent", type="mouseReleased", x=x(0.75), y=y, button="left", buttons=0, clickCount=1
        )
        browser.evaluate(_FRAMES % 2, await_promise=True)
        late, late_pose = browser.evaluate("nlinkbln.time()"), browser.evaluate(pose)
        playing = browser.evaluate("viewer.animator.playing")
        browser.evaluate("viewer.animator.seek(1.5)")
        want_early = browser.evaluate(pose)
    assert abs(early - 1.5) < 0.02 and abs(late - 4.5) < 0.02 and playing is False, (early, late, playing)
    a, b, w = np.array(early_pose), np.array(late_pose), np.array(want_early)
    assert np.abs(a - b).max() > 0.05  # the arm moved between the two scrubbed times
    np.testing.assert_allclose(a, w, atol=1e-6)  # to where the animation itself puts it


# ---------------------------------------------------------------- small files
def test_each_mesh_is_stored_once_for_the_ghost_and_repeated_links(tmp_path: Path) -> None:
    """Two links drawing the same DAE, and the ghost drawing both again: four objects, one copy
    of the mesh in the page (there were four)."""
    urdf = _arm(tmp_path / "arm", fore_mesh="meshes/upper.dae")
    dae = (tmp_path / "arm" / "meshes" / "upper.dae").read_bytes()
    record(_swing(urdf, 2, 0.3), tmp_path / "m.html", path_line=False)
    html = (tmp_path / "m.html").read_text()
    daes = [s for c in _commands(html) if c["type"] == "set_object" for s in _strings(c) if "<COLLADA" in s[:300]]
    assert len(daes) == 4 and len(set(daes)) == 1  # the robot's two links and the ghost's, one mesh
    text = daes[0].encode()
    assert b"<library_geometries" in text and dae.count(b"<triangles") == text.count(b"<triangles")
    mid = len(text) // 2
    copies = sum(html.count(base64.b64encode(text[mid + k : mid + k + 96]).decode()) for k in range(3))
    assert copies == 1, copies
    assert len(_scene_json(html)["blobs"]) == len({base64.b64decode(b) for b in _scene_json(html)["blobs"]})


def test_ur5_with_its_ghost_is_at_most_1_1_times_without(tmp_path: Path) -> None:
    """ur5 (DAE meshes): the ghost was a second full copy of them (1.9x)."""
    robot = nb.load_robot("ur5")
    r = _swing("ur5", robot.n, 0.5)
    a = record(r, tmp_path / "ghost.html")["bytes"]
    b = record(r, tmp_path / "plain.html", ghost=False)["bytes"]
    print(f"ur5 0.5 s: {a / 1e6:.2f} MB with the ghost, {b / 1e6:.2f} MB without ({a / b:.3f}x)")
    assert a <= 1.1 * b, (a, b)


def test_a_recording_beyond_its_size_budget_warns_before_it_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    r = _swing("paper-2dof", 2, 0.2)
    with pytest.warns(RecordingWarning, match=r"beyond its size budget of 0\.1 MB .*--no-ghost") as got:
        info = record(r, tmp_path / "big.html", size_budget=100_000)
    assert (
        sum(issubclass(w.category, RecordingWarning) for w in got) == 1
        and info["bytes"] > 100_000
        and (tmp_path / "big.html").is_file()
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecordingWarning)
        record(r, tmp_path / "ok.html", size_budget=100 << 20)  # within the budget: no warning
    path = r.save(tmp_path / "r.npz")
    assert main(["record", str(path), "--out", str(tmp_path / "cli.html"), "--size-budget", "0.1"]) == 0
    err = capsys.readouterr().err
    assert err.count("beyond its size budget") == 1 and len(err.strip().splitlines()) == 1, err


# ---------------------------------------------------------------- camera and look
def test_camera_background_and_link_frames(tmp_path: Path) -> None:
    import pinocchio as pin

    assert tuple(CAMERAS) == RECORD_CAMERAS
    r = _swing("paper-2dof", 2, 0.5)
    for name, direction in CAMERAS.items():
        cmds = _commands(recording_html(r, ghost=False, path_line=False, look=Look(camera=name)))
        cam = next(
            c for c in cmds if c["type"] == "set_property" and c["path"].endswith("/Cameras/default/rotated/<object>")
        )
        x, y, z = cam["value"]
        got = np.array([x, -z, y]) / np.linalg.norm([x, y, z])  # meshcat's Y-up frame back to the world's
        np.testing.assert_allclose(got, np.array(direction) / np.linalg.norm(direction), atol=1e-9, err_msg=name)
    html = recording_html(r, ghost=False, path_line=False, look=Look(camera="top", background="white", frames=True))
    cmds = _commands(html)
    colours = {
        c["property"]: c["value"] for c in cmds if c["type"] == "set_property" and c["path"].endswith("/Background")
    }
    assert colours == {"top_color": [1.0, 1.0, 1.0], "bottom_color": [1.0, 1.0, 1.0]}
    robot = nb.load_robot("paper-2dof")
    model = robot.model
    bodies = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY and f.parentJoint > 0]
    axes = {c["path"] for c in cmds if c["type"] == "set_object" and "/frames/" in c["path"]}
    assert len(axes) == len(bodies) == 2
    anim = next(c for c in cmds if c["type"] == "set_animation")["animations"]
    shifts = {c["path"]: c["matrix"] for c in cmds if c["type"] == "set_transform"}
    assert shifts["/meshcat/frames"] == shifts["/meshcat/robot"]  # the axes are placed as the robot is
    data = model.createData()
    for i in bodies:  # each frame's axes stand where the link's frame is, at every frame
        track = next(a for a in anim if a["path"].endswith(f"/frames/link{i}"))
        pos = next(tr for tr in track["clip"]["tracks"] if tr["name"] == ".position")["keys"]
        assert len(pos) == 16  # 0.5 s at 30 fps
        for key in pos:
            sample = int(np.searchsorted(r.t, key["time"] / 30 - 1e-12))  # a key's time is its frame number
            pin.framesForwardKinematics(model, data, robot.to_pinocchio(r.q[sample]))
            np.testing.assert_allclose(key["value"], data.oMf[i].translation, atol=1e-6)


def test_bad_camera_or_background_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigurationError, match="camera must be one of default, front, side, top, iso"):
        Look(camera="bottom")
    with pytest.raises(ConfigurationError, match="background must be a colour name or #rrggbb, got 'blurple'"):
        Look(background="blurple")
    path = _swing("paper-2dof", 2, 0.2).save(tmp_path / "r.npz")
    for args in (["--background", "blurple"], ["--size-budget", "-1"]):
        assert main(["record", str(path), "--out", str(tmp_path / "o.html"), *args]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert main(["record", str(path), "--out", str(tmp_path / "o.avi")]) == 2
    assert "out must end in .html, .mp4, .webm, .gif" in capsys.readouterr().err
    assert not list(tmp_path.glob("o.*"))


# ---------------------------------------------------------------- video
def _decoded(video: Path, size: tuple[int, int]) -> np.ndarray:
    """Every frame of ``video`` (k, h, w, 3) as RGB, decoded by ffmpeg."""
    out = subprocess.run([_ffmpeg(), "-hide_banner", "-loglevel", "error", "-i", str(video), "-f", "rawvideo",
                          "-pix_fmt", "rgb24", "-"], capture_output=True, timeout=300, check=True).stdout  # fmt: skip
    w, h = size
    return np.frombuffer(out, dtype=np.uint8).reshape(-1, h, w, 3).astype(float)


def _page_screenshot(html: Path, fragment: str, size: tuple[int, int]) -> np.ndarray:
    """Chromium's own --screenshot of the page (not the recorder's DevTools path)."""
    from PIL import Image

    profile = tempfile.mkdtemp()
    png = html.with_suffix(".png")
    try:
        cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--use-angle=swiftshader", "--no-first-run", "--disable-background-networking", f"--user-data-dir={profile}",
               f"--window-size={size[0]},{size[1]}", "--hide-scrollbars", "--virtual-time-budget=3000",
               f"--screenshot={png}", html.resolve().as_uri() + "#" + fragment]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    return np.asarray(Image.open(io.BytesIO(png.read_bytes())).convert("RGB"), dtype=float)


@pytest.mark.browser
@needs_chromium
@needs_ffmpeg
def test_a_video_frame_equals_a_screenshot_of_the_page_at_its_time(tmp_path: Path) -> None:
    """A 1 s motion at 30 fps: 31 frames; frame 15 (t = 0.5 s) and Chromium's own screenshot of
    the page opened at #t=0.5 differ by the codec's loss only (its 4:2:0 chroma blurs thin coloured
    lines, so 8 x 8 blocks are compared): far less than frames 14 and 16, one frame away, differ
    from it."""
    from nlinkbln.video import VIDEO_SIZE

    r = _swing("paper-2dof", 2, 1.0)
    info = record(r, tmp_path / "m.mp4")
    assert info["frames"] == 31 and info["encoder"].startswith("ffmpeg")
    frames = _decoded(tmp_path / "m.mp4", VIDEO_SIZE)
    assert frames.shape[0] == 31
    (tmp_path / "m.html").write_text(recording_html(r))
    at = _page_screenshot(tmp_path / "m.html", "t=0.5&still", VIDEO_SIZE)
    w, h = VIDEO_SIZE

    def blocks(a: np.ndarray) -> np.ndarray:  # whole 8 x 8 blocks (540 rows: the last 4 are left out)
        return a[: h // 8 * 8, : w // 8 * 8].reshape(h // 8, 8, w // 8, 8, 3).mean(axis=(1, 3))

    pixels = np.abs(frames[15] - at).max(axis=2)
    same = float(np.abs(blocks(frames[15]) - blocks(at)).max())
    near = [float(np.abs(blocks(frames[k]) - blocks(at)).max()) for k in (14, 16)]
    print(f"frame 15 vs the page at 0.5 s: per pixel mean {pixels.mean():.2f}, p99 {np.percentile(pixels, 99):.0f} "
          f"levels; 8x8 blocks max {same:.1f} (frames 14, 16: {near[0]:.1f}, {near[1]:.1f})")  # fmt: skip
    assert pixels.mean() < 3.0 and same < 20.0, (pixels.mean(), same)  # 1.51 and 9.1 measured
    assert min(near) > 2 * same, (near, same)  # 48 and 58 measured


@pytest.mark.browser
@needs_chromium
def test_the_video_page_draws_without_multisampling(tmp_path: Path) -> None:
    """The page the video renderer opens (#still&video) asks WebGL for no multisampling, which
    costs SwiftShader 2-3 times a frame; opened as a user opens it, the viewer's own renderer
    (multisampled) draws, and both draw the robot."""
    from nlinkbln._chromium import headless_browser

    page = tmp_path / "m.html"
    page.write_text(recording_html(_swing("paper-2dof", 2, 0.2)))
    got = {}
    with headless_browser() as browser:
        for fragment in ("#still", "#still&video"):
            browser.open(page.resolve().as_uri() + fragment, 480, 270)
            got[fragment] = browser.evaluate(
                "new Promise(function (d) { (function w() { if (!window.nlinkbln) return setTimeout(w, 20);"
                " var gl = viewer.renderer.getContext(); viewer.render();"
                " d([gl.getContextAttributes().antialias, viewer.renderer.info.render.triangles]); })(); })",
                await_promise=True,
            )
    assert got["#still"][0] is True and got["#still&video"][0] is False, got
    assert got["#still"][1] == got["#still&video"][1] > 0, got  # the same scene


def _rendered(html: str, out: Path, frames: int, renderers: int) -> np.ndarray:
    from nlinkbln.video import VIDEO_SIZE, render_video

    info = render_video(html, out, fps=30, frames=frames, renderers=renderers)
    assert info["renderers"] == renderers and info["size"] == VIDEO_SIZE, info
    return _decoded(out, VIDEO_SIZE)


@pytest.mark.browser
@needs_chromium
@needs_ffmpeg
def test_two_renderers_hand_on_the_frames_in_order(tmp_path: Path) -> None:
    """Two Chromiums drawing alternate frames make the video one draws: every frame k of it is
    nearer to frame k of the one-renderer video than to frames k - 1 and k + 1 (the motion moves
    every frame), and as near as the codec allows."""
    html = recording_html(_swing("paper-2dof", 2, 0.5))
    one = _rendered(html, tmp_path / "one.mp4", 16, 1)
    two = _rendered(html, tmp_path / "two.mp4", 16, 2)
    assert one.shape == two.shape and one.shape[0] == 16

    def gap(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a - b).mean())

    for k in range(16):
        same = gap(two[k], one[k])
        assert same < 1.0, (k, same)
        for j in (k - 1, k + 1):
            if 0 <= j < 16:
                assert gap(two[k], one[j]) > 2 * same, (k, j, same, gap(two[k], one[j]))


@pytest.mark.browser
@needs_chromium
@needs_ffmpeg
def test_a_failing_renderer_stops_the_video_and_every_renderer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A renderer whose screenshot fails (the third it takes) ends the video in one VideoError:
    no file, no part file, no renderer thread left; Ctrl-C while the frames are taken does the
    same with a KeyboardInterrupt."""
    import threading

    from nlinkbln import video
    from nlinkbln._chromium import Browser, BrowserError

    html = recording_html(_swing("paper-2dof", 2, 0.5))
    shots = Browser.screenshot
    calls = []

    def failing(self: Browser, *args: object, **kw: object) -> bytes:
        calls.append(1)
        if len(calls) == 3:
            raise BrowserError("Chromium: Page.captureScreenshot failed: a test")
        return shots(self, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(Browser, "screenshot", failing)
    with pytest.raises(video.VideoError, match="could not render m.mp4: Chromium: Page.captureScreenshot failed"):
        video.render_video(html, tmp_path / "m.mp4", fps=30, frames=16, renderers=2)
    monkeypatch.setattr(Browser, "screenshot", shots)

    def interrupted(items: object, frames: int, progress: bool) -> object:
        for k, item in enumerate(items):  # type: ignore[attr-defined]
            if k == 2:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(video, "_bar", interrupted)
    with pytest.raises(KeyboardInterrupt):
        video.render_video(html, tmp_path / "m.mp4", fps=30, frames=16, renderers=2)
    assert not list(tmp_path.iterdir())
    assert not [t.name for t in threading.enumerate() if t.name.startswith("nlinkbln-video-")]


@pytest.mark.browser
@needs_chromium
@needs_ffmpeg
@pytest.mark.parametrize("suffix", [".webm", ".gif"])
def test_webm_and_gif(tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = _swing("paper-2dof", 2, 0.2).save(tmp_path / "r.npz")
    out = tmp_path / f"m{suffix}"
    assert main(["record", str(path), "--out", str(out), "--fps", "20", "--quiet"]) == 0
    assert "5 frames" in capsys.readouterr().out
    w = 640 if suffix == ".gif" else 960
    assert _decoded(out, (w, w * 9 // 16)).shape[0] == 5
    assert not list(tmp_path.glob(".*part*"))


@pytest.mark.browser
@needs_chromium
@needs_ffmpeg
def test_a_video_of_the_size_asked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--size 320x180 makes a 320 x 180 video (ffmpeg decodes 5 frames of that size, and nothing
    left over); a size that is not two even numbers in range, or a size for an HTML page, is one
    line and exit 2 before any work."""
    path = _swing("paper-2dof", 2, 0.2).save(tmp_path / "r.npz")
    out = tmp_path / "m.mp4"
    assert main(["record", str(path), "--out", str(out), "--fps", "20", "--size", "320x180", "--quiet"]) == 0
    capsys.readouterr()
    frames = _decoded(out, (320, 180))
    assert frames.shape == (5, 180, 320, 3) and frames.std() > 1.0  # a picture, not a blank
    for bad in ("321x180", "320", "big", "0x0", "8000x180", "-320x180", "320x180x2"):
        assert main(["record", str(path), "--out", str(tmp_path / "b.mp4"), f"--size={bad}"]) == 2, bad
        err = capsys.readouterr().err
        assert "size must be WIDTHxHEIGHT in even pixels" in err and len(err.strip().splitlines()) == 1, err
    assert main(["record", str(path), "--out", str(tmp_path / "b.html"), "--size", "320x180"]) == 2
    err = capsys.readouterr().err
    assert "size is a video's" in err and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.glob("b.*")) and not list(tmp_path.glob(".*part*"))
    with pytest.raises(ConfigurationError, match="size must be"):
        record(path, tmp_path / "b.mp4", size=(320.0, 180))  # type: ignore[arg-type]


def test_a_video_without_an_encoder_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the wheel is not installed
    monkeypatch.setenv("PATH", str(tmp_path))  # nor an ffmpeg on the path
    path = _swing("paper-2dof", 2, 0.2).save(tmp_path / "r.npz")
    assert main(["record", str(path), "--out", str(tmp_path / "m.mp4")]) == 2
    err = capsys.readouterr().err
    assert "a video needs ffmpeg: pip install" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "m.mp4").exists()
