"""Every example runs with small arguments."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _load(name: str):  # noqa: ANN202
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses and numba look the module up by name
    spec.loader.exec_module(mod)
    return mod


def test_reproduce_paper(tmp_path: Path) -> None:
    rep = _load("reproduce_paper").main(duration=0.2, out=str(tmp_path), jobs=2)
    assert len(rep.results) == 15 and (tmp_path / "REPORT.md").is_file()


@pytest.mark.parametrize("controller", ["state-feedback", "model-based"])
def test_any_urdf(tmp_path: Path, prismatic_urdf: Path, controller: str) -> None:
    r = _load("any_urdf").main(str(prismatic_urdf), controller, 0.3, str(tmp_path))
    assert r.status == "completed" and (tmp_path / "error.png").is_file()


def test_record_motion(tmp_path: Path) -> None:
    info = _load("record_motion").main(duration=0.3, out=str(tmp_path / "m.html"))
    assert info["frames"] == 10 and (tmp_path / "m.html").stat().st_size == info["bytes"]


def test_chain_cost(capsys: pytest.CaptureFixture[str]) -> None:
    _load("chain_cost").main(
        ["--duration", "0.1", "--sizes", "2,3", "--repeats", "1", "--controllers", "pd,state-feedback"]
    )
    lines = capsys.readouterr().out.strip().splitlines()
    rows = [line.split() for line in lines[1:]]
    assert [(r[0], r[1]) for r in rows] == [("2", "pd"), ("2", "state-feedback"), ("3", "pd"), ("3", "state-feedback")]
    assert all(len(r) == 7 for r in rows)  # a failed run would append its status


def test_chain_cost_ratios_are_issue_32s() -> None:
    """Steps 28/14, cost 28/7 (wall and CPU) and output over state feedback, from the cells' figures."""
    cell = lambda wall, steps: {"wall": wall, "cpu": wall / 2, "steps": steps}  # noqa: E731
    cells = {
        (7, "state-feedback"): cell(0.1, 500),
        (14, "state-feedback"): cell(0.4, 1000),
        (28, "state-feedback"): cell(1.5, 2500),
        (28, "output-feedback"): cell(3.0, 4000),
    }
    lines = _load("chain_cost")._ratios(cells)
    assert lines == [
        "state-feedback: steps 28/14 = 2.50 (target <= 3)",
        "state-feedback: cost 28/7 = 15.0 wall, 15.0 cpu (target <= 20)",
        "n = 28: cost OF/SF = 2.00 wall, 2.00 cpu (target <= 2)",
    ]


