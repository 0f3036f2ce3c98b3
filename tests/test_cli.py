"""The command line: outputs, bad input (exit 2, one line), TOML round trip, interrupt."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.cli import main


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_writes_result_summary_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(
        capsys, "simulate", "--controller", "output-feedback", "--duration", "0.2", "--out", str(tmp_path), "--quiet"
    )
    assert code == 0, err
    r = nb.SimulationResult.load(tmp_path / "result.npz")
    assert r.status == "completed" and r.t[-1] == pytest.approx(0.2)
    s = json.loads((tmp_path / "summary.json").read_text())
    for key in ("status", "max_abs_e1", "rms_e1_after_5s", "max_abs_tau", "bound", "duration", "dt", "wall_seconds"):
        assert key in s
    assert s["bound"] == [0.005, 0.005] and s["duration"] == 0.2 and s["dt"] == 1e-4
    assert s["max_abs_e1"] == pytest.approx(r.max_abs_e1().tolist())
    for name in ("tracking", "error", "torque", "weights"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000


def test_paper_defaults(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "simulate", "--print-config")
    assert code == 0
    exp = nb.experiment.Experiment.from_toml(out)
    c = exp.controller
    assert isinstance(c, nb.StateFeedback) and c.k1 == 5.0 and c.K2 == 5.0 and c.barrier == nb.LogBarrier(0.005)
    assert (
        exp.duration == 20.0 and isinstance(exp.deadzone, nb.NonlinearDeadzone) and exp.reference == nb.Sinusoid.paper()
    )


def test_flags_override(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(
        capsys,
        "simulate",
        "--controller",
        "model-based",
        "--unconstrained",
        "--bound",
        "0.01",
        "--k1",
        "7",
        "--k2",
        "8,9",
        "--deadzone",
        "none",
        "--disturbance",
        "none",
        "--dt",
        "5e-5",
        "--duration",
        "3",
        "--print-config",
    )
    assert code == 0
    exp = nb.experiment.Experiment.from_toml(out)
    c = exp.controller
    assert isinstance(c, nb.ModelBased) and c.barrier == nb.Quadratic(0.01) and c.k1 == 7.0 and c.K2 == (8.0, 9.0)
    assert isinstance(exp.deadzone, nb.NoDeadzone) and exp.disturbance == nb.Disturbance.none()
    assert exp.dt == 5e-5 and exp.duration == 3.0


def test_toml_round_trip_gives_the_same_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], prismatic_urdf: Path
) -> None:
    code, out, _ = run(capsys, "simulate", "--robot", str(prismatic_urdf), "--duration", "0.1", "--print-config")
    assert code == 0
    cfg = tmp_path / "exp.toml"
    cfg.write_text(out)
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        run(
            capsys,
            "simulate",
            "--robot",
            str(prismatic_urdf),
            "--duration",
            "0.1",
            "--out",
            str(a),
            "--no-plots",
            "--quiet",
        )[0]
        == 0
    )
    assert run(capsys, "simulate", "--config", str(cfg), "--out", str(b), "--no-plots", "--quiet")[0] == 0
    ra, rb = nb.SimulationResult.load(a / "result.npz"), nb.SimulationResult.load(b / "result.npz")
    np.testing.assert_array_equal(ra.q, rb.q)
    np.testing.assert_array_equal(ra.tau, rb.tau)
    # and printing the loaded config again gives the same text
    assert run(capsys, "simulate", "--config", str(cfg), "--print-config")[1] == out


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
def test_switching_controller_keeps_settings(robot: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--config X --controller KIND: the controller is the robot's design for KIND (issue 19.8: it kept
    the old kind's fields, the paper's on ur5); the plant, reference and run settings stay."""
    from nlinkbln.experiment import generic_defaults
    from nlinkbln.paper import paper_controller

    for old, new in (("output-feedback", "state-feedback"), ("pd", "model-based")):
        args = ("--robot", robot, "--controller", old, "--deadzone", "linear", "--duration", "0.3")
        code, out, _ = run(capsys, "simulate", *args, "--print-config")
        cfg = tmp_path / f"{old}.toml"
        cfg.write_text(out)
        base = nb.Experiment.from_toml(out)
        code, out, _ = run(capsys, "simulate", "--config", str(cfg), "--controller", new, "--print-config")
        got = nb.Experiment.from_toml(out)
        design = (
            paper_controller(new)
            if robot == "paper-2dof"
            else generic_defaults(nb.load_robot(robot), controller=new).controller
        )
        assert got.controller == design
        assert (got.deadzone, got.reference, got.duration, got.disturbance) == (
            base.deadzone, base.reference, 0.3, base.disturbance,
        )  # fmt: skip


