"""A run's cost estimated before it starts (issue 33.4): the stiffest velocity mode, URDF damping
over a light inertia, sets the explicit adaptive step; a run estimated over a minute says so in one
line. Such a run now takes the additive pair (tests/test_stiff.py); ``explicit`` keeps it on
Dormand-Prince (the damping's threshold out of reach), where the estimate is that of its steps."""

from __future__ import annotations

import dataclasses
import re
import types
import warnings
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
import nlinkbln._cost as cost_module
from nlinkbln._cost import RunCostWarning, run_cost, velocity_rate, warn_slow_run
from nlinkbln.chain import serial_chain_urdf


def _chain(tmp_path: Path, damping: float | None) -> str:
    """A 3-link chain; its light roll joint j3 (I_xx 4.8e-4 kg m^2) with URDF damping ``damping``."""
    text = serial_chain_urdf(3)
    if damping is not None:
        parts = text.split('<dynamics damping="')
        parts[3] = re.sub(r'^[^"]*', f"{damping:g}", parts[3])
        text = '<dynamics damping="'.join(parts)
    path = tmp_path / ("damped.urdf" if damping else "chain.urdf")
    path.write_text(text)
    return str(path)


def _built(spec: str, duration: float) -> tuple:
    exp = dataclasses.replace(nb.Experiment.for_robot(spec), duration=duration)
    robot = exp.load_robot()
    plant, ctrl, ref = exp.build(robot)
    return exp, plant, ctrl, ref(0.0, robot.n)[0]


@pytest.fixture
def explicit(monkeypatch: pytest.MonkeyPatch) -> None:
    """URDF damping never counts as stiff: adaptive runs keep Dormand-Prince."""
    monkeypatch.setattr(cost_module, "STIFF_DAMPING_RATE", np.inf)


def test_the_velocity_rate_is_the_closed_loops_damping_over_the_inertia() -> None:
    one = types.SimpleNamespace(K2=[[5.0]], e2_gain=[1.0])
    rate, j = velocity_rate(np.array([[2.0]]), np.array([3.0]), one)
    assert rate == pytest.approx((3.0 + 5.0 + 1.0) / 2.0) and j == 0
    # coupled: the largest root of det(S - lambda M) = 0, the generalized eigenvalue
    M = np.array([[2.0, 0.3], [0.3, 0.1]])
    pd = types.SimpleNamespace(kd=np.diag([1.0, 2.0]))
    rate, j = velocity_rate(M, np.array([0.0, 4.0]), pd)
    S = np.diag([1.0, 6.0])
    assert np.linalg.det(S - rate * M) == pytest.approx(0.0, abs=1e-9)
    assert rate == pytest.approx(max(np.linalg.eigvals(np.linalg.solve(M, S)).real))
    assert j == 1  # the light joint carries the fast mode
    assert velocity_rate(M, np.zeros(2), types.SimpleNamespace())[0] == 0.0


def test_the_estimate_predicts_the_steps_of_a_damped_light_joint(tmp_path: Path, explicit: None) -> None:
    exp, plant, ctrl, q0 = _built(_chain(tmp_path, 5.0), 0.02)
    cost = run_cost(plant, ctrl, q0, exp.duration)
    assert cost.joint == "j3" and cost.rate > 1e4  # d / I_xx alone is 1e4 1/s
    result = exp.run()
    assert result.status == "completed"
    # the step sits at Dormand-Prince's stability limit over that mode
    assert 0.5 < (result.steps + result.rejected_steps) / cost.steps < 2.0


def test_a_run_estimated_over_a_minute_says_so_once_and_names_the_joint(tmp_path: Path, explicit: None) -> None:
    exp, plant, ctrl, q0 = _built(_chain(tmp_path, 5.0), 1e4)
    with pytest.warns(RunCostWarning) as caught:
        cost = warn_slow_run(plant, ctrl, q0, exp.duration)
    assert cost.seconds > 60 and len(caught) == 1
    text = str(caught[0].message)
    assert "\n" not in text and "'j3'" in text and "--lock j3" in text and "estimated to take" in text
    # the undamped chain over the same duration is a few seconds: nothing said
    exp, plant, ctrl, q0 = _built(_chain(tmp_path, None), 1e4)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RunCostWarning)
        assert warn_slow_run(plant, ctrl, q0, exp.duration).seconds < 60


def test_simulate_warns_before_it_starts(tmp_path: Path, explicit: None) -> None:
    exp, *_ = _built(_chain(tmp_path, 5.0), 1e4)
    exp = dataclasses.replace(exp, max_steps=20)  # the warning comes first; the run ends at once
    with pytest.warns(RunCostWarning, match="estimated to take"):
        result = exp.run()
    assert result.status == "max_steps_reached"


def test_the_generic_design_adds_no_stiffness_to_a_damped_joints_velocity_mode(tmp_path: Path) -> None:
    """K2 = 2 omega M with M itself: on a joint whose damping outweighs its inertia (d / omega > M_ii),
    K2 = 2 omega (d / omega) = 2 d tripled the mode d / M_ii that bounds the explicit step."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", nb.GainWarning)  # K2 - 3 C > 0 still (the proof's condition)
        for kind in ("state-feedback", "model-based", "pd"):
            exp = nb.Experiment.for_robot(_chain(tmp_path, 5.0), controller=kind)
            robot = exp.load_robot()
            plant, ctrl, ref = exp.build(robot)
            M = robot.mass_matrix(ref(0.0, robot.n)[0])
            plant_only, _ = velocity_rate(M, plant.damping_vector, types.SimpleNamespace())
            closed, j = velocity_rate(M, plant.damping_vector, ctrl)
            assert plant_only > 1e4 and j == 2, kind
            assert closed < 1.1 * plant_only, (kind, closed / plant_only)
