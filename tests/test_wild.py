"""URDFs from the wild (issue 21): mimic joints follow their leader, gripper joints lock by default
whatever the source, and the URDF files written here that no collection ships."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb

FINGER = """<link name="{name}"><inertial><origin xyz="0 0 0.04"/><mass value="0.05"/>
  <inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="2e-6"/></inertial></link>"""

MIMIC_GRIPPER = (
    """<?xml version="1.0"?>
<robot name="mimic_gripper">
  <link name="world"/>
  <joint name="arm" type="revolute"><parent link="world"/><child link="palm"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="50" velocity="1"/></joint>
  <link name="palm"><inertial><origin xyz="0.2 0 0"/><mass value="1.0"/>
    <inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
  <joint name="left_knuckle" type="revolute"><parent link="palm"/><child link="left"/><origin xyz="0.4 0.03 0"/>
    <axis xyz="1 0 0"/><limit lower="0" upper="0.8" effort="10" velocity="2"/></joint>
  """
    + FINGER.format(name="left")
    + """
  <joint name="right_knuckle" type="revolute"><parent link="palm"/><child link="right"/><origin xyz="0.4 -0.03 0"/>
    <axis xyz="1 0 0"/><limit lower="-0.8" upper="0" effort="10" velocity="2"/>
    <mimic joint="left_knuckle" multiplier="-1" offset="0"/></joint>
  """
    + FINGER.format(name="right")
    + """
  <joint name="right_tip" type="revolute"><parent link="right"/><child link="right_tip_link"/><origin xyz="0 0 0.08"/>
    <axis xyz="1 0 0"/><limit lower="-0.8" upper="0.8" effort="10" velocity="2"/>
    <mimic joint="left_knuckle" multiplier="0.5" offset="0.1"/></joint>
  """
    + FINGER.format(name="right_tip_link")
    + """
</robot>"""
)


@pytest.fixture()
def gripper(tmp_path: Path) -> Path:
    p = tmp_path / "mimic_gripper.urdf"
    p.write_text(MIMIC_GRIPPER)
    return p


def test_a_gripper_given_by_path_is_locked_by_default(gripper: Path) -> None:
    """Issue 21.2: its mimic group at the end of the chain is a gripper; locked, the arm runs alone;
    the mimic joints are held where their leader's lock puts them."""
    robot = nb.load_robot(gripper)
    assert robot.joint_names == ("arm",) and set(robot.auto_locked) == {"left_knuckle", "right_knuckle", "right_tip"}
    assert robot.locked_joints["right_tip"] == pytest.approx(0.5 * robot.locked_joints["left_knuckle"] + 0.1)


def test_mimic_joints_follow_their_leader(gripper: Path) -> None:
    """Issue 21.1: unlocked, the leader is the coordinate and the mimic joints add none; M, C and G
    obey eq. (1) and the Christoffel identity C + C^T = M' (Pinocchio's Coriolis matrix of a mimic
    model is not: 0 here, so C is taken through the model without mimic joints)."""
    robot = nb.load_robot(gripper, locked_joints=["arm"])
    assert robot.joint_names == ("left_knuckle",) and robot.mimic
    assert robot.mimic_joints == {"right_knuckle": "left_knuckle", "right_tip": "left_knuckle"}
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(5):
        q, dq, tau = rng.uniform(0.0, 0.8, 1), rng.uniform(-1, 1, 1), rng.uniform(-0.05, 0.05, 1)
        a = robot.forward_dynamics(q, dq, tau)
        M, C, G = robot.mass_matrix(q), robot.coriolis_matrix(q, dq), robot.gravity(q)
        np.testing.assert_allclose(M @ a + C @ dq + G, tau, rtol=1e-9, atol=1e-12)
        Mdot = (robot.mass_matrix(q + h * dq) - robot.mass_matrix(q - h * dq)) / (2 * h)
        np.testing.assert_allclose(C + C.T, Mdot, atol=1e-9)
        assert abs(Mdot[0, 0]) > 1e-7  # the identity is not 0 = 0