def _write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    ("args", "msg"),
    [
        (["simulate", "--robot", "/nonexistent/arm.urdf", "--out", "x"], "does not exist"),
        (["simulate", "--robot", "robotnik", "--out", "x"], "unknown robot 'robotnik'"),
        (["simulate", "--dt", "0", "--out", "x"], "dt must be a finite number > 0"),
        (["simulate", "--dt=-1e-4", "--out", "x"], "dt must be a finite number > 0"),
        (["simulate", "--dt", "fast", "--out", "x"], "argument --dt: invalid float value: 'fast'"),
        (["simulate", "--k1", "a,b", "--out", "x"], "expected a number or comma-separated numbers"),
        (["simulate", "--bound", "0", "--out", "x"], "bound b must be > 0"),
        (["simulate", "--bound=-0.1", "--out", "x"], "bound b must be > 0"),
        (["simulate", "--k1=-5", "--duration", "0.01", "--out", "x"], "k1 must be > 0"),
        (["simulate", "--k2", "0", "--duration", "0.01", "--out", "x"], "K2 must be > 0"),
        (["simulate", "--q0", "0.01,0", "--duration", "0.01", "--out", "x"], "initial error"),
        (["simulate", "--q0", "0,0,0", "--out", "x"], "q0 has 3 entries but the robot has 2 joints"),
        (["simulate", "--config", "/nonexistent.toml", "--out", "x"], "config file '/nonexistent.toml' does not exist"),
        (["simulate"], "simulate needs --out DIR"),
        (["record", "/nonexistent/result.npz", "--out", "x.html"], "does not exist"),
        (["info", "solo12"], "has a floating base"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], msg: str
) -> None:
    os.chdir(tmp_path)
    code, _, err = run(capsys, *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nlinkbln: error: ") and msg in lines[0], err
    assert "Traceback" not in err


def test_malformed_and_unsupported_urdf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _write(tmp_path, "bad.urdf", "<robot><link name='a'></robot>")
    code, _, err = run(capsys, "simulate", "--robot", bad, "--out", str(tmp_path / "o"))
    assert code == 2 and "malformed URDF" in err and "bad.urdf" in err
    planar = _write(
        tmp_path,
        "planar.urdf",
        """<robot name="p"><link name="a"/><link name="b"><inertial><mass value="1"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <joint name="slider" type="planar"><parent link="a"/><child link="b"/></joint></robot>""",
    )
    code, _, err = run(capsys, "info", planar)
    assert code == 2 and "joint 'slider' is planar" in err


@pytest.mark.parametrize(
    ("toml", "msg"),
    [
        ('robot = "paper-2dof"\ncolour = "red"\n', "unknown key 'colour'"),
        ('duration = "long"\n', "config.toml.duration: expected a number"),
        ('[controller]\ntype = "StateFeedback"\nk3 = 1.0\n', "StateFeedback has no setting 'k3'"),
        ('[controller]\ntype = "Fuzzy"\n', "unknown type 'Fuzzy'"),
        ('[controller]\ntype = "StateFeedback"\nk1 = [1.0, 2.0, 3.0]\n', "k1 has 3 entries but the robot has 2 joints"),
        ("duration = [\n", "not valid TOML"),
    ],
)
def test_bad_config_names_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, msg: str) -> None:
    cfg = _write(tmp_path, "config.toml", toml)
    code, _, err = run(capsys, "simulate", "--config", cfg, "--out", str(tmp_path / "o"))
    assert code == 2 and msg in err, err


def test_debug_shows_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(nb.RobotModelError):
        main(["--debug", "info", "robotnik"])


def test_robots_info_version(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "robots")
    assert code == 0 and "paper-2dof" in out and "ur5" in out and "panda" in out
    code, out, _ = run(capsys, "info", "panda", "--lock", "panda_finger_joint1", "--lock", "panda_finger_joint2")
    assert code == 0 and "7 actuated joints" in out and "panda_joint7" in out
    assert main(["--version"]) == 0
    assert nb.__version__ in capsys.readouterr().out


def test_help_has_examples(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in ("simulate", "reproduce", "record", "robots", "info", "bench"):
        assert main([cmd, "--help"]) == 0
        assert "example" in capsys.readouterr().out


@pytest.mark.parametrize(("spec", "lock"), [("ur5", []), ("panda", ["panda_finger_joint1", "panda_finger_joint2"])])
def test_generic_defaults_stay_inside_the_bound(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], spec: str, lock: list[str]
) -> None:
    args = ["simulate", "--robot", spec, "--duration", "1.0", "--out", str(tmp_path), "--no-plots"]
    for j in lock:
        args += ["--lock", j]
    code, _, err = run(capsys, *args)
    assert code == 0, err
    assert "generic defaults" in err  # the defaults are printed with the run
    r = nb.SimulationResult.load(tmp_path / "result.npz")
    assert r.status == "completed" and not r.violated()
    assert "generic defaults" in r.config["experiment"]["notes"]  # and stored in the result


def test_prismatic_urdf_defaults(tmp_path: Path, capsys: pytest.CaptureFixture[str], prismatic_urdf: Path) -> None:
    for kind in ("model-based", "state-feedback", "output-feedback"):
        out = tmp_path / kind
        code, _, err = run(
            capsys,
            "simulate",
            "--robot",
            str(prismatic_urdf),
            "--controller",
            kind,
            "--duration",
            "1.0",
            "--out",
            str(out),
            "--no-plots",
            "--quiet",
        )
        assert code == 0, err
        r = nb.SimulationResult.load(out / "result.npz")
        assert r.status == "completed" and not r.violated(), kind


