"""MuJoCo as a second plant (issue 14.4): the same URDF, the same dynamics, the same loop."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb

pytest.importorskip("mujoco")

from nlinkbln.mujoco_plant import MujocoPlant, compare_dynamics, mujoco_urdf  # noqa: E402
from nlinkbln.runtime import HeldTorquePlant, Runtime, run_loop  # noqa: E402


@pytest.mark.parametrize("name", ["paper-2dof", "ur5", "rpc3"])
def test_mujoco_dynamics_agree_with_pinocchio(robots: dict[str, nb.RobotModel], name: str) -> None:
    mj = MujocoPlant(nb.Plant(robots[name]))
    agree = compare_dynamics(mj, samples=10)
    # the paper arm's point masses get a 1 mm sphere's inertia (4e-7 kg m^2): M moves by 3e-7
    assert agree.mass_matrix < (1e-6 if name == "paper-2dof" else 1e-12)
    assert agree.gravity < 1e-12 and agree.bias < 1e-6


def test_the_import_says_what_it_changed(paper_robot: nb.RobotModel) -> None:
    text, changes = mujoco_urdf(paper_robot)
    assert "<visual" not in text and "<collision" not in text
    assert sum("inertia not positive definite" in c for c in changes) == 2
    assert any("made continuous" in c for c in changes)


def test_a_joint_locked_away_from_zero_is_refused(prismatic_urdf) -> None:  # noqa: ANN001
    robot = nb.load_robot(prismatic_urdf, locked_joints={"shoulder": 0.3})
    with pytest.raises(nb.ConfigurationError, match="locked at 0.3"):
        MujocoPlant(nb.Plant(robot))


@pytest.mark.parametrize("spec, rate", [("ur5", 1000.0), ("paper-2dof", 10000.0), ("rpc3", 1000.0)])
def test_a_loop_on_mujoco_follows_the_pinocchio_plant(robots: dict[str, nb.RobotModel], spec: str, rate: float) -> None:
    """State feedback at a loop rate: MuJoCo's RK4 and Pinocchio's plant, each with the torque held
    over the period, give the same motion (continuous joint and damping included for rpc3)."""
    warnings.simplefilter("ignore", nb.GainWarning)
    exp = nb.Experiment.for_robot(
        spec if spec != "rpc3" else str(robots["rpc3"].urdf_path), controller="state-feedback"
    )
    plant, ctrl, ref = exp.build()
    qd0, dqd0 = ref.start(plant.n)
    runs = [
        run_loop(Runtime(plant, ctrl, ref, dt=1.0 / rate), target, q0=qd0, dq0=dqd0, duration=0.2)
        for target in (HeldTorquePlant(plant), MujocoPlant(plant))
    ]
    for r in runs:
        assert r["status"] == "completed" and np.abs(r["e1"]).max() < ctrl.bound(plant.n).min()
    np.testing.assert_allclose(runs[1]["q"], runs[0]["q"], atol=1e-3 * ctrl.bound(plant.n).min())


def test_mujoco_writes_no_log_into_the_working_folder(
    robots: dict[str, nb.RobotModel], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 19.15: MuJoCo's own warning handler appends to MUJOCO_LOG.TXT in the working folder;
    once nlinkbln has loaded MuJoCo its warnings are Python warnings."""
    import mujoco

    monkeypatch.chdir(tmp_path)
    MujocoPlant(nb.Plant(robots["paper-2dof"]))
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="hinge"/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    d = mujoco.MjData(m)
    d.qvel[0] = float("nan")
    with pytest.warns(UserWarning, match="MuJoCo: Nan, Inf or huge value in QVEL"):
        mujoco.mj_step(m, d)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