def test_the_leader_carries_the_group_by_energy(gripper: Path) -> None:
    """Kinetic energy by the mimic model equals the energy of the unlocked model moving every joint of
    the group at its multiplier times the leader's rate (the definition of a mimic joint)."""
    free = nb.load_robot(gripper, locked_joints=["arm"])
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(gripper))  # no mimic: every joint a coordinate
    data = full.createData()
    ids = {full.names[j]: full.joints[j].idx_q for j in range(1, full.njoints)}
    for q_lead, rate in ((0.0, 1.0), (0.4, -0.7)):
        qf = np.zeros(full.nq)
        vf = np.zeros(full.nv)
        for name, mult, off in (("left_knuckle", 1, 0), ("right_knuckle", -1, 0), ("right_tip", 0.5, 0.1)):
            qf[ids[name]] = mult * q_lead + off
            vf[ids[name]] = mult * rate
        e_full = 0.5 * vf @ (np.triu(pin.crba(full, data, qf)) + np.triu(pin.crba(full, data, qf), 1).T) @ vf
        M = free.mass_matrix(np.array([q_lead]))
        assert 0.5 * rate * M[0, 0] * rate == pytest.approx(e_full, rel=1e-9)


@pytest.mark.parametrize("kind", ["model-based", "state-feedback", "output-feedback", "pd"])
def test_every_controller_runs_an_arm_with_its_mimic_gripper_free(gripper: Path, kind: str) -> None:
    exp = nb.Experiment.for_robot(
        str(gripper), unlocked=("left_knuckle", "right_knuckle", "right_tip"), controller=kind
    )
    robot = exp.load_robot()
    assert robot.joint_names == ("arm", "left_knuckle")
    exp.duration = 0.3
    r = exp.run()
    assert r.status == "completed" and (r.max_abs_e1() / r.bound).max() < 0.5


def test_a_mimic_joint_alone_cannot_be_locked(gripper: Path) -> None:
    with pytest.raises(nb.RobotModelError, match=r"joint 'right_knuckle' mimics 'left_knuckle', which is free"):
        nb.load_robot(gripper, locked_joints=["right_knuckle"])


def test_a_gripper_alone_runs_on_its_leader(tmp_path: Path) -> None:
    """Issue 21.1: a URDF that is only a gripper keeps its joints (nothing else would be left) and
    runs on the leader."""
    text = MIMIC_GRIPPER.replace('<joint name="arm" type="revolute">', '<joint name="arm" type="fixed">')
    p = tmp_path / "hand.urdf"
    p.write_text(text)
    robot = nb.load_robot(p)
    assert robot.joint_names == ("left_knuckle",) and not robot.auto_locked


def test_info_says_the_base_is_fixed_and_reads_well(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 21.6-7: the root link is bolted to the world, said once; one joint is '1 actuated joint';
    a 24-character name does not run into the type column; a joint without an effort limit reads
    'none' in the table and the same in the warning; equal placeholder efforts are flagged all at
    once; locked joints get no warning."""
    from nlinkbln.chain import serial_chain_urdf
    from nlinkbln.cli import main

    text = serial_chain_urdf(3).replace('name="j1"', 'name="a_very_long_joint_name_01"')
    text = text.replace("a_very_long_joint_name_01", "a_very_long_joint_name_01", 1)
    import re

    text = re.sub(r'effort="[^"]*"', 'effort="300"', text)
    p = tmp_path / "kuka_like.urdf"
    p.write_text(text)
    assert main(["info", str(p), "--lock", "j3"]) == 0
    out = capsys.readouterr().out
    assert out.count("is fixed to the world") == 1 and "2 actuated joints" in out
    row = next(line for line in out.splitlines() if line.startswith("a_very_long_joint_name_01"))
    assert row.split()[1] == "revolute"
    warn = [line for line in out.splitlines() if line.startswith("warning:")]
    assert warn == [  # every joint at 300 is flagged, the locked j3 is not mentioned
        "warning: joint 'a_very_long_joint_name_01' has effort 300: looks like a placeholder",
        "warning: joint 'j2' has effort 300: looks like a placeholder",
    ]
    one = tmp_path / "one.urdf"
    one.write_text(re.sub(r'effort="[^"]*"', 'effort="0"', serial_chain_urdf(1)))
    assert main(["info", str(one)]) == 0
    out = capsys.readouterr().out
    assert "1 actuated joint " in out and "has no effort limit (0 or missing)" in out
    assert next(line for line in out.splitlines() if line.startswith("j1")).split()[5] == "none"


def test_equal_placeholder_efforts_are_flagged_together() -> None:
    from nlinkbln.urdf import UrdfReport

    rep = UrdfReport(path=Path("x"), placeholder_efforts={"j1": 300.0, "j2": 300.0, "j7": 300.0})
    assert rep.warnings() == ["joints j1, j2, j7 all have effort 300: looks like a placeholder"]
    assert rep.warnings(skip={"j7"})[0].startswith("joint 'j1' has effort 300")
