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
from nlinkbln._chromium import FLAGS
from nlinkbln.cli import main
from nlinkbln.recording import Look, meshcat_server, record

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
_ALLOWED_URLS = ("http://www.w3.org/",)  # XML namespace names, never fetched


def _scene_json(html: str) -> dict:
    """The page's scene: {"blobs": [base64], "commands": [[base64 or blob index, ...]]}."""
    import json

    found = re.findall(r'<script id="nlinkbln-scene" type="application/json">(.*?)</script>', html, re.S)
    assert len(found) == 1
    return json.loads(found[0])


def _commands(html: str) -> list[dict]:
    """The meshcat commands a recording replays, in order (msgpack, each cut around its long
    strings, which are stored once in the page's blob table)."""
    import base64

    import umsgpack

    scene = _scene_json(html)
    blobs = [base64.b64decode(b) for b in scene["blobs"]]
    return [
        umsgpack.unpackb(b"".join(blobs[p] if isinstance(p, int) else base64.b64decode(p) for p in parts))
        for parts in scene["commands"]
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
    info = record(paper_result, out, fps=30, look=Look(panel=False))  # compared with an empty scene: no panel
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


def _screenshot(
    html: Path,
    png: Path,
    *,
    attempts: int = 3,
    timeout: float = 60.0,
    fragment: str = "",
    window: tuple[int, int] = (640, 480),
    offline: bool = False,
) -> np.ndarray:
    """A headless Chromium screenshot of ``html``.

    Chromium has been seen to hang once in a while on a fresh machine (once in about 30 runs
    here), so each attempt runs in its own process group, is killed after ``timeout`` s (the
    k-th attempt after k times that: a first start that builds caches may need longer), and
    is retried. ``fragment``: the URL's ``#...`` part; ``window``: its size; ``offline``: every
    host name fails to resolve.
    """
    from PIL import Image

    for k in range(attempts):
        profile = tempfile.mkdtemp()
        png.unlink(missing_ok=True)
        cmd = [
            CHROMIUM,
            *FLAGS,  # the package's own headless, software-rendered Chromium
            *(["--host-resolver-rules=MAP * ~NOTFOUND"] if offline else []),
            f"--user-data-dir={profile}",
            f"--window-size={window[0]},{window[1]}",
            "--virtual-time-budget=3000",
            f"--screenshot={png}",
            html.resolve().as_uri() + (f"#{fragment}" if fragment else ""),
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
    info = record(r, tmp_path / "skeleton.html", look=Look(panel=False))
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
    from nlinkbln._recorder import _free_port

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
    record(r, tmp_path / "meshy.html", ghost=False, look=Look(panel=False))  # the panel's colours would count
    img = _screenshot(tmp_path / "meshy.html", tmp_path / "meshy.png")
    R, G, B = img[..., 0], img[..., 1], img[..., 2]
    red = np.mean((R > 90) & (R > 2.0 * G) & (R > 2.0 * B))
    green = np.mean((G > 90) & (G > 2.0 * R) & (G > 2.0 * B))
    assert red > 0.002 and green > 0.002, (red, green)
    print(f"mixed-face OBJs: red {100 * red:.2f} %, green {100 * green:.2f} % of the pixels")


# ------------------------------------------------------------ issue 29.8, 34: ghost, leaks, markup, signals
def _box_dae(half: float, length: float, rgb: tuple[float, float, float], image: str | None = None) -> str:
    """A COLLADA 1.4 box (x, y in +-half, z in 0..length) with its own material colour and, when
    ``image`` is given, a texture read from that path (as ur5's and anymal's DAEs name theirs)."""
    xs = [(x, y, z) for x in (-half, half) for y in (-half, half) for z in (0.0, length)]
    tris = [0, 1, 3, 0, 3, 2, 4, 6, 7, 4, 7, 5, 0, 4, 5, 0, 5, 1, 2, 3, 7, 2, 7, 6, 0, 2, 6, 0, 6, 4, 1, 5, 7, 1, 7, 3]
    images = params = ""
    diffuse = f"<color>{rgb[0]} {rgb[1]} {rgb[2]} 1</color>"
    if image is not None:
        images = f'<library_images><image id="img"><init_from>{image}</init_from></image></library_images>'
        params = ('<newparam sid="surf"><surface type="2D"><init_from>img</init_from></surface></newparam>'
                  '<newparam sid="samp"><sampler2D><source>surf</source></sampler2D></newparam>')  # fmt: skip
        diffuse = '<texture texture="samp" texcoord="uv"/>'
    return f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
<asset><unit meter="1"/><up_axis>Z_UP</up_axis></asset>{images}
<library_effects><effect id="fx"><profile_COMMON>{params}<technique sid="common"><phong><diffuse>{diffuse}</diffuse>
</phong></technique></profile_COMMON></effect></library_effects>
<library_materials><material id="mat"><instance_effect url="#fx"/></material></library_materials>
<library_geometries><geometry id="g"><mesh>
<source id="pos"><float_array id="pa" count="24">{" ".join(f"{v:g}" for p in xs for v in p)}</float_array>
<technique_common><accessor source="#pa" count="8" stride="3"><param name="X" type="float"/><param name="Y" type="float"/>
<param name="Z" type="float"/></accessor></technique_common></source>
<vertices id="v"><input semantic="POSITION" source="#pos"/></vertices>
<triangles material="m" count="12"><input semantic="VERTEX" source="#v" offset="0"/><p>{" ".join(map(str, tris))}</p>
</triangles></mesh></geometry></library_geometries>
<library_visual_scenes><visual_scene id="s"><node id="n"><instance_geometry url="#g"><bind_material><technique_common>
<instance_material symbol="m" target="#mat"/></technique_common></bind_material></instance_geometry></node></visual_scene>
</library_visual_scenes><scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
"""


ARM_URDF = """<?xml version="1.0"?>
<robot name="{robot}">
  <link name="{base}"/>
  <joint name="{j1}" type="revolute"><parent link="{base}"/><child link="{upper}"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="60" velocity="3"/></joint>
  <link name="{upper}">
    <inertial><origin xyz="0 0 0.2"/><mass value="1.5"/><inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.002"/></inertial>
    <visual><geometry><mesh filename="{upper_mesh}"/></geometry></visual>
  </link>
  <joint name="{j2}" type="revolute"><parent link="{upper}"/><child link="{fore}"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="30" velocity="3"/></joint>
  <link name="{fore}">
    <inertial><origin xyz="0 0 0.2"/><mass value="0.8"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.001"/></inertial>
    <visual><geometry><mesh filename="{fore_mesh}"/></geometry></visual>
  </link>
</robot>
"""


def _arm(folder: Path, **kw: str) -> Path:
    """A two-link arm whose links are DAE boxes (red upper arm, green forearm) unless told otherwise."""
    from xml.sax.saxutils import escape

    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    (folder / "meshes" / "upper.dae").write_text(_box_dae(0.04, 0.4, (0.9, 0.05, 0.05)))
    (folder / "meshes" / "fore.dae").write_text(_box_dae(0.03, 0.4, (0.05, 0.8, 0.05)))
    names = {"robot": "arm", "base": "base", "j1": "shoulder", "upper": "upper", "j2": "elbow", "fore": "fore",
             "upper_mesh": "meshes/upper.dae", "fore_mesh": "meshes/fore.dae"}  # fmt: skip
    names.update(kw)
    urdf = folder / "arm.urdf"
    urdf.write_text(ARM_URDF.format(**{k: escape(v, {'"': "&quot;"}) for k, v in names.items()}))
    return urdf


def _crafted_result(
    robot: str | Path, q: np.ndarray, qd: np.ndarray, t: np.ndarray, **config: object
) -> nb.SimulationResult:
    """A result with the given motion (no simulation): the recorder reads t, q, qd and the config."""
    m, n = q.shape
    z = np.zeros((m, n))
    return nb.SimulationResult(
        t=t, q=q, dq=z, qd=qd, dqd=z, e1=q - qd, e2=z, tau=z, dtau=z, fdis=z, dq_hat=z,
        weight_norms=np.zeros((m, 0)), bound=np.full(n, 0.1),
        config={"plant": {"robot": str(robot), "locked_joints": {}}, "label": "crafted", **config},
    )  # fmt: skip


def _sweep(robot: str | Path, n: int, joint: int = 0, amplitude: float = 1.0) -> nb.SimulationResult:
    """The robot stands still at 0 while q_d sweeps one joint from 0 to ``amplitude`` over 1 s."""
    t = np.linspace(0.0, 1.0, 101)
    q = np.zeros((t.size, n))
    qd = q.copy()
    qd[:, joint] = amplitude * t
    return _crafted_result(robot, q, qd, t)


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
@pytest.mark.parametrize("visual", ["meshes", "skeleton"])
def test_the_ghost_is_translucent_and_moves_with_qd(tmp_path: Path, visual: str) -> None:
    """Issue 29.8: the ghost of a DAE robot was opaque (the DAE's own material), and in Chromium
    it stood at its first pose (the animation was bound before the objects it moves were loaded).
    The robot stands still here while q_d swings the arm by 1 rad."""
    urdf = _arm(tmp_path / "arm")
    r = _sweep(urdf, 2)
    record(r, tmp_path / "ghost.html", visual=visual, path_line=False)
    record(r, tmp_path / "plain.html", visual=visual, path_line=False, ghost=False)
    plain = _screenshot_at(tmp_path / "plain.html", 0.9, tmp_path / "plain.png")
    early = _screenshot_at(tmp_path / "ghost.html", 0.1, tmp_path / "early.png")
    late = _screenshot_at(tmp_path / "ghost.html", 0.9, tmp_path / "late.png")
    ghost_early = np.abs(early - plain).max(axis=2) > 12  # the robot is still: what differs is the ghost
    ghost_late = np.abs(late - plain).max(axis=2) > 12
    assert ghost_early.mean() > 0.003 and ghost_late.mean() > 0.003, (ghost_early.mean(), ghost_late.mean())
    moved = (ghost_early != ghost_late).mean()
    assert moved > 0.003, moved  # the ghost is somewhere else at 0.9 s than at 0.1 s
    # translucent: where the ghost is, the page behind it still shows (alpha 0.3: the change is
    # a fraction of what an opaque light-blue ghost would make)
    opaque = np.abs(np.array([0.55, 0.8, 1.0]) * 255 - plain).max(axis=2)
    alone = ghost_late & (opaque > 60)
    change = np.abs(late - plain).max(axis=2)
    ratio = float(np.median(change[alone] / opaque[alone]))
    assert 0.05 < ratio < 0.7, ratio  # 0.55 measured (phong shading on top of alpha 0.3)
    print(f"ghost ({visual}): {100 * ghost_late.mean():.2f} % of the pixels, {100 * moved:.2f} % moved, "
          f"median blend {ratio:.2f} of an opaque ghost")  # fmt: skip


def _screenshot_at(html: Path, t: float, png: Path) -> np.ndarray:
    """A screenshot of the recording paused at t s of playback (``#t=``)."""
    link = html.with_name(f"{html.stem}-{t:g}.html")
    link.write_bytes(html.read_bytes())
    return _screenshot(link, png, fragment=f"t={t:g}")


def _secret_stl() -> bytes:
    """A valid binary STL (so only where it lies keeps it out of a recording)."""
    import trimesh

    return trimesh.creation.icosphere(subdivisions=1, radius=0.05).export(file_type="stl")


def _b64_variants(data: bytes) -> list[str]:
    """The base64 of a 96-byte run of ``data`` at each of the 3 alignments: one of them appears
    in any base64 text that embeds ``data`` (inside a msgpack command or not)."""
    import base64

    mid = len(data) // 2
    return [base64.b64encode(data[mid + k : mid + k + 96]).decode() for k in range(3)]


def _embedded(html: bytes, data: bytes) -> bool:
    return data[len(data) // 2 : len(data) // 2 + 96] in html or any(v.encode() in html for v in _b64_variants(data))


def _png(rgb: tuple[int, int, int], size: int = 8) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (size, size), rgb).save(buf, format="PNG")
    return buf.getvalue()


def test_a_recording_embeds_no_file_from_outside_the_urdf_folder(tmp_path: Path) -> None:
    """Issue 34.1: ../secret/s.stl, package://x/../secret/s.stl, file://../secret/s.stl, an absolute
    path, a symbolic link out of the folder, and DAE textures at absolute paths (an image of the
    user's and /etc/passwd) were embedded in the HTML. Now none is; each is named in one warning,
    its link drawn as the skeleton (a dropped texture leaves its DAE drawn untextured)."""
    secret = tmp_path / "secret"
    secret.mkdir()
    stl = _secret_stl()
    (secret / "s.stl").write_bytes(stl)
    photo = _png((12, 34, 56), size=40)
    (secret / "p.png").write_bytes(photo)
    (tmp_path / "x").mkdir()  # package x (a folder of that name beside the URDF's): package://x/.. leaves it
    folder = tmp_path / "robot"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "link.stl").symlink_to(secret / "s.stl")
    inside = __import__("trimesh").creation.box((0.05, 0.06, 0.07)).export(file_type="stl")
    (folder / "meshes" / "inside.stl").write_bytes(inside)  # a control, which is embedded
    (folder / "meshes" / "tex.dae").write_text(_box_dae(0.03, 0.3, (1, 1, 1), image=str(secret / "p.png")))
    (folder / "meshes" / "passwd.dae").write_text(_box_dae(0.03, 0.3, (1, 1, 1), image="/etc/passwd"))
    links = {"a": "../secret/s.stl", "b": "package://x/../secret/s.stl", "c": "file://../secret/s.stl",
             "d": str(secret / "s.stl"), "e": "meshes/link.stl", "f": "meshes/tex.dae", "g": "meshes/passwd.dae",
             "h": "meshes/inside.stl"}  # fmt: skip
    urdf = folder / "leaky.urdf"
    body = ['<robot name="leaky"><link name="base"/>']
    for k, (name, mesh) in enumerate(links.items()):
        parent = "base" if k == 0 else list(links)[k - 1]
        body.append(
            f'<joint name="j{name}" type="revolute"><parent link="{parent}"/><child link="{name}"/>'
            f'<origin xyz="0 0 0.1"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>'
            f'<link name="{name}"><inertial><origin xyz="0 0 0.05"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" '
            f'ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial><visual><geometry><mesh filename="{mesh}"/>'
            f"</geometry></visual></link>"
        )
    urdf.write_text("".join(body) + "</robot>")
    robot = nb.load_robot(urdf)
    r = _crafted_result(urdf, np.zeros((3, robot.n)), np.zeros((3, robot.n)), np.array([0.0, 0.05, 0.1]))
    with pytest.warns(nb.recording.RecordingWarning) as said:
        info = record(r, tmp_path / "leaky.html")
    html = (tmp_path / "leaky.html").read_bytes()
    assert _embedded(html, inside)  # the check sees what is embedded
    for data in (stl, photo, Path("/etc/passwd").read_bytes()):
        assert not _embedded(html, data)
    assert b"/etc/passwd" not in html and str(secret).encode() not in html
    assert info["fallback_links"] == ["a", "b", "c", "d", "e"]
    messages = [str(w.message) for w in said]
    for name in "abcde":
        assert sum(f"link {name!r}" in m and "outside the URDF's folder" in m for m in messages) == 1, messages
    assert any("link 'f'" in m and "p.png" in m and "drawn without it" in m for m in messages)
    assert any("link 'g'" in m and "/etc/passwd" in m for m in messages)
    objects = [c["path"] for c in _commands(html.decode()) if c["type"] == "set_object"]
    assert any(p.endswith("/robot/visuals/f_0") for p in objects) and any(
        p.endswith("/robot/visuals/g_0") for p in objects
    )


def test_a_package_folder_given_is_embedded_and_only_meshes_and_images(tmp_path: Path) -> None:
    """Issue 34.1 and 34.17: a mesh from a package folder the caller gives is embedded; a file that
    does not parse as a mesh, a texture that is not an image, and a DAE whose texture is missing
    (the mesh vanished: Pinocchio raised inside) are handled: dropped with one line each, the DAE
    drawn untextured."""
    pkg = tmp_path / "pkgs" / "armdesc" / "meshes"
    pkg.mkdir(parents=True)
    (pkg / "fore.dae").write_text(_box_dae(0.03, 0.4, (0.1, 0.8, 0.1)))
    folder = tmp_path / "arm"
    urdf = _arm(folder, fore_mesh="package://armdesc/meshes/fore.dae", upper_mesh="meshes/notmesh.stl")
    (folder / "meshes" / "notmesh.stl").write_text("solid this is not\n a mesh at all\n" * 20)
    (folder / "meshes" / "fore.dae").unlink()  # else package://armdesc/meshes/fore.dae finds it as DIR/meshes/...
    (tmp_path / "armdesc" / "meshes").mkdir(parents=True)  # an ancestor's package: no package.xml
    (tmp_path / "armdesc" / "meshes" / "fore.dae").write_text(_box_dae(0.03, 0.4, (0.1, 0.8, 0.1)))
    robot = nb.load_robot(urdf)
    r = _crafted_result(urdf, np.zeros((2, 2)), np.zeros((2, 2)), np.array([0.0, 0.1]))
    with pytest.warns(nb.recording.RecordingWarning, match="link 'upper': mesh 'meshes/notmesh.stl' does not parse"):
        info = record(r, tmp_path / "a.html", package_dirs=[tmp_path / "pkgs"])
    assert info["fallback_links"] == ["upper"]
    html = (tmp_path / "a.html").read_bytes()
    assert _embedded(html, (pkg / "fore.dae").read_bytes()[200:400]) or b"fore_0" in html
    objects = {c["path"]: c for c in _commands(html.decode()) if c["type"] == "set_object"}
    assert any(p.endswith("/robot/visuals/fore_0") for p in objects)
    # without the package folder given, the package found in the URDF's ancestors is searched
    # but not embedded (it is no ROS package of the URDF: no package.xml)
    with pytest.warns(nb.recording.RecordingWarning, match="link 'fore'.*outside the URDF's folder"):
        assert record(r, tmp_path / "b.html")["fallback_links"] == ["fore", "upper"]
    del robot
    # textures: one missing, one that is not an image; both DAEs are still drawn
    (folder / "meshes" / "upper.dae").write_text(_box_dae(0.04, 0.4, (1, 1, 1), image="gone.png"))
    (folder / "meshes" / "fake.png").write_text("<html>not an image</html>")
    (folder / "meshes" / "fore.dae").write_text(_box_dae(0.03, 0.4, (1, 1, 1), image="fake.png"))
    urdf = _arm(folder, upper_mesh="meshes/upper.dae", fore_mesh="meshes/fore.dae")
    (folder / "meshes" / "upper.dae").write_text(_box_dae(0.04, 0.4, (1, 1, 1), image="gone.png"))
    (folder / "meshes" / "fore.dae").write_text(_box_dae(0.03, 0.4, (1, 1, 1), image="fake.png"))
    with pytest.warns(nb.recording.RecordingWarning) as said:
        info = record(r, tmp_path / "c.html")
    messages = " | ".join(str(w.message) for w in said)
    assert "texture 'gone.png' is missing; the mesh is drawn without it" in messages
    assert "texture 'fake.png' does not parse as an image" in messages
    assert info["fallback_links"] == []
    objects = {c["path"]: c for c in _commands((tmp_path / "c.html").read_text()) if c["type"] == "set_object"}
    for link in ("upper", "fore"):
        obj = next(c for p, c in objects.items() if p.endswith(f"/robot/visuals/{link}_0"))
        assert obj["object"]["object"]["resources"] == {} and "<image " not in obj["object"]["object"]["data"]


def test_a_texture_inside_the_folder_is_embedded(tmp_path: Path) -> None:
    folder = tmp_path / "arm"
    urdf = _arm(folder)
    (folder / "meshes" / "skin.png").write_bytes(_png((200, 30, 30)))
    (folder / "meshes" / "upper.dae").write_text(_box_dae(0.04, 0.4, (1, 1, 1), image="skin.png"))
    r = _crafted_result(urdf, np.zeros((2, 2)), np.zeros((2, 2)), np.array([0.0, 0.1]))
    record(r, tmp_path / "t.html", ghost=False)
    cmds = _commands((tmp_path / "t.html").read_text())
    obj = next(c for c in cmds if c["type"] == "set_object" and c["path"].endswith("/robot/visuals/upper_0"))
    (key, uri), = obj["object"]["object"]["resources"].items()  # fmt: skip
    assert key == "t0.png" and uri.endswith(__import__("base64").b64encode(_png((200, 30, 30))).decode())


HOSTILE = "</title><script>document.documentElement.setAttribute('data-pwned','1')</script>"
HOSTILE_IMG = "<img src=x onerror=\"document.documentElement.setAttribute('data-pwned','2')\">"


def test_hostile_names_are_escaped(tmp_path: Path) -> None:
    """Issue 34.2: a label or a robot, link, joint or folder name such as
    </title><script>...</script> landed unescaped in the page's head."""
    folder = tmp_path / HOSTILE_IMG.replace("/", "")
    names = {"robot": HOSTILE, "base": "b" + HOSTILE_IMG, "j1": HOSTILE + "1", "upper": HOSTILE + "u",
             "j2": HOSTILE_IMG + "2", "fore": HOSTILE_IMG + "f"}  # fmt: skip
    urdf = _arm(folder, **names)
    r = _crafted_result(urdf, np.zeros((3, 2)), np.zeros((3, 2)), np.array([0.0, 0.05, 0.1]))
    r.config["label"] = HOSTILE + HOSTILE_IMG
    record(r, tmp_path / "names.html")
    html = (tmp_path / "names.html").read_text()
    head = html[: html.index("<script>")]
    assert "<script>document" not in html and "<img src=x" not in html
    assert "&lt;/title&gt;&lt;script&gt;document" in head and head.count("<title>") == 1
    paths = [c["path"] for c in _commands(html) if c["type"] == "set_object"]
    assert any(HOSTILE_IMG + "f" in p for p in paths)  # the names reach the scene, as data


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_chromium_runs_no_script_from_hostile_names(tmp_path: Path) -> None:
    """The page with hostile names everywhere (title, scene tree and its control panel) runs none
    of them: the DOM after load carries no marker attribute, and the title reads as text."""
    test_hostile_names_are_escaped(tmp_path)
    page = tmp_path / "names.html"
    dom = _dump_dom(page)
    assert '<div id="meshcat-pane"' in dom and "canvas" in dom  # the viewer ran
    assert "data-pwned=" not in dom.replace("data-pwned','", "")  # neither marker was set
    assert re.search(r"<title>nlinkbln: &lt;/title&gt;&lt;script&gt;", dom)


def _dump_dom(html: Path, timeout: float = 90.0) -> str:
    """The DOM of ``html`` after load, as headless Chromium serialises it."""
    profile = tempfile.mkdtemp()
    try:
        cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--use-angle=swiftshader", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={profile}",
               "--virtual-time-budget=3000", "--dump-dom", html.resolve().as_uri()]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, timeout=timeout, start_new_session=True)
        return out.stdout.decode(errors="replace")
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def _nlinkbln() -> str:
    exe = Path(sys.executable).with_name("nlinkbln")
    return str(exe) if exe.exists() else "nlinkbln"


def test_a_meshcat_py_in_the_working_folder_is_not_run(tmp_path: Path, paper_result: Path) -> None:
    """Issue 34.3: `record` in a folder holding meshcat.py ran it (the server was started with the
    working folder first on its path)."""
    work = tmp_path / "work"
    work.mkdir()
    marker = tmp_path / "ran"
    for mod in ("meshcat", "zmq", "tornado", "umsgpack"):
        (work / f"{mod}.py").write_text(f"open({str(marker)!r}, 'a').write({mod!r} + '\\n')\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONSAFEPATH"}
    done = subprocess.run([_nlinkbln(), "record", str(paper_result), "--out", str(tmp_path / "m.html"), "--fps", "5"],
                          cwd=work, env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert not marker.exists(), marker.read_text()
    assert (tmp_path / "m.html").stat().st_size > 100_000


def _children(pid: int) -> list[int]:
    """Live descendants of ``pid`` whose command line runs the meshcat server."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
            cmd = (p / "cmdline").read_bytes()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if b"meshcat.servers.zmqserver" in cmd and fields[0] != "Z" and int(fields[1]) == pid:
            out.append(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2 :].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_the_meshcat_server_dies_with_record(tmp_path: Path, sig: signal.Signals) -> None:
    """Issue 34.5: `nlinkbln record` killed while it writes its frames: its server is gone. (On
    ab282dc this one passed here too: a server that is being written to dies of its broken
    pipe; the idle server of the next test did not.)"""
    t = np.linspace(0.0, 60.0, 6001)
    q = 0.3 * np.sin(np.column_stack([t, 2 * t]))
    long = _crafted_result("paper-2dof", q, q, t).save(tmp_path / "long.npz")
    proc = subprocess.Popen([_nlinkbln(), "record", str(long), "--out", str(tmp_path / "l.html"), "--fps", "300"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    servers: list[int] = []
    deadline = time.monotonic() + 240
    while not servers and proc.poll() is None and time.monotonic() < deadline:
        servers = _children(proc.pid)
        time.sleep(0.02)
    assert servers, (
        f"no meshcat server seen (exit {proc.poll()}: {proc.stderr.read().decode()[-300:] if proc.poll() is not None else ''})"
    )
    time.sleep(0.5)  # into the frames
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode in (-sig, 128 + sig)  # SIGKILL kills; SIGTERM/SIGHUP end as an interrupt, 128 + signal
    deadline = time.monotonic() + 30
    while _alive(servers[0]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(servers[0])
    assert not (tmp_path / "l.html").exists()


def test_record_budgets(tmp_path: Path, paper_result: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 34.16: --fps 1e6 hung, a crafted time axis asked for 224 GiB: one line, exit 2, before
    anything is loaded."""
    assert main(["record", str(paper_result), "--out", str(tmp_path / "o.html"), "--fps", "1e6"]) == 2
    err = capsys.readouterr().err
    assert "makes 1e+06 frames, beyond the budget of 20000; lower fps (--fps)" in err and err.count("\n") == 1
    far = _crafted_result("paper-2dof", np.zeros((2, 2)), np.zeros((2, 2)), np.array([0.0, 1e12]))
    assert main(["record", str(far.save(tmp_path / "far.npz")), "--out", str(tmp_path / "o.html")]) == 2
    err = capsys.readouterr().err
    assert "1e+12 s of motion at 30 fps and speed 1 makes 3e+13 frames, beyond the budget" in err
    assert not (tmp_path / "o.html").exists()


def test_mesh_and_texture_budgets(tmp_path: Path) -> None:
    """Issue 34.16: a 2 GiB sparse mesh cost 4.4 GB of memory and a 300 MB texture 5.1 GB; both
    are now refused by their size, before they are read (a sparse file costs no disk)."""
    folder = tmp_path / "arm"
    urdf = _arm(folder, upper_mesh="meshes/huge.stl")
    with open(folder / "meshes" / "huge.stl", "wb") as fh:
        fh.truncate(2 << 30)
    with open(folder / "meshes" / "huge.png", "wb") as fh:
        fh.truncate(300 << 20)
    (folder / "meshes" / "fore.dae").write_text(_box_dae(0.03, 0.4, (1, 1, 1), image="huge.png"))
    r = _crafted_result(urdf, np.zeros((2, 2)), np.zeros((2, 2)), np.array([0.0, 0.1]))
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.warns(nb.recording.RecordingWarning) as said:
        info = record(r, tmp_path / "b.html")
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    messages = " | ".join(str(w.message) for w in said)
    assert "huge.stl' is 2147 MB, beyond the budget of 134 MB per mesh" in messages
    assert "texture 'huge.png' is 315 MB, beyond the budget of 34 MB per texture" in messages
    assert info["fallback_links"] == ["upper"] and grown_mb < 500, grown_mb


def _npz_with(tmp_path: Path, source: Path, name: str, **change: object) -> Path:
    """A copy of a result file with arrays replaced (None: removed) or its meta changed."""
    import json

    with np.load(source) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in change.items():
        if k == "meta":
            meta = json.loads(str(arrays["meta_json"]))
            v(meta)  # type: ignore[operator]
            arrays["meta_json"] = np.array(json.dumps(meta))
        elif v is None:
            arrays.pop(k)
        else:
            arrays[k] = np.asarray(v)
    out = tmp_path / f"{name}.npz"
    np.savez(out, **arrays)
    return out


@pytest.mark.parametrize(
    ("name", "change", "message"),
    [
        ("no_q", {"q": None}, "result is missing arrays"),
        ("flat_q", {"q": np.zeros(31)}, "q must be a 2-D array of numbers, got shape (31,)"),
        ("text_t", {"t": np.array(["a"] * 31)}, "t must be a 1-D array of numbers"),
        ("short_qd", {"qd": np.zeros((5, 2))}, "q (31, 2) and qd (5, 2) must both be (len(t) = 31, joints)"),
        ("nan_q", {"q": np.full((31, 2), np.nan)}, "q holds non-finite values"),
        ("unsorted", {"t": np.linspace(1, 0, 31)}, "the time axis t is not sorted"),
        ("no_plant", {"meta": lambda m: m["config"].pop("plant")}, "config.plant is missing"),
        ("plant_text", {"meta": lambda m: m["config"].update(plant="x")}, "config.plant is missing"),
        ("robot_number", {"meta": lambda m: m["config"]["plant"].update(robot=5)}, "config.plant.robot is missing"),
        ("locks", {"meta": lambda m: m["config"]["plant"].update(locked_joints=5)}, "locked_joints must be"),
        ("config_list", {"meta": lambda m: m.update(config=[1])}, "its config is not a table"),
        ("meta_list", {"meta": lambda m: m.update(status=[1], joint_names=7)}, None),
    ],
)
def test_a_crafted_result_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, change: dict, message: str | None
) -> None:
    """Issue 34.17: record on crafted result files (missing keys, wrong shapes, wrong dtypes)
    gave tracebacks."""
    r = _crafted_result("paper-2dof", np.zeros((31, 2)), np.zeros((31, 2)), np.linspace(0, 1, 31))
    src = r.save(tmp_path / "good.npz")
    bad = _npz_with(tmp_path, src, name, **change)
    code = main(["record", str(bad), "--out", str(tmp_path / "o.html")])
    err = capsys.readouterr().err
    if message is None:  # fields the recording does not read: it records
        assert code == 0, err
        return
    assert code == 2 and err.count("\n") == 1 and err.startswith("nlinkbln: error:"), err
    assert message in err, err
    assert not (tmp_path / "o.html").exists()


def test_ur5_skeleton_is_framed_from_outside(tmp_path: Path) -> None:
    """Issue 29.8: ur5's skeleton camera sat inside its inertia ellipsoids (the framing used the
    frames' origins only). The camera now stands outside the sphere around every visual's box."""
    robot = nb.load_robot("ur5")
    r = _crafted_result("ur5", np.zeros((2, robot.n)), np.zeros((2, robot.n)), np.array([0.0, 0.1]))
    record(r, tmp_path / "s.html", visual="skeleton", ghost=False, path_line=False)
    cmds = _commands((tmp_path / "s.html").read_text())
    cam = next(
        c for c in cmds if c["type"] == "set_property" and c["path"].endswith("/Cameras/default/rotated/<object>")
    )
    shift = next(c for c in cmds if c["type"] == "set_transform" and c["path"].endswith("/meshcat/robot"))
    x, y, z = cam["value"]
    camera = np.array([x, -z, y])  # meshcat's Y-up frame back to the world's
    centre = -np.array(shift["matrix"]).reshape(4, 4, order="F")[:3, 3]
    model, vmodel = robot.visual_model("skeleton")
    import pinocchio as pin

    data, gdata = model.createData(), vmodel.createData()
    pin.forwardKinematics(model, data, robot.to_pinocchio(np.zeros(robot.n)))
    pin.updateGeometryPlacements(model, data, vmodel, gdata)
    far = 0.0
    for i, obj in enumerate(vmodel.geometryObjects):  # the farthest surface point of each ellipsoid and capsule
        g = obj.geometry
        reach = float(np.max(g.radii)) if hasattr(g, "radii") else float(g.radius + g.halfLength)
        far = max(far, float(np.linalg.norm(gdata.oMg[i].translation - centre)) + reach)
    assert np.linalg.norm(camera) > 1.2 * far, (np.linalg.norm(camera), far)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGKILL])
def test_an_idle_meshcat_server_dies_with_its_process(sig: signal.Signals) -> None:
    """Issue 34.5: a process inside ``meshcat_server()`` ended by SIGTERM or SIGHUP left the
    server running with no parent (ab282dc: alive 3 s later, for all three signals). The signal
    handlers stop it, and for SIGKILL (no handler runs) the kernel does (PR_SET_PDEATHSIG)."""
    code = "import time\nfrom nlinkbln.recording import meshcat_server\nwith meshcat_server():\n    print('in', flush=True)\n    time.sleep(120)\n"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "in"
    servers = _children(proc.pid)
    assert len(servers) == 1
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode == -sig  # the signal still ends the process as it did
    deadline = time.monotonic() + 20
    while _alive(servers[0]) and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = _alive(servers[0])
    if alive:
        os.kill(servers[0], signal.SIGKILL)
    assert not alive
