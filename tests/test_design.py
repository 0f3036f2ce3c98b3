"""The generic design at its limits (issue 19.11): the bandwidth ceiling warns, and each joint's
networks read its own input scales."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.experiment import DesignWarning

# a 20 g hand 1 cm from its joint, 0.6 m out on a 3 kg link (effort limits 200 and 5 N m): its
# gravity needs 273 rad/s of bandwidth where the design stops at 60
LIGHT_HAND = """<?xml version="1.0"?>
<robot name="light_hand">
  <link name="base"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="200" velocity="3"/>
  </joint>
  <link name="arm">
    <inertial><origin xyz="0.3 0 0"/><mass value="3.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.09"/></inertial>
  </link>
  <joint name="hand_joint" type="revolute">
    <parent link="arm"/><child link="hand"/><origin xyz="0.6 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="5" velocity="3"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0.01 0 0"/><mass value="0.02"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
</robot>
"""


def test_the_bandwidth_ceiling_warns_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 19.11: state and output feedback reach 0.70 b on that hand with no word; now the design
    warns, naming the joint and the fixes, before anything runs (and on the command line in one line)."""
    path = tmp_path / "hand.urdf"
    path.write_text(LIGHT_HAND)
    with pytest.warns(
        DesignWarning, match=r"joint 'hand_joint'.*stops at 60 rad/s.*--lock hand_joint.*raise the bound"
    ):
        nb.Experiment.for_robot(str(path))
    from nlinkbln.cli import main

    assert main(["simulate", "--robot", str(path), "--print-config"]) == 0
    err = capsys.readouterr().err
    assert err.count("nlinkbln: warning:") == 1 and "hand_joint" in err and "\n" == err[-1] and err.count("\n") == 1
    for robot in ("paper-2dof", "ur5", "panda"):  # arms the design holds: no warning
        with warnings.catch_warnings():
            warnings.simplefilter("error", DesignWarning)
            nb.Experiment.for_robot(robot)


def test_each_joint_reads_its_own_network_scales() -> None:
    """Issue 19.11: one input scale for all joints (the shoulder's) left ur5's wrist deadzone network
    flat across its deadzone band (the basis moved by 3.9e-5); per-joint scales let it see it."""
    exp = nb.Experiment.for_robot("ur5")
    net = exp.controller.deadzone_network
    r = np.asarray(net.input_scale, dtype=float)
    assert r.shape == (6, 4) and r[:, 0].max() / r[:, 0].min() > 10  # torque scales per joint
    br = np.asarray(exp.deadzone.b_r, dtype=float)
    wrist = 5
    lo, hi = np.zeros(4), np.zeros(4)
    lo[0], hi[0] = -br[wrist] / r[wrist, 0], br[wrist] / r[wrist, 0]
    assert np.abs(net.basis(hi) - net.basis(lo)).max() > 1e-3
    # the kernel divides joint i's four signals by row i: evaluate() equals the unscaled network fed
    # the scaled signals, joint by joint
    plant, ctrl, ref = exp.build()
    import dataclasses

    z = ctrl.initial_state(6, np.zeros(6), np.zeros(6))
    z[:] = np.random.default_rng(1).normal(scale=0.1, size=z.size)
    q = ref(0.3, 6)[0] + 0.002
    out = nb.evaluate(plant, ctrl, ref, t=0.3, q=q, dq=ref(0.3, 6)[1], z=z)
    flat = dataclasses.replace(ctrl, network=dataclasses.replace(ctrl.network, input_scale=1.0))
    other = nb.evaluate(plant, flat, ref, t=0.3, q=q, dq=ref(0.3, 6)[1], z=z)
    assert np.abs(out["tau"] - other["tau"]).max() > 1e-6  # the scales are read
    with pytest.raises(nb.ConfigurationError, match="input_scale has 6 rows, one per joint: expected 2"):
        nb.simulate(
            nb.Plant(nb.load_robot("paper-2dof")), dataclasses.replace(nb.StateFeedback(), network=net), duration=0.01
        )
