"""Recordings: self-contained HTML, drawn in real headless Chromium, no server left behind."""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.cli import main
from nlinkbln.recording import meshcat_server, record

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
_ALLOWED_URLS = ("http://www.w3.org/",)  # XML namespace names, never fetched


def _commands(html: str) -> list[dict]:
    """The meshcat commands a static HTML file replays (base64 msgpack data URIs)."""
    import base64

    import umsgpack

    return [
        umsgpack.unpackb(base64.b64decode(m))
        for m in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    ]


def _meshcat_processes() -> list[str]:
    """meshcat servers that this test process started (its descendants), live ones only.

    Other processes on the machine, an unrelated meshcat server among them, are not looked at.
    """
    parents: dict[int, int] = {}
    cmds: dict[int, str] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
                cmds[int(p.name)] = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()
            if fields[0] != "Z":  # a reaped-soon zombie holds no server
                parents[int(p.name)] = int(fields[1])
    me = os.getpid()

    def ours(pid: int) -> bool:
        for _ in range(64):
            pid = parents.get(pid, 0)
            if pid == me:
                return True
            if pid <= 1:
                return False
        return False

    return [cmds[pid] for pid in parents if "meshcat.servers.zmqserver" in cmds.get(pid, "") and ours(pid)]


@pytest.fixture(scope="module")
def paper_result(tmp_path_factory: pytest.TempPathFactory) -> Path:
    plant = nb.Plant(nb.load_robot("paper-2dof"))
    r = nb.simulate(plant, nb.StateFeedback(), duration=1.0, metadata={"label": "state-feedback"})
    return r.save(tmp_path_factory.mktemp("rec") / "result.npz")


@pytest.fixture(scope="module")
def paper_html(paper_result: Path) -> tuple[Path, dict]:
    out = paper_result.parent / "motion.html"
    info = record(paper_result, out, fps=30)
    return out, info


def test_html_holds_the_animation_and_no_external_url(paper_html: tuple[Path, dict]) -> None:
    path, info = paper_html
    html = path.read_text()
    assert info["frames"] == 31 and info["bytes"] == path.stat().st_size
    cmds = _commands(html)
    anims = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anims) == 1
    tracks = {a["path"] for a in anims[0]["animations"]}
    assert any("/robot/visuals/" in p for p in tracks) and any("/desired/visuals/" in p for p in tracks)
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert sum("/robot/visuals/" in p for p in objects) == 5  # base, two links, two masses
    assert not re.search(r"<script[^>]+src=", html) and not re.search(r"<link[^>]+href=", html)
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", html))
    assert all(u.startswith(_ALLOWED_URLS) for u in urls), urls
    assert _meshcat_processes() == []


def test_frames_follow_fps_and_speed(paper_result: Path, tmp_path: Path) -> None:
    info = record(paper_result, tmp_path / "slow.html", fps=10, speed=0.5, ghost=False, path_line=False)
    assert info["frames"] == 21  # 1 s of motion played over 2 s at 10 fps
    cmds = _commands((tmp_path / "slow.html").read_text())
    assert not any("/desired/" in c.get("path", "") for c in cmds)
    anim = next(c for c in cmds if c["type"] == "set_animation")["animations"][0]
    assert anim["clip"]["fps"] == 10.0
    assert len(anim["clip"]["tracks"][0]["keys"]) == 21


def test_server_is_stopped_on_error() -> None:
    with pytest.raises(RuntimeError, match="inside"):
        with meshcat_server():
            assert len(_meshcat_processes()) == 1
            raise RuntimeError("inside")
    assert _meshcat_processes() == []


def test_locked_joint_robot(tmp_path: Path) -> None:
    robot = nb.load_robot("panda", locked_joints=["panda_finger_joint1", "panda_finger_joint2"])
    plant = nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none())
    ref = nb.Sinusoid(amplitude=0.05, frequency=2.0, offset=[0, 0, 0, -1.5, 0, 1.5, 0])
    r = nb.simulate(plant, nb.ModelBased(barrier=nb.LogBarrier(0.05)), ref, duration=0.3)
    info = record(r, tmp_path / "panda.html", fps=20)
    cmds = _commands((tmp_path / "panda.html").read_text())
    objects = [c["path"] for c in cmds if c["type"] == "set_object" and "/robot/visuals/" in c["path"]]
    assert info["frames"] == 7 and any("panda_link7" in p for p in objects)
    assert any("finger" in p for p in objects)  # the locked fingers are still drawn, fixed to the hand
    assert info["bytes"] > 100_000  # the meshes are embedded


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str], paper_result: Path) -> None:
    notres = tmp_path / "x.npz"
    np.savez(notres, a=np.zeros(2))
    assert main(["record", str(notres), "--out", str(tmp_path / "o.html")]) == 2
    assert "not an nlinkbln result" in capsys.readouterr().err
    assert main(["record", str(paper_result), "--out", str(tmp_path / "o.html"), "--fps", "0"]) == 2
    assert "fps must be > 0" in capsys.readouterr().err
    # a result whose robot is gone
    r = nb.SimulationResult.load(paper_result)
    r.config["plant"]["robot"] = str(tmp_path / "deleted.urdf")
    moved = r.save(tmp_path / "moved.npz")
    assert main(["record", str(moved), "--out", str(tmp_path / "o.html")]) == 2
    err = capsys.readouterr().err
    assert "cannot be loaded" in err and "deleted.urdf" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.html").exists()


