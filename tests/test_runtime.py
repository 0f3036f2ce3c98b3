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


# ---------------------------------------------------------------- issue 19: Runtime agrees with evaluate()
@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
@pytest.mark.parametrize("kind", ["model-based", "state-feedback"])
def test_a_function_reference_is_what_the_runtime_tracks(robot: str, kind: str) -> None:
    """Issue 19.1: Runtime samples a FunctionReference (it tracked q_d = 0 before): hold a constant
    q_d off zero with the arm 1 mrad from it; the first torque equals evaluate()'s at that state."""
    exp = nb.Experiment.for_robot(robot, controller=kind)
    plant, ctrl, base = exp.build()
    n = plant.n
    qd = base(0.0, n)[0] + 0.003
    ref = nb.FunctionReference(lambda t: (qd, np.zeros(n), np.zeros(n)))
    rt = Runtime(plant, ctrl, ref, dt=1e-3, hold="start")
    q = qd - 0.001
    rt.reset(q)
    tau = rt.step(0.2, q, np.zeros(n))
    want = nb.evaluate(plant, ctrl, ref, t=0.2, q=q, dq=np.zeros(n))["tau"]
    np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-9)
    still = nb.FunctionReference(lambda t: (q, np.zeros(n), np.zeros(n)))  # what a q_d = q would give
    other = nb.evaluate(plant, ctrl, still, t=0.2, q=q, dq=np.zeros(n))["tau"]
    assert np.abs(other - want).max() > 0.1 * np.abs(want).max()


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
def test_previous_step_feeds_the_last_periods_torque(robot: str) -> None:
    """Issue 19.2: with tau_feedback='previous-step' X_tau reads the previous period's torque (it read 0
    forever): the second period's torque is evaluate()'s with z after the first period and tau_prev =
    the first torque."""
    import dataclasses

    exp = nb.Experiment.for_robot(robot)
    plant, ctrl, ref = exp.build()
    ctrl = dataclasses.replace(ctrl, tau_feedback="previous-step")
    n, dt = plant.n, 1e-3
    q0, dq0 = ref(0.0, n)[0], ref(0.0, n)[1]
    rt = Runtime(plant, ctrl, ref, dt=dt, hold="start")
    rt.reset(q0, dq0)
    rt.work.z()[ctrl.state_parts(n)["W_tau"]] = 0.1  # a trained deadzone network: W_tau^T S(X_tau) reads tau
    q1 = q0 + 2e-4
    tau1 = rt.step(0.0, q1, dq0)
    z = rt.work.z().copy()
    t = dt
    tau2 = rt.step(t, q1, dq0)
    want = nb.evaluate(plant, ctrl, ref, t=t, q=q1, dq=dq0, z=z, tau_prev=tau1)["tau"]
    np.testing.assert_allclose(tau2, want, rtol=1e-12, atol=1e-9)
    zero = nb.evaluate(plant, ctrl, ref, t=t, q=q1, dq=dq0, z=z, tau_prev=np.zeros(n))["tau"]
    assert np.abs(zero - want).max() > 1e-7  # X_tau reads tau: 100 times the tolerance above


def test_previous_step_follows_simulate_at_10_khz(paper_robot: nb.RobotModel) -> None:
    """Issue 19.2: the previous-step loop departed from simulate() by 9.7 % of b over 1 s; now within 1 %."""
    plant = nb.Plant(paper_robot, deadzone=nb.LinearDeadzone())
    ctrl = nb.StateFeedback(tau_feedback="previous-step")
    s = nb.simulate(plant, ctrl, duration=1.0, integrator="rk4", dt=1e-4)
    a = _drive(plant, ctrl, 1.0, 1e-4)
    assert np.abs(a - s.q).max() < 0.01 * 0.005


def test_output_feedback_refuses_a_dq(paper_robot: nb.RobotModel) -> None:
    """Issue 19.3: the law reads q only; a dq it would have used is refused, in one line."""
    rt = Runtime(nb.Plant(paper_robot), nb.OutputFeedback(), dt=1e-3)
    rt.reset([0.0, 0.0])
    with pytest.raises(nb.MeasurementError, match="reads q only"):
        rt.step(0.0, [0.0, 0.0], [0.0, 0.0])
    assert np.all(np.isfinite(rt.step(0.0, [0.0, 0.0])))