def test_mujoco_loop(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("mujoco")
    tables = _load("mujoco_loop").main(["--duration", "0.1", "--robots", "ur5"])
    rows = tables["ur5"]
    assert [r["plant"] for r in rows] == ["simulate()", "pinocchio", "mujoco", "pinocchio", "mujoco"]
    assert all(r["status"] == "completed" and r["e1_over_b"] < 1 for r in rows)
    assert "dynamics agreement" in capsys.readouterr().out


def test_custom_controller_runs_unchanged_in_the_loops(capsys: pytest.CaptureFixture[str]) -> None:
    """A controller written outside the package (record, kernel, class) in simulate, evaluate, Runtime."""
    import numpy as np

    import nlinkbln as nb
    from nlinkbln.runtime import Runtime

    mod = _load("custom_controller")
    peaks = mod.main(["--duration", "0.5"])
    assert peaks["barrier-pd (log)"] < 0.5 * peaks["pd + gravity"]
    plant = nb.Plant(nb.load_robot("paper-2dof"), deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none())
    ctrl = mod.BarrierPD(kp=400.0, kd=40.0, barrier=nb.LogBarrier(0.005))
    q, dq = np.array([0.001, -0.002]), np.array([0.1, 0.0])
    out = nb.evaluate(plant, ctrl, t=0.0, q=q, dq=dq)
    qd, dqd, _ = nb.Sinusoid.paper()(0.0, 2)
    e1 = q - qd
    expected = plant.robot.gravity(q) - 400.0 * e1 - 40.0 * (dq - dqd) - e1 / (0.005**2 - e1**2)
    np.testing.assert_allclose(out["tau"], expected, rtol=1e-12)
    rt = Runtime(plant, ctrl, dt=1e-3, hold="start")
    rt.reset(q, dq)
    np.testing.assert_allclose(rt.step(0.0, q, dq), expected, rtol=1e-12)
    # the package's cached kernels hold no type of that module: a process that cannot import it
    # still loads them (the model-based and PD laws share the package's prepare kernel)
    code = (
        "import nlinkbln as nb\n"
        "p = nb.Plant(nb.load_robot('paper-2dof'))\n"
        "for c in (nb.ModelBased(), nb.PDGravity()):\n"
        "    assert nb.simulate(p, c, duration=0.01, integrator='rk4').status == 'completed'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=EXAMPLES.parent.parent)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
def test_a_controller_outside_the_package_is_named_by_import_path(robot: str, tmp_path: Path) -> None:
    """Issue 20.3 (the registry part): copied into an empty folder, the example's class runs as
    --controller custom_controller:BarrierPD in simulate and check, designed for the robot by its
    design_for (ur5's gains, not the paper's), and its result's TOML names it by that path."""
    import shutil
    import subprocess
    import sys

    shutil.copy(EXAMPLES / "custom_controller.py", tmp_path / "custom_controller.py")
    exe = Path(sys.executable).parent / "nlinkbln"
    spec = "custom_controller:BarrierPD"
    run = subprocess.run([str(exe), "simulate", "--robot", robot, "--controller", spec, "--duration", "0.3",
                          "--out", "run", "--no-plots", "--quiet"], cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert run.returncode == 0, run.stderr
    check = subprocess.run([str(exe), "check", robot, "--controller", spec, "--duration", "0.3", "--json"],
                           cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert check.returncode == 0, check.stderr
    import json

    row = json.loads(check.stdout)[0]
    assert row["controller"] == spec and row["passed"]
    r = nb.SimulationResult.load(tmp_path / "run" / "result.npz")
    assert r.config["controller"]["type"] == spec and r.status == "completed"
    kp = np.asarray(r.config["controller"]["kp"], dtype=float)
    if robot == "ur5":  # scaled per joint by the generic PD design: the shoulder far stiffer than the wrist
        assert kp.ndim == 1 and kp.max() / kp.min() > 10
    bad = subprocess.run([str(exe), "simulate", "--controller", "custom_controller:Nope", "--print-config"],
                         cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "has no 'Nope'" in bad.stderr


def test_custom_barrier_and_deadzone_examples_run(capsys: pytest.CaptureFixture[str]) -> None:
    peaks = _load("custom_barrier").main(["--duration", "0.3"])
    assert 0 < peaks["exp"] < 1 and 0 < peaks["log"] < 1 and peaks["exp"] != peaks["log"]
    peaks = _load("custom_deadzone").main(["--duration", "0.3"])
    assert 0 < peaks["smooth"] < 1 and 0 < peaks["linear"] < 1 and peaks["smooth"] != peaks["linear"]
    assert capsys.readouterr().out.count("completed") == 4


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
def test_custom_barrier_and_deadzone_evaluate_their_own_maths(robot: str) -> None:
    """Issue 28.2: evaluate()'s barrier term is the class's own term() (and the exponential
    barrier's formula, written out here), its received torque the class's own D(tau)."""
    import dataclasses

    cb, cd = _load("custom_barrier"), _load("custom_deadzone")
    exp = nb.Experiment.for_robot(robot, controller="state-feedback")
    log = exp.controller.barrier
    dz = cd.SmoothDeadzone(b_r=2.0, b_l=-3.0, m_r=1.2, m_l=0.8, s=0.3)
    exp = dataclasses.replace(
        exp, controller=exp.controller.with_barrier(cb.ExpBarrier(log.b, log.log_weight())), deadzone=dz,
        saturation=False,
    )  # fmt: skip
    plant, ctrl, ref = exp.build()
    n = plant.n
    b, kappa = ctrl.barrier.bound(n), ctrl.barrier.weights(n)
    e1 = 0.7 * b * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    qd, dqd, _ = ref(0.0, n)
    out = nb.evaluate(plant, ctrl, ref, t=0.0, q=qd + e1, dq=dqd)
    e1 = out["e1"]  # (q_d + e1) - q_d, rounded
    np.testing.assert_array_equal(out["barrier"], ctrl.barrier.term(e1))
    d = b**2 - e1**2
    np.testing.assert_allclose(out["barrier"], kappa * b**2 * e1 * np.exp(e1**2 / d) / d**2, rtol=1e-13)
    np.testing.assert_array_equal(out["dtau"], dz(out["tau"]))

    def softplus(x: np.ndarray) -> np.ndarray:
        return np.logaddexp(0.0, x)

    tau = np.array([-40.0, -3.1, -0.5, 0.0, 1.9, 2.2, 50.0])
    D = 1.2 * 0.3 * softplus((tau - 2.0) / 0.3) - 0.8 * 0.3 * softplus((-3.0 - tau) / 0.3)
    np.testing.assert_allclose(dz(tau[:, None])[:, 0], D, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(dz.inverse(D[:, None])[:, 0], tau, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
@pytest.mark.parametrize(
    "option, spec, builtin",
    [("--barrier", "custom_barrier:ExpBarrier", "log"), ("--deadzone", "custom_deadzone:SmoothDeadzone", "linear")],
)
def test_a_barrier_or_deadzone_outside_the_package_runs_by_import_path(
    robot: str, option: str, spec: str, builtin: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 28.2: from an empty folder, with the examples on PYTHONPATH, ``--barrier
    custom_barrier:ExpBarrier`` (``--deadzone custom_deadzone:SmoothDeadzone``) runs that class's
    maths (the run differs from the built-in one's); the saved result names it by import path,
    and a run of the configuration read back from the result gives the same numbers."""
    import os

    exe = Path(sys.executable).parent / "nlinkbln"
    env = dict(os.environ, PYTHONPATH=str(EXAMPLES))

    def run(*args: str) -> nb.SimulationResult:
        common = ("--duration", "0.2", "--no-plots", "--quiet", "--out", args[-1])
        done = subprocess.run([str(exe), "simulate", *args[:-1], *common], cwd=tmp_path, env=env,
                              capture_output=True, text=True)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return nb.SimulationResult.load(tmp_path / args[-1] / "result.npz")

    assert not any(tmp_path.iterdir())
    mine = run("--robot", robot, option, spec, "mine")
    other = run("--robot", robot, option, builtin, "builtin")
    assert mine.status == other.status == "completed"
    saved = mine.config["controller"]["barrier"] if option == "--barrier" else mine.config["plant"]["deadzone"]
    assert saved["type"] == spec
    assert np.abs(mine.e1 - other.e1).max() > 1e-3 * np.abs(other.e1).max()
    monkeypatch.syspath_prepend(str(EXAMPLES))
    (tmp_path / "again.toml").write_text(nb.Experiment.from_result(mine).to_toml())
    again = run("--config", "again.toml", "again")
    np.testing.assert_array_equal(again.t, mine.t)
    np.testing.assert_array_equal(again.e1, mine.e1)
    np.testing.assert_array_equal(again.tau, mine.tau)