def _screenshot(html: Path, png: Path, *, attempts: int = 3, timeout: float = 60.0) -> np.ndarray:
    """A headless Chromium screenshot of ``html``.

    Chromium has been seen to hang once in a while on a fresh machine (once in about 30 runs
    here), so each attempt runs in its own process group, is killed after ``timeout`` s (the
    k-th attempt after k times that: a first start that builds caches may need longer), and
    is retried.
    """
    from PIL import Image

    for k in range(attempts):
        profile = tempfile.mkdtemp()
        png.unlink(missing_ok=True)
        cmd = [
            CHROMIUM,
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
            f"--user-data-dir={profile}",
            "--window-size=640,480",
            "--hide-scrollbars",
            "--virtual-time-budget=3000",
            f"--screenshot={png}",
            html.resolve().as_uri(),
        ]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            proc.wait(timeout=timeout * (k + 1))
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        finally:
            shutil.rmtree(profile, ignore_errors=True)
        if png.is_file() and png.stat().st_size > 0:
            return np.asarray(Image.open(io.BytesIO(png.read_bytes())).convert("RGB"), dtype=float)
    pytest.fail(f"chromium gave no screenshot of {html.name} in {attempts} attempts (of {timeout:g} s, 2x, 3x ...)")


def _changed_pixels(html: Path, tmp_path: Path) -> np.ndarray:
    """Pixels of a recording's screenshot that differ from an empty scene with the same settings."""
    import meshcat

    with meshcat_server() as url:
        vis = meshcat.Visualizer(zmq_url=url)
        for node in ("/Grid", "/Axes"):  # as the recording sets them: only the robot differs
            vis[node].set_property("visible", False)
        empty_html = vis.static_html()
        vis.window.zmq_socket.close(linger=0)
    empty = tmp_path / "empty.html"
    empty.write_text(empty_html)
    a = _screenshot(html, tmp_path / f"{html.stem}.png")
    b = _screenshot(empty, tmp_path / "empty.png")
    assert a.shape == b.shape == (480, 640, 3)
    return np.abs(a - b).max(axis=2) > 40


MISSING_MESHES_URDF = """<?xml version="1.0"?>
<robot name="meshless">
  <material name="orange"><color rgba="1.0 0.5 0.1 1"/></material>
  <link name="base"><visual><geometry><mesh filename="package://gone_description/meshes/base.stl"/></geometry></visual></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="60" velocity="3"/></joint>
  <link name="upper">
    <inertial><origin xyz="0.25 0 0"/><mass value="1.5"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
    <visual><geometry><mesh filename="package://gone_description/meshes/upper.dae"/></geometry><material name="orange"/></visual>
  </link>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0.5 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="30" velocity="3"/></joint>
  <link name="fore">
    <inertial><origin xyz="0.2 0 0"/><mass value="0.8"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><mesh filename="meshes/fore.stl"/></geometry></visual>
  </link>
</robot>
"""


@pytest.fixture(scope="module")
def meshless_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("meshless")
    urdf = folder / "meshless.urdf"
    urdf.write_text(MISSING_MESHES_URDF)
    return urdf


def test_info_reports_missing_meshes_and_mimic(
    meshless_run: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["info", str(meshless_run)]) == 0
    out = capsys.readouterr().out
    assert "meshes found: 0 of 3" in out and "links base, fore, upper" in out and "package://gone_description" in out
    mimic = tmp_path / "mimic.urdf"
    mimic.write_text(
        MISSING_MESHES_URDF.replace(
            '<axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="30" velocity="3"/></joint>',
            '<axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="30" velocity="3"/>'
            '<mimic joint="shoulder" multiplier="-0.5" offset="0.1"/></joint>',
        )
    )
    # issue 21.1: a mimic joint follows its leader (it was refused until locked, so info could not
    # show its report); locking the mimic alone while its leader is free is refused
    assert main(["info", str(mimic)]) == 0
    out = capsys.readouterr().out
    assert "mimic joints: elbow <- shoulder" in out and "q = -0.5 q_shoulder + 0.1" in out
    assert main(["info", str(mimic), "--lock", "elbow"]) == 2
    assert "joint 'elbow' mimics 'shoulder', which is free; lock the leader" in capsys.readouterr().err


