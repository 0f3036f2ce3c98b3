"""Runtime.step(t, q) -> tau at a loop rate (issue 14, first part): the same law as simulate()."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.runtime import HeldTorquePlant, Runtime, run_loop


def _drive(plant: nb.Plant, ctrl: nb.Controller, duration: float, dt: float, *, measure_dq: bool = True) -> np.ndarray:
    """The plant under Runtime.step every dt (torque held over the period, RK4 in between); q every 1 ms."""
    out = run_loop(
        Runtime(plant, ctrl, dt=dt), HeldTorquePlant(plant), q0=np.zeros(plant.n), dq0=np.zeros(plant.n),
        duration=duration, measure_dq=measure_dq,
    )  # fmt: skip
    assert out["status"] == "completed", out["message"]
    return out["q"]


@pytest.mark.parametrize(
    "ctrl",
    [nb.ModelBased(), nb.StateFeedback(), nb.OutputFeedback(k1=50.0, K2=50.0)],
    ids=["model-based", "state-feedback", "output-feedback-g50"],
)
def test_the_three_laws_at_10_khz_follow_simulate_over_2_s(paper_robot: nb.RobotModel, ctrl: nb.Controller) -> None:
    """Issue 14.3: the Pinocchio plant driven step by step by step() at dt = 1e-4 follows simulate()
    within 1 % of b over 2 s (a linear deadzone: see the README on the paper's; output feedback at
    gain 50, since at gain 5 its 200 Hz chatter makes any two discretisations part)."""
    plant = nb.Plant(paper_robot, deadzone=nb.LinearDeadzone())
    s = nb.simulate(plant, ctrl, duration=2.0, integrator="rk4", dt=1e-4)
    a = _drive(plant, ctrl, 2.0, 1e-4, measure_dq=not isinstance(ctrl, nb.OutputFeedback))
    assert np.abs(a - s.q).max() < 0.01 * 0.005


def test_state_feedback_converges_to_simulate_as_the_period_shrinks(paper_robot: nb.RobotModel) -> None:
    """The held torque is the only difference: at 1e-5 s the loop is the continuous law to 0.1 % of b."""
    plant = nb.Plant(paper_robot, deadzone=nb.LinearDeadzone(), disturbance=nb.Disturbance.none())
    ctrl = nb.StateFeedback()
    s = nb.simulate(plant, ctrl, duration=0.05, integrator="rk4", dt=1e-5, record_every=100)
    a = _drive(plant, ctrl, 0.05, 1e-5)
    assert np.abs(a - s.q).max() < 1e-3 * 0.005


def test_output_feedback_runs_on_q_alone_and_its_state_has_names(paper_robot: nb.RobotModel, tmp_path: Path) -> None:
    plant = nb.Plant(paper_robot)
    rt = Runtime(plant, nb.OutputFeedback(), dt=1e-3)
    rt.reset([0.0, 0.0])
    ref = nb.Sinusoid.paper()
    for k in range(200):
        tau = rt.step(k * 1e-3, ref(k * 1e-3, 2)[0] + [0.001 * np.sin(30 * k * 1e-3), 0.0])
    assert tau.shape == (2,) and np.all(np.isfinite(tau))
    st = rt.state
    assert st["W"].shape == (16, 2) and st["W_tau"].shape == (16, 2) and st["pi"].shape == (2, 2)
    assert st["tau_f"].shape == (2,) and np.abs(st["W"]).max() > 0
    path = rt.save_state(tmp_path / "warm.npz")
    other = Runtime(plant, nb.OutputFeedback(), dt=1e-3)
    other.reset([0.0, 0.0])
    other.load_state(path)
    np.testing.assert_array_equal(other.state["W"], st["W"])
    q = ref(0.2, 2)[0]
    np.testing.assert_array_equal(other.step(0.2, q), rt.step(0.2, q))


def test_the_observer_step_is_exact_where_euler_is_unstable(paper_robot: nb.RobotModel) -> None:
    """At 1 kHz the paper's observer (poles near -7500 1/s) is stepped by its matrix exponential."""
    obs = nb.HighGainObserver()
    rt = Runtime(nb.Plant(paper_robot), nb.OutputFeedback(observer=obs).unconstrained(), dt=1e-3)
    rt.reset([0.0, 0.0])
    for k in range(50):
        rt.step(k * 1e-3, [0.02, -0.01])  # q held: pi_1 -> q, pi_2 -> 0
    np.testing.assert_allclose(rt.state["pi"][:, 0], [0.02, -0.01], atol=1e-9)
    np.testing.assert_allclose(rt.state["pi"][:, 1], [0.0, 0.0], atol=1e-9)


def test_bad_input_is_one_clear_error(paper_robot: nb.RobotModel) -> None:
    rt = Runtime(nb.Plant(paper_robot), nb.StateFeedback(), dt=1e-3)
    rt.reset([0.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match=r"q has shape \(3,\), expected \(2,\)"):
        rt.step(0.0, [0.0, 0.0, 0.0], [0.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match="not finite"):
        rt.step(0.0, [np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match="pass dq"):
        rt.step(0.0, [0.0, 0.0])
    rt.step(0.1, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match="before the previous step"):
        rt.step(0.05, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match="t = nan s is not finite"):
        rt.step(float("nan"), [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match="dt must be a finite number > 0"):
        Runtime(nb.Plant(paper_robot), nb.StateFeedback(), dt=0.0)