def test_leaving_the_bound_is_its_own_error_or_a_flag(paper_robot: nb.RobotModel) -> None:
    """Issue 19.4: BoundExceeded names the joint, t and |e1|/b; on_bound='clamp' returns the law at the
    bound and sets a flag instead."""
    plant = nb.Plant(paper_robot)
    rt = Runtime(plant, nb.StateFeedback(), dt=1e-3)
    rt.reset([0.0, 0.0])
    with pytest.raises(nb.BoundExceeded, match=r"joint 'joint2' at t = 0.5 s \(\|e1\| = 1\.6 b\)") as info:
        rt.step(0.5, [np.sin(0.25) * 0.1, np.sin(0.25) * 0.1 + 0.008], [0.0, 0.0])
    assert info.value.joint == "joint2" and info.value.t == 0.5 and info.value.ratio == pytest.approx(1.6, rel=1e-3)
    assert not isinstance(info.value, nb.ConfigurationError)
    soft = Runtime(plant, nb.StateFeedback(), dt=1e-3, on_bound="clamp")
    soft.reset([0.0, 0.0])
    qd = nb.Sinusoid.paper()(0.5, 2)[0]
    inside = soft.step(0.5, qd + [0.0, 0.004999], [0.0, 0.0])
    assert not soft.outside
    soft.reset([0.0, 0.0])
    out = soft.step(0.5, qd + [0.0, 0.008], [0.0, 0.0])
    assert soft.outside and soft.exits == 1 and np.all(np.isfinite(out))
    assert out[1] < 0 and inside[1] < 0  # both push joint 2 back toward q_d
    soft.step(0.501, qd, [0.0, 0.0])
    assert not soft.outside and soft.exits == 1


def test_run_loop_says_what_happened(paper_robot: nb.RobotModel) -> None:
    """Issue 19.4: a non-finite measurement is reported as such, not as a barrier exit."""

    class Broken(HeldTorquePlant):
        @property
        def q(self) -> np.ndarray:
            return np.array([np.nan, 0.0])

    plant = nb.Plant(paper_robot)
    out = run_loop(Runtime(plant, nb.StateFeedback(), dt=1e-3), Broken(plant), q0=[0, 0], dq0=[0, 0], duration=0.01)
    assert out["status"] == "bad measurement" and "not finite" in out["message"]
    far = run_loop(
        Runtime(plant, nb.StateFeedback(), dt=1e-3), HeldTorquePlant(plant), q0=[0.0, 0.0], dq0=[0.0, 3.0],
        duration=0.05,
    )  # fmt: skip
    assert far["status"] == "left the barrier" and "on joint 'joint" in far["message"]


def test_runtime_is_a_top_level_name() -> None:
    """Issue 19.5."""
    assert nb.Runtime is Runtime and "Runtime" in nb.__all__


@pytest.mark.parametrize("kind", ["model-based", "state-feedback"])
def test_the_runtime_follows_simulate_on_ur5(kind: str) -> None:
    """The generic robot too: ur5 under its defaults (a Sinusoid around its nominal pose, started on
    it), driven at 10 kHz, follows simulate() within 1 % of b over 0.2 s."""
    exp = nb.Experiment.for_robot("ur5", controller=kind)
    plant, ctrl, ref = exp.build()
    n = plant.n
    q0, dq0 = ref(0.0, n)[0], np.asarray(exp.dq0, dtype=float)
    s = nb.simulate(plant, ctrl, ref, duration=0.2, integrator="rk4", dt=1e-4, q0=q0, dq0=dq0)
    out = run_loop(Runtime(plant, ctrl, ref, dt=1e-4), HeldTorquePlant(plant), q0=q0, dq0=dq0, duration=0.2)
    assert out["status"] == "completed", out["message"]
    b = ctrl.bound(n)
    assert np.abs(out["q"] - s.q).max() < 0.01 * b.min()


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
def test_a_stateful_controller_of_a_test_file_runs_in_the_runtime(robot: str) -> None:
    """Issue 20.1 (the Runtime part): Runtime advanced only the RBF controllers' W and W_tau by name,
    so any other controller's state stayed frozen; it now advances every part its layout names. A
    PID (z' = e1, written in tests/_pid_law.py) at 10 kHz follows simulate() within 1 % of b."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _pid_law import PIDGravity

    exp = nb.Experiment.for_robot(robot, controller="pd")
    plant, _, ref = exp.build()
    plant = nb.Plant(plant.robot, deadzone=nb.NoDeadzone(), disturbance=plant.disturbance)
    ctrl = PIDGravity.design_for(exp)
    n = plant.n
    q0, dq0 = ref(0.0, n)[0], np.asarray(exp.dq0 if exp.dq0 is not None else np.zeros(n), dtype=float)
    s = nb.simulate(plant, ctrl, ref, duration=0.5, integrator="rk4", dt=1e-4, q0=q0, dq0=dq0)
    rt = Runtime(plant, ctrl, ref, dt=1e-4)
    out = run_loop(rt, HeldTorquePlant(plant), q0=q0, dq0=dq0, duration=0.5)
    assert out["status"] == "completed", out["message"]
    b = ctrl.bound(n)
    assert np.abs(out["q"] - s.q).max() < 0.01 * b.min()
    assert np.abs(rt.state["integral"]).max() > 0  # it moved
    np.testing.assert_allclose(rt.state["integral"], s.z_final, atol=0.05 * np.abs(s.z_final).max())