def test_a_urdf_without_its_meshes_simulates_and_records(
    meshless_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["simulate", "--robot", str(meshless_run), "--duration", "0.3", "--out", str(out), "--record",
                 "--no-plots", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 0, err
    assert err.count("meshes missing or unreadable for links base, fore, upper") == 1  # said once, before the run
    html = out / "motion.html"
    cmds = _commands(html.read_text())
    objects = [c["path"] for c in cmds if c["type"] == "set_object" and "/robot/visuals/" in c["path"]]
    assert any("link" in p for p in objects) and any("inertia" in p for p in objects)
    assert main(["simulate", "--robot", str(meshless_run), "--duration", "0.1", "--out", str(tmp_path / "m"),
                 "--record", "--visual", "meshes", "--quiet"]) == 2  # fmt: skip
    assert "the meshes of links base, fore, upper cannot be found or read" in capsys.readouterr().err
    assert not (tmp_path / "m" / "result.npz").exists()  # refused before simulating


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_chromium_draws_the_skeleton_of_a_meshless_urdf(meshless_run: Path, tmp_path: Path) -> None:
    r = nb.simulate(nb.Plant(nb.load_robot(meshless_run)), nb.ModelBased(barrier=nb.LogBarrier(0.05)),
                    nb.Sinusoid(amplitude=0.3, frequency=3.0), duration=1.0)  # fmt: skip
    info = record(r, tmp_path / "skeleton.html")
    shutil.copy(tmp_path / "skeleton.html", Path(tempfile.gettempdir()) / "nlinkbln-skeleton.html")
    assert info["visual"] == "skeleton" and info["fallback_links"] == ["base", "fore", "upper"]
    changed = _changed_pixels(tmp_path / "skeleton.html", tmp_path)
    frac = changed.mean()
    assert frac > 0.005, frac
    ys, xs = np.nonzero(changed)
    assert xs.max() - xs.min() > 0.35 * 640, (xs.min(), xs.max())
    print(f"skeleton: {100 * frac:.2f} % of the pixels, {xs.max() - xs.min()} px of 640 wide")


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_chromium_draws_the_robot(paper_html: tuple[Path, dict], tmp_path: Path) -> None:
    changed = _changed_pixels(paper_html[0], tmp_path)
    frac = changed.mean()
    # the arm (links, masses, base) covers a visible part of the frame, not a few stray pixels
    assert frac > 0.005, frac
    ys, xs = np.nonzero(changed)
    assert xs.max() - xs.min() > 0.35 * 640  # the arm spans a good part of the width (54 % measured)
    assert _meshcat_processes() == []


def test_simulate_record_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", "--duration", "0.2", "--out", str(tmp_path), "--record", "--no-plots", "--quiet"])
    assert code == 0, capsys.readouterr().err
    cmds = _commands((tmp_path / "motion.html").read_text())
    assert sum(c["type"] == "set_animation" for c in cmds) == 1
    assert _meshcat_processes() == []


def test_an_unrelated_meshcat_server_is_not_counted(tmp_path: Path) -> None:
    """Issue 9.13: a server this test did not start (reparented away from it) is not ours."""
    from nlinkbln.recording import _free_port

    pidfile = tmp_path / "pid"

    def start() -> int:
        """The shell starts the server in the background and exits: the server is nobody's child here."""
        url = f"tcp://127.0.0.1:{_free_port()}"
        subprocess.run(
            ["sh", "-c", f'"{sys.executable}" -m meshcat.servers.zmqserver --zmq-url {url} '
             f'>/dev/null 2>&1 </dev/null & echo $! > "{pidfile}"'],
            check=True,
        )  # fmt: skip
        return int(pidfile.read_text())

    def cmdline(pid: int) -> bytes:
        try:
            return Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            return b""

    for _ in range(3):  # a server that lost its port to another process in a busy run exits: start another
        pid = start()
        deadline = time.monotonic() + 10
        while not cmdline(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        if b"meshcat" in cmdline(pid):
            break
    try:
        assert b"meshcat" in cmdline(pid)
        assert _meshcat_processes() == []
        with meshcat_server():
            assert len(_meshcat_processes()) == 1
    finally:
        os.kill(pid, signal.SIGKILL)


# ------------------------------------------------------------ issue 21.3-4: meshes from the wild
MESH_URDF = """<?xml version="1.0"?>
<robot name="meshy">
  <link name="base"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="60" velocity="3"/></joint>
  <link name="upper">
    <inertial><origin xyz="0 0 0.2"/><mass value="1.5"/><inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.002"/></inertial>
    <visual><origin xyz="0 0 0.2"/><geometry><mesh filename="file://meshes/upper.obj"/></geometry>
      <material name="red"><color rgba="1 0 0 1"/></material></visual>
  </link>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="30" velocity="3"/></joint>
  <link name="fore">
    <inertial><origin xyz="0 0 0.2"/><mass value="0.8"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.001"/></inertial>
    <visual><origin xyz="0 0 0.2"/><geometry><mesh filename="meshes/fore.obj"/></geometry>
      <material name="green"><color rgba="0 1 0 1"/></material></visual>
  </link>
  <joint name="wrist" type="revolute"><parent link="fore"/><child link="hand"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="10" velocity="3"/></joint>
  <link name="hand">
    <inertial><origin xyz="0 0 0.05"/><mass value="0.2"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-4"/></inertial>
    <visual><geometry><mesh filename="file://meshes/gone.stl"/></geometry></visual>
  </link>
</robot>
"""


def _mixed_obj(size: tuple[float, float, float]) -> str:
    """A box whose first half of faces carry texture coordinates and the rest do not (as pybullet's
    franka link5.obj): the browser's OBJ loader draws nothing of such a file."""
    import trimesh

    box = trimesh.creation.box(size)
    lines = ["o mixed", *(f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in box.vertices), "vt 0 0", "vt 1 0", "vt 0 1"]
    for k, (a, b, c) in enumerate(box.faces + 1):
        lines.append(f"f {a}/1 {b}/2 {c}/3" if k < len(box.faces) // 2 else f"f {a} {b} {c}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def meshy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("meshy")
    (folder / "meshes").mkdir()
    (folder / "meshes" / "upper.obj").write_text(_mixed_obj((0.08, 0.08, 0.4)))
    (folder / "meshes" / "fore.obj").write_text(_mixed_obj((0.06, 0.06, 0.4)))
    urdf = folder / "meshy.urdf"
    urdf.write_text(MESH_URDF)
    return urdf


def test_file_meshes_resolve_and_a_missing_one_falls_back_alone(meshy: Path, tmp_path: Path) -> None:
    """Issue 21.3: file://meshes/... resolves relative to the URDF's folder (record exited 2 for
    gym-ignition's panda); the link whose mesh is missing is drawn as the skeleton and the other
    links keep their meshes; OBJ files are normalised (21.4)."""
    robot = nb.load_robot(meshy)
    assert [m.link for m in robot.report.missing_meshes] == ["hand"]
    r = nb.simulate(nb.Plant(robot), nb.ModelBased(barrier=nb.LogBarrier(0.05)), nb.Sinusoid(amplitude=0.3),
                    duration=0.2)  # fmt: skip
    info = record(r, tmp_path / "meshy.html")
    assert info["visual"] == "meshes" and info["fallback_links"] == ["hand"]
    objects = [c for c in _commands((tmp_path / "meshy.html").read_text()) if c["type"] == "set_object"]
    paths = [c["path"] for c in objects]
    assert any("upper" in p for p in paths) and any("fore" in p for p in paths)
    assert any("hand" in p and ("_link" in p or "_inertia" in p) for p in paths)  # the skeleton of the hand
    # the OBJ sent to the browser is trimesh's: every face in one form
    upper = next(c for c in objects if c["path"].endswith("robot/visuals/upper_0"))
    text = upper["object"]["geometries"][0]["data"]
    faces = [line.split()[1:] for line in text.splitlines() if line.startswith("f ")]
    assert len(faces) == 12 and len({"/" in v for f in faces for v in f}) == 1


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_chromium_draws_every_link_of_mixed_face_objs(meshy: Path, tmp_path: Path) -> None:
    """Issue 21.4: both OBJ links are drawn (red and green pixels), the hand as the skeleton."""
    r = nb.simulate(nb.Plant(nb.load_robot(meshy)), nb.ModelBased(barrier=nb.LogBarrier(0.05)),
                    nb.Sinusoid(amplitude=0.05), duration=0.2)  # fmt: skip
    record(r, tmp_path / "meshy.html", ghost=False)
    img = _screenshot(tmp_path / "meshy.html", tmp_path / "meshy.png")
    R, G, B = img[..., 0], img[..., 1], img[..., 2]
    red = np.mean((R > 90) & (R > 2.0 * G) & (R > 2.0 * B))
    green = np.mean((G > 90) & (G > 2.0 * R) & (G > 2.0 * B))
    assert red > 0.002 and green > 0.002, (red, green)
    print(f"mixed-face OBJs: red {100 * red:.2f} %, green {100 * green:.2f} % of the pixels")
