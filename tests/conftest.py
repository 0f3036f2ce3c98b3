"""Shared fixtures: small URDFs written by the tests, and the loaded robots."""

from __future__ import annotations

from pathlib import Path

import pytest

import nlinkbln as nb

PRISMATIC_URDF = """<?xml version="1.0"?>
<robot name="rpc3">
  <link name="base"/>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="carriage"/>
    <origin xyz="0 0 0.1"/><axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="200" velocity="1"/>
    <dynamics damping="0.4" friction="0.1"/>
  </joint>
  <link name="carriage">
    <inertial><origin xyz="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><box size="0.2 0.1 0.05"/></geometry></visual>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="carriage"/><child link="upper"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="100" velocity="3"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="upper">
    <inertial><origin xyz="0.25 0 0"/><mass value="1.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><origin xyz="0.25 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.02" length="0.5"/></geometry></visual>
  </link>
  <joint name="wrist" type="continuous">
    <parent link="upper"/><child link="hand"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 1 0"/>
    <limit effort="20" velocity="5"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <visual><origin xyz="0.1 0 0"/><geometry><sphere radius="0.04"/></geometry></visual>
  </link>
  <joint name="tool_mount" type="fixed">
    <parent link="hand"/><child link="tool"/><origin xyz="0.2 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
"""

PANDA_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")


@pytest.fixture(scope="session")
def prismatic_urdf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-joint URDF: prismatic, revolute and continuous, plus a fixed joint."""
    path = tmp_path_factory.mktemp("urdf") / "rpc3.urdf"
    path.write_text(PRISMATIC_URDF)
    return path


@pytest.fixture(scope="session")
def paper_robot() -> nb.RobotModel:
    """The built-in paper arm."""
    return nb.load_robot("paper-2dof")


@pytest.fixture(scope="session")
def robots(prismatic_urdf: Path) -> dict[str, nb.RobotModel]:
    """Robots of several sizes and joint kinds."""
    return {
        "paper-2dof": nb.load_robot("paper-2dof"),
        "ur5": nb.load_robot("ur5"),
        "panda": nb.load_robot("panda", locked_joints=PANDA_FINGERS),
        "rpc3": nb.load_robot(prismatic_urdf),
    }
