"""The conformance check and the generic design that it judges (issue 12)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.chain import serial_chain_urdf
from nlinkbln.check import CheckRow, check, check_one, format_table
from nlinkbln.cli import main


def test_a_14_link_chain_and_ur5_pass_every_controller(tmp_path: Path) -> None:
    chain = tmp_path / "chain14.urdf"
    chain.write_text(serial_chain_urdf(14))
    rows = check(["ur5", str(chain)], duration=0.3, jobs=2)
    assert [(r.robot, r.controller) for r in rows][:2] == [("ur5", "model-based"), ("ur5", "state-feedback")]
    assert len(rows) == 8
    for r in rows:
        assert r.passed, (r.robot, r.controller, r.status, r.max_e1_over_b, r.max_dtau_over_limit, r.message)
        assert r.max_dtau_over_limit <= 1.0 and r.max_e1_over_b < 0.5 and r.n in (6, 14)
    table = format_table(rows)
    assert table.splitlines()[-1].startswith("8 of 8 pass")


def test_pass_needs_completion_half_the_bound_and_the_limits() -> None:
    ok = CheckRow("r", "pd", 2, "completed", 0.49, 1.0, 0.0, 0.1)
    assert ok.passed
    assert not CheckRow("r", "pd", 2, "completed", 0.51, 0.2, 0.0, 0.1).passed
    assert not CheckRow("r", "pd", 2, "completed", 0.1, 1.01, 0.3, 0.1).passed
    assert not CheckRow("r", "pd", 2, "step_too_small", 0.1, 0.2, 0.0, 0.1, "why").passed
    text = format_table([ok, CheckRow("r", "sf", 2, "diverged", 0.1, 0.2, 0.0, 0.1, "it diverged")])
    assert "1 of 2 pass" in text and "r / sf: it diverged" in text


def test_check_command(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["check", "paper-2dof", "--controller", "pd", "--duration", "0.2", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "paper-2dof" in out and "1 of 1 pass" in out
    assert main(["check"]) == 2
    assert "check needs robots" in capsys.readouterr().err
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot")
    assert main(["check", str(bad), "--controller", "pd", "--duration", "0.1", "--jobs", "1"]) == 3
    out = capsys.readouterr().out
    assert "error" in out and "malformed URDF" in out and "0 of 1 pass" in out


def _pendulum(tmp_path: Path, mass: float) -> Path:
    p = tmp_path / f"p{mass:g}.urdf"
    p.write_text(
        f'<robot name="p"><link name="base"/><joint name="j" type="revolute"><parent link="base"/><child link="l"/>'
        f'<axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="{100 * mass}" velocity="5"/></joint>'
        f'<link name="l"><inertial><origin xyz="0.3 0 0"/><mass value="{mass}"/><inertia ixx="{1e-3 * mass}" '
        f'ixy="0" ixz="0" iyy="{1e-3 * mass}" iyz="0" izz="{1e-3 * mass}"/></inertial></link></robot>'
    )
    return p


def test_the_generic_design_scales_with_the_inertia(tmp_path: Path) -> None:
    """A 100x lighter copy of a robot gets 100x smaller gains, the same bandwidth, observer and margin."""
    heavy, light = (
        nb.Experiment.for_robot(str(_pendulum(tmp_path, m)), controller="output-feedback") for m in (5.0, 0.05)
    )
    a, b = heavy.controller, light.controller
    assert a.k1 == b.k1 and a.observer.eps == b.observer.eps and a.barrier.b == b.barrier.b
    np.testing.assert_allclose(np.array(a.K2), 100 * np.array(b.K2), rtol=1e-3)
    np.testing.assert_allclose(np.array(a.barrier.weight), 100 * np.array(b.barrier.weight), rtol=1e-3)
    np.testing.assert_allclose(np.array(a.gamma), 100 * np.array(b.gamma), rtol=1e-3)
    ra, rb = (dataclasses.replace(e, duration=0.5).run() for e in (heavy, light))
    np.testing.assert_allclose(ra.e1, rb.e1, atol=1e-3 * 0.05)  # the same motion, to 0.1 % of b


def test_the_nominal_pose_moves_where_gravity_would_take_most_of_a_limit(tmp_path: Path) -> None:
    """A pendulum holding 2.94 N m horizontally with a 3.5 N m limit gets a pose nearer to hanging."""
    p = tmp_path / "weak.urdf"
    p.write_text(_pendulum(tmp_path, 1.0).read_text().replace('effort="100.0"', 'effort="3.5"'))
    exp = nb.Experiment.for_robot(str(p))
    robot = exp.load_robot()
    q0 = np.asarray(exp.reference(0.0, 1)[0])
    assert abs(robot.gravity(np.zeros(1))[0]) > 0.8 * 3.5  # at 0 it would take 84 % of the limit
    assert abs(robot.gravity(q0)[0]) <= 0.5 * 3.5
    assert dataclasses.replace(exp, duration=0.3).run().status == "completed"


def test_check_takes_what_simulate_takes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 21.5: --lock, --unlock and --config; a joint without an effort limit is n/a in the table
    and null in the JSON (it showed 0.00); errors point to check --help."""
    import json

    free = tmp_path / "free.urdf"
    free.write_text(serial_chain_urdf(3).replace('effort="', 'effort="0" x="'))
    assert main(["check", str(free), "--controller", "pd", "--duration", "0.2", "--lock", "j3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["n"] == 2 and rows[0]["max_dtau_over_limit"] is None and rows[0]["passed"]
    assert main(["check", str(free), "--controller", "pd", "--duration", "0.2"]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    assert line.split()[5] == "n/a"
    cfg = tmp_path / "ur5.toml"
    cfg.write_text(dataclasses.replace(nb.Experiment.for_robot("ur5"), deadzone=nb.NoDeadzone()).to_toml())
    assert main(["check", "--config", str(cfg), "--controller", "model-based", "--duration", "0.2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["robot"] == "ur5" and rows[0]["n"] == 6 and rows[0]["passed"]
    assert main(["check"]) == 2
    assert "(see 'nlinkbln check --help')" in capsys.readouterr().err


def test_the_joint_limits_mode_judges_tracking_by_b_and_names_e1_over_k() -> None:
    """Issue 29.4: with --joint-limits, |e1|/b is against the generic bound b (the tracking
    criterion: a run 2.25 b off fails even though e1/k = 0.004 and q stays inside its range), and
    e1 over the moving bound has its own column, e1/k."""
    off = CheckRow("r", "sf", 2, "completed", 2.25, 0.2, 0.0, 0.1, limit_margin=1.0, max_e1_over_k=0.004)
    near = CheckRow("r", "sf", 2, "completed", 0.1, 0.2, 0.0, 0.1, limit_margin=1.0, max_e1_over_k=0.6)
    ok = CheckRow("r", "mb", 2, "completed", 0.1, 0.2, 0.0, 0.1, limit_margin=1.0, max_e1_over_k=0.004)
    assert not off.passed and not near.passed and ok.passed
    text = format_table([off, near, ok])
    header = text.splitlines()[0].split()
    assert "|e1|/b" in header and "e1/k" in header
    assert "2.250" in text.splitlines()[1] and "0.004" in text.splitlines()[1]
    assert "1 of 3 pass" in text and "max |e1| <= 0.5 b" in text
    row = check_one("paper-2dof", "model-based", 0.3, joint_limits=True)
    r = nb.Experiment.for_robot("paper-2dof", controller="model-based")
    b = float(np.min(r.controller.barrier.b))
    result = dataclasses.replace(r, duration=0.3).with_joint_limits().run()
    assert row.max_e1_over_b == pytest.approx(float(np.abs(result.e1).max()) / b, rel=1e-9)
    assert row.max_e1_over_k == pytest.approx(float(result.bound_ratio().max()), rel=1e-9)
    assert row.max_e1_over_k < 0.005 / 3.0 * row.max_e1_over_b  # k > 3 rad on the paper arm, b = 5 mm


def test_check_config_takes_lock_and_unlock_as_simulate_does(tmp_path: Path) -> None:
    """--lock/--unlock on --config: check refused them; simulate turned a table of locked positions
    into names (the positions lost) and matched --unlock only against names. Both now edit the
    config's locks through one function: added joints lock, unlocked ones move, a table keeps its
    positions, and check runs the experiment simulate runs."""
    from nlinkbln.check import configured
    from nlinkbln.cli import _experiment, _parser

    urdf = tmp_path / "c.urdf"
    urdf.write_text(serial_chain_urdf(4))
    base = nb.Experiment.for_robot(str(urdf), controller="pd").with_locked_joints({"j4": 0.3})
    cfg = tmp_path / "c.toml"
    cfg.write_text(base.to_toml())
    exp = configured(base.to_plain(), str(urdf), lock=("j2",), unlock=("j4",))
    assert exp.locked_joints == {"j2": None} and exp.load_robot().n == 3
    kept = configured(base.to_plain(), str(urdf), lock=("j1,j2",))
    assert kept.locked_joints == {"j4": 0.3, "j1": None, "j2": None}
    assert kept.load_robot().locked_joints["j4"] == pytest.approx(0.3)
    args = _parser().parse_args(["simulate", "--config", str(cfg), "--lock", "j1,j2", "--out", str(tmp_path)])
    assert _experiment(args).locked_joints == kept.locked_joints
    with pytest.raises(nb.NlinkblnError, match="j9"):
        configured(base.to_plain(), str(urdf), unlock=("j9",))
    row = check_one(str(urdf), "pd", 0.2, config=base.to_plain(), lock=("j1",))
    assert row.n == 2 and row.status == "completed", row.message