def _sigint_default() -> None:
    """In the child: Ctrl-C as a terminal delivers it, even when the tests run as a background job
    (which inherits SIGINT ignored, and Python then installs no KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_sigint_leaves_a_loadable_result(tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "nlinkbln.cli", "simulate", "--duration", "200", "--out", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        env=env,
        preexec_fn=_sigint_default,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline().decode()  # printed just before the run starts
    assert "state-feedback on paper-2dof" in line
    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=120)  # a hang guard, not a timing: the run would take minutes
    proc.stderr.close()
    assert code == 130
    r = nb.SimulationResult.load(out / "result.npz")
    assert r.status == "interrupted" and 0 < r.t_end < 200 and np.all(np.isfinite(r.q))
    assert not list(out.glob("*.tmp"))


def _one_line_error(err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nlinkbln: error:"), err
    for s in needles:
        assert s in lines[0], err


def test_output_paths_are_checked_before_running(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 9.5: each of these was a traceback with exit 1."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    code, _, err = run(capsys, "simulate", "--duration", "0.01", "--out", str(afile), "--quiet")
    assert code == 2
    _one_line_error(err, "is an existing file")
    code, _, err = run(capsys, "simulate", "--duration", "0.01", "--out", str(afile / "sub"), "--quiet")
    assert code == 2
    _one_line_error(err, "which is a file")
    code, _, err = run(capsys, "reproduce", "--duration", "0.01", "--out", str(afile), "--quiet")
    assert code == 2
    _one_line_error(err, "is an existing file")
    run_dir = tmp_path / "run"
    assert run(capsys, "simulate", "--duration", "0.01", "--out", str(run_dir), "--quiet", "--no-plots")[0] == 0
    code, _, err = run(capsys, "record", str(run_dir / "result.npz"), "--out", str(tmp_path))
    assert code == 2
    _one_line_error(err, "is a directory")
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    code, _, err = run(capsys, "record", str(empty), "--out", str(tmp_path / "m.html"))
    assert code == 2
    _one_line_error(err, "not a readable nlinkbln result")
    code, _, err = run(capsys, "simulate", "--robot", str(tmp_path), "--out", str(run_dir), "--quiet")
    assert code == 2
    _one_line_error(err, "is a directory")


def test_notes_describe_the_values_used(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 9.9: an edited TOML is described by its own numbers, in the output and in the result."""
    code, out, _ = run(capsys, "simulate", "--robot", "ur5", "--print-config")
    assert code == 0
    exp = nb.Experiment.from_toml(out)
    edited = exp.with_bound(0.07).with_gains(k1=3.0, k2=400.0)
    cfg = tmp_path / "exp.toml"
    cfg.write_text(edited.to_toml())
    code, _, err = run(capsys, "simulate", "--config", str(cfg), "--duration", "0.01", "--out", str(tmp_path / "r"))
    assert code == 0, err
    assert "b = 0.07; k1 = 3, K2 = 400" in err and "b = 0.05" not in err and "k1 = K2 = 5" not in err
    r = nb.SimulationResult.load(tmp_path / "r" / "result.npz")
    assert r.config["settings"] == edited.describe() and "b = 0.07" in r.config["settings"]


def test_summary_records_gains_bound_integrator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 9.14: a table of runs can be made from summary.json alone."""
    code, _, err = run(
        capsys, "simulate", "--k1", "6", "--k2", "7,8", "--bound", "0.004,0.006", "--duration", "0.01",
        "--out", str(tmp_path), "--quiet", "--no-plots",
    )  # fmt: skip
    assert code == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["controller"] == "StateFeedback" and s["label"] == "state-feedback"
    assert s["k1"] == [6.0, 6.0] and s["K2"] == [7.0, 8.0] and s["bound"] == [0.004, 0.006]
    assert s["integrator"] in ("rk4", "adaptive") and s["dt"] == 1e-4


def test_early_end_exits_3_with_the_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 11: a run that ends early says why on one line and exits 3; its result is kept."""
    code, _, err = run(
        capsys, "simulate", "--integrator", "rk4", "--bound", "0.0003", "--duration", "0.2", "--no-saturation",
        "--out", str(tmp_path), "--quiet", "--no-plots",
    )  # fmt: skip
    assert code == 3
    last = err.strip().splitlines()[-1]
    assert last.startswith("nlinkbln: step_failed: the step from t = ") and "adaptive" in last
    assert nb.SimulationResult.load(tmp_path / "result.npz").status == "step_failed"
    code, _, err = run(
        capsys, "simulate", "--integrator", "adaptive", "--bound", "0.0003", "--duration", "0.05", "--no-saturation",
        "--out", str(tmp_path / "a"), "--quiet", "--no-plots",
    )  # fmt: skip
    assert code == 0, err
    code, out, _ = run(capsys, "simulate", "--help")
    assert "exit codes:" in out and "3    the run ended early" in out
