"""Controllers: each law against its equation, the paper case on a short horizon, any n."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from _formulas import basis, deadzone_paper, disturbance_paper, observer2

import nlinkbln as nb
from nlinkbln.controllers import GainWarning

B = 0.005


@pytest.fixture(scope="module")
def plant(paper_robot: nb.RobotModel) -> nb.Plant:
    # the laws as the paper writes them: no actuator limit clips the command (see test_plant.py)
    return nb.Plant(paper_robot, saturation=False)


@pytest.fixture(scope="module")
def short_runs(plant: nb.Plant) -> dict[str, nb.SimulationResult]:
    return {
        c.label: nb.simulate(plant, c, duration=2.0) for c in (nb.ModelBased(), nb.StateFeedback(), nb.OutputFeedback())
    }


def test_constrained_controllers_keep_the_bound(short_runs: dict[str, nb.SimulationResult]) -> None:
    for name, r in short_runs.items():
        assert r.status == "completed", (name, r.message)
        assert r.max_abs_e1().max() < B, name
        assert r.t[-1] == pytest.approx(2.0)


def test_model_based_has_the_smallest_error(short_runs: dict[str, nb.SimulationResult]) -> None:
    mb = short_runs["model-based"].max_abs_e1().max()
    assert mb < short_runs["state-feedback"].max_abs_e1().max()
    assert mb < short_runs["output-feedback"].max_abs_e1().max()


def test_model_based_deadzone_inverse_delivers_the_wanted_torque(short_runs: dict[str, nb.SimulationResult]) -> None:
    # joint 1 needs 21-23 N m: the smallest input is on the first hump while the wanted torque
    # is below its peak (22.12 N m at tau = 8.20) and jumps past tau = 11 above it
    r = short_runs["model-based"]
    late = r.t > 0.5
    peak = nb.NonlinearDeadzone().humps(1)[0, 1]
    above = late & (r.dtau[:, 0] > peak[2] + 1e-6)
    below = late & (r.dtau[:, 0] < peak[2] - 1e-6)
    assert above.any() and below.any()
    assert np.all(r.tau[above, 0] > 11.0)
    assert np.all(r.tau[below, 0] <= peak[1] + 1e-9)


def test_barrier_term_grows_without_bound_near_b(plant: nb.Plant) -> None:
    ctrl = nb.StateFeedback()
    limited = nb.Plant(plant.robot)  # the URDF's effort limits
    qd, dqd, _ = nb.Sinusoid.paper()(0.3, 2)
    terms = []
    for e in (0.001, 0.004, 0.0049, 0.00499, 0.004999):
        out = nb.evaluate(plant, ctrl, t=0.3, q=qd + [e, 0.0], dq=dqd)
        e1 = out["e1"][0]
        assert e1 == pytest.approx(e, rel=1e-9)
        assert out["barrier"][0] == pytest.approx(e1 / (B**2 - e1**2), rel=1e-12)
        terms.append(abs(out["tau"][0]))
    assert all(a < b for a, b in zip(terms, terms[1:], strict=False))
    assert terms[-1] > 4e5  # 0.004999 / (0.005^2 - 0.004999^2) = 5.0e5
    # with the URDF's 500 N m effort limit the command stops at D^-1(500) and the joint gets 500
    out = nb.evaluate(limited, ctrl, t=0.3, q=qd + [0.004999, 0.0], dq=dqd)
    lo, hi = (v[0] for v in limited.command_limits())
    np.testing.assert_allclose(nb.NonlinearDeadzone()(np.array([lo, hi])), [-500.0, 500.0], rtol=1e-9)
    assert out["tau"][0] == lo  # e1 > 0 asks for a negative torque: the left branch's limit
    assert abs(out["dtau"][0]) == pytest.approx(500.0, rel=1e-9)
    # the quadratic barrier of the unconstrained variant is just e1
    out = nb.evaluate(plant, ctrl.unconstrained(), t=0.3, q=qd + [0.004999, 0.0], dq=dqd)
    assert out["barrier"][0] == pytest.approx(0.004999)


def test_state_feedback_is_eq28_to_30(plant: nb.Plant) -> None:
    ctrl = nb.StateFeedback(k1=3.0, K2=[[4.0, 0.5], [0.5, 6.0]], tau_feedback="previous-step")
    rng = np.random.default_rng(0)
    n, N = 2, 16
    z = rng.normal(0, 0.5, ctrl.state_size(n))
    t, dq, tau_prev = 0.7, np.array([0.1, -0.2]), np.array([12.0, -6.0])
    qd, dqd, ddqd = nb.Sinusoid.paper()(t, n)
    q = qd + [0.002, -0.003]
    out = nb.evaluate(plant, ctrl, t=t, q=q, dq=dq, z=z, tau_prev=tau_prev)
    e1 = q - qd
    alpha = -(3.0 * e1 - dqd)
    dalpha = -3.0 * (dq - dqd) + ddqd
    e2 = dq - alpha
    K2 = np.array([[4.0, 0.5], [0.5, 6.0]])
    W, Wt = z[: N * n].reshape(N, n), z[N * n : 2 * N * n].reshape(N, n)
    c = np.array(nb.RBFNetwork.paper().centres)
    S = np.array([basis([q[i], dq[i], alpha[i], dalpha[i]], c) for i in range(n)])
    St = np.array([basis([tau_prev[i], q[i], dq[i], alpha[i]], c) for i in range(n)])
    tau = -K2 @ e2 - e2 - e1 / (B**2 - e1**2) + np.einsum("ki,ik->i", W, S) + np.einsum("ki,ik->i", Wt, St)
    np.testing.assert_allclose(out["tau"], tau, rtol=1e-12)
    np.testing.assert_allclose(out["e2"], e2, rtol=1e-12)
    dW = -100.0 * (S.T * e2 + 0.02 * W)
    dWt = -100.0 * (St.T * e2 + 0.02 * Wt)
    np.testing.assert_allclose(out["zdot"], np.concatenate([dW.ravel(), dWt.ravel()]), rtol=1e-12)
    np.testing.assert_allclose(out["dtau"], deadzone_paper(tau), rtol=1e-12)


def test_global_inputs_use_one_basis_over_4n(plant: nb.Plant) -> None:
    net = nb.RBFNetwork.random(8, 12, -1, 1, seed=3)
    ctrl = nb.StateFeedback(inputs="global", network=net, deadzone_network=None)
    z = np.random.default_rng(1).normal(0, 1, ctrl.state_size(2))
    qd, dqd, ddqd = nb.Sinusoid.paper()(0.0, 2)
    q, dq = qd + [0.001, 0.002], np.array([0.05, 0.0])
    out = nb.evaluate(plant, ctrl, t=0.0, q=q, dq=dq, z=z)
    alpha = -(5.0 * (q - qd) - dqd)
    dalpha = -5.0 * (dq - dqd) + ddqd
    S = basis(np.concatenate([q, dq, alpha, dalpha]), np.array(net.centres))
    e1, e2 = q - qd, dq - alpha
    expected = -6.0 * e2 - e1 / (B**2 - e1**2) + z.reshape(12, 2).T @ S
    np.testing.assert_allclose(out["tau"], expected, rtol=1e-12)


def test_output_feedback_uses_the_observer(plant: nb.Plant) -> None:
    ctrl = nb.OutputFeedback()
    n = 2
    z = ctrl.initial_state(n, np.zeros(n), np.zeros(n))
    sl = ctrl.observer_block(n)
    pi = np.array([[0.01, 0.0002], [-0.02, 0.0004]])
    z[sl] = pi.ravel()
    q = np.array([0.001, -0.002])
    out = nb.evaluate(plant, ctrl, t=0.0, q=q, dq=np.array([5.0, 5.0]), z=z)  # dq is not read
    x2_hat = pi[:, 1] / ctrl.observer.eps
    qd, dqd, _ = nb.Sinusoid.paper()(0.0, n)
    e2_hat = x2_hat - (-(5.0 * (q - qd) - dqd))
    np.testing.assert_allclose(out["e2"], e2_hat, rtol=1e-12)
    np.testing.assert_allclose(out["zdot"][sl], observer2(pi, q, ctrl.observer.eps, 4.0).ravel(), rtol=1e-12)


def test_model_based_is_eq25(plant: nb.Plant, paper_robot: nb.RobotModel) -> None:
    ctrl = nb.ModelBased()
    t, dq = 1.1, np.array([0.02, 0.03])
    qd, dqd, ddqd = nb.Sinusoid.paper()(t, 2)
    q = qd + [-0.003, 0.001]
    out = nb.evaluate(plant, ctrl, t=t, q=q, dq=dq)
    e1 = q - qd
    alpha = -(5 * e1 - dqd)
    dalpha = -5 * (dq - dqd) + ddqd
    e2 = dq - alpha
    M, C, G = paper_robot.mass_matrix(q), paper_robot.coriolis_matrix(q, dq), paper_robot.gravity(q)
    u = -5 * e2 - e1 / (B**2 - e1**2) + C @ alpha + G + M @ dalpha + disturbance_paper(t)
    np.testing.assert_allclose(out["dtau"], u, rtol=1e-10)
    np.testing.assert_allclose(out["tau"], nb.NonlinearDeadzone().inverse(u), rtol=1e-10)
    # with the exact model the closed loop is (27): M e2' = -K2 e2 - barrier - C e2
    de2 = out["ddq"] - dalpha
    np.testing.assert_allclose(M @ de2, -5 * e2 - e1 / (B**2 - e1**2) - C @ e2, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("name", ["ur5", "panda", "rpc3"])
def test_same_code_for_any_n(robots: dict[str, nb.RobotModel], name: str) -> None:
    robot = robots[name]
    n = robot.n
    lo = np.where(np.isfinite(robot.lower_limits), robot.lower_limits, -np.pi)
    hi = np.where(np.isfinite(robot.upper_limits), robot.upper_limits, np.pi)
    ref = nb.Sinusoid(amplitude=0.02, frequency=1.0, offset=0.5 * (lo + hi) * 0.3)
    plant = nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none())
    for ctrl in (
        nb.ModelBased(k1=10, K2=20, barrier=nb.LogBarrier(0.05)),
        nb.StateFeedback(k1=10, K2=20, barrier=nb.LogBarrier(0.05)),
        nb.OutputFeedback(k1=10, K2=20, barrier=nb.LogBarrier(0.05)),
    ):
        r = nb.simulate(plant, ctrl, ref, duration=0.3)
        assert r.status == "completed", (name, ctrl.name, r.message)
        assert r.q.shape == (r.t.size, n) and np.all(np.isfinite(r.q))
        assert r.max_abs_e1().max() < 0.05


def test_gain_warning_for_condition_40(plant: nb.Plant) -> None:
    with pytest.warns(GainWarning, match=r"lambda_min\(K2 - 1 C\) > 0"):
        nb.simulate(plant, nb.StateFeedback(K2=0.5), duration=0.01)
    with pytest.warns(GainWarning, match=r"lambda_min\(K2 - 3 C\) > 0"):
        nb.simulate(plant, nb.OutputFeedback(K2=2.0), duration=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        nb.simulate(plant, nb.OutputFeedback(), duration=0.01)


@pytest.mark.parametrize(
    ("make", "msg"),
    [
        (lambda: nb.StateFeedback(k1=0.0), "k1 must be > 0"),
        (lambda: nb.StateFeedback(k1=-5.0), "k1 must be > 0"),
        (lambda: nb.ModelBased(K2=[5.0, -1.0]), "K2 must be > 0"),
        (lambda: nb.StateFeedback(K2=[[1.0, 2.0], [0.0, 1.0]]), "K2 must be symmetric positive definite"),
        (lambda: nb.StateFeedback(k1=[1.0, 2.0, 3.0]), "k1 has 3 entries but the robot has 2 joints"),
        (lambda: nb.StateFeedback(gamma=-1.0), "gamma must be > 0"),
    ],
)
def test_bad_controller_parameters(plant: nb.Plant, make, msg: str) -> None:  # noqa: ANN001
    with pytest.raises(nb.NlinkblnError, match=msg):
        nb.simulate(plant, make(), duration=0.01)


def test_evaluate_outside_the_barrier_is_an_error(plant: nb.Plant) -> None:
    with pytest.raises(nb.ConfigurationError, match="outside the barrier's domain"):
        nb.evaluate(plant, nb.StateFeedback(), t=0.0, q=[0.006, 0.0], dq=[0.0, 0.0])


def test_bad_barrier_and_observer() -> None:
    with pytest.raises(nb.ConfigurationError, match="bound b must be > 0"):
        nb.LogBarrier(0.0)
    with pytest.raises(nb.ConfigurationError, match="bound b must be > 0"):
        nb.LogBarrier(-0.1)
    with pytest.raises(nb.ConfigurationError, match="not Hurwitz"):
        nb.HighGainObserver(lam=(-4.0,))
    with pytest.raises(nb.ConfigurationError, match="inputs must be one of"):
        nb.StateFeedback(inputs="both")
    with pytest.raises(nb.ConfigurationError, match="tau_feedback must be one of"):
        nb.StateFeedback(tau_feedback="loop")


def test_wrong_network_dimension(plant: nb.Plant) -> None:
    with pytest.raises(nb.ConfigurationError, match="network has 4 inputs but inputs='global' with 2 joints needs 8"):
        nb.simulate(plant, nb.StateFeedback(inputs="global"), duration=0.01)


def test_unconstrained_is_the_same_class_with_quadratic() -> None:
    c = nb.OutputFeedback(k1=7.0)
    u = c.unconstrained()
    assert type(u) is type(c) and isinstance(u.barrier, nb.Quadratic)
    assert dataclasses.replace(u, barrier=c.barrier) == c
    assert u.name == "output-feedback (unconstrained)"


def test_model_based_does_not_know_the_noise(paper_robot: nb.RobotModel) -> None:
    """Issue 9.2: only the deterministic f_dis is fed forward; the noise sample reaches e1."""
    runs = {}
    for std in (0.0, 2.0):
        plant = nb.Plant(paper_robot, disturbance=dataclasses.replace(nb.Disturbance.paper(), noise_std=std, seed=3))
        runs[std] = nb.simulate(plant, nb.ModelBased(), duration=0.3)
    diff = np.abs(runs[2.0].e1 - runs[0.0].e1).max()
    assert diff > 1e-6  # 9e-17 when the controller cancelled the noise it cannot know
    # and the feed-forward is exactly the deterministic part: evaluate() at one state
    plant = nb.Plant(paper_robot, disturbance=dataclasses.replace(nb.Disturbance.paper(), noise_std=2.0, seed=3))
    quiet = nb.Plant(paper_robot, disturbance=nb.Disturbance.paper())
    qd = nb.Sinusoid.paper()(0.7, 2)[0]
    args = dict(t=0.7, q=qd + [0.001, -0.002], dq=[0.1, 0.2])
    a = nb.evaluate(plant, nb.ModelBased(), **args)
    b = nb.evaluate(quiet, nb.ModelBased(), **args)
    np.testing.assert_allclose(a["tau"], b["tau"], rtol=1e-14)
    assert np.abs(a["fdis"] - b["fdis"]).max() > 0.01


def test_output_feedback_starts_from_q_only(paper_robot: nb.RobotModel) -> None:
    """Issue 9.3: pi_2(0) = 0 whatever dq0 is, unless an estimate is given explicitly."""
    of = nb.OutputFeedback()
    z = of.initial_state(2, np.array([0.1, 0.2]), np.array([3.0, -4.0]))
    pi = z[of.observer_block(2)].reshape(2, 2)
    np.testing.assert_array_equal(pi, [[0.1, 0.0], [0.2, 0.0]])
    given = nb.OutputFeedback(observer=nb.HighGainObserver(dq0_estimate=[1.0, 2.0]))
    z = given.initial_state(2, np.zeros(2), np.array([3.0, -4.0]))
    np.testing.assert_allclose(z[given.observer_block(2)].reshape(2, 2)[:, 1], [0.0005, 0.001], rtol=1e-15)
    with pytest.raises(nb.ConfigurationError, match="dq0_estimate"):
        nb.HighGainObserver(dq0_estimate=[float("nan")])


def test_model_based_compensates_the_damping(prismatic_urdf) -> None:  # noqa: ANN001
    """Issue 9.8: with no deadzone, tau(damped plant) - tau(undamped) = d * dq exactly."""
    robot = nb.load_robot(prismatic_urdf)
    assert np.any(robot.damping > 0)
    ref = nb.Sinusoid(amplitude=0.05)
    args = dict(t=0.3, q=[0.01, -0.01, 0.02], dq=[0.3, -0.2, 0.5])
    outs = [
        nb.evaluate(
            nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none(), damping=d),
            nb.ModelBased(barrier=nb.LogBarrier(0.1)),
            ref,
            **args,
        )
        for d in (True, False)
    ]
    np.testing.assert_allclose(outs[0]["tau"] - outs[1]["tau"], robot.damping * np.array(args["dq"]), atol=1e-12)
    np.testing.assert_allclose(outs[0]["ddq"], outs[1]["ddq"], atol=1e-10)  # the plant sees the same motion


def test_a_controller_class_must_declare_its_terms_and_kernels(plant: nb.Plant) -> None:
    @dataclasses.dataclass(frozen=True)
    class Broken(nb.StateFeedback):
        terms = "everything"

    with pytest.raises(nb.ConfigurationError, match="Broken.terms must be one of none, gravity, rnea"):
        nb.simulate(plant, Broken(), duration=0.01)

    @dataclasses.dataclass(frozen=True)
    class Short(nb.ModelBased):
        kernels = (nb.ModelBased.kernels[0],)

    with pytest.raises(nb.ConfigurationError, match=r"Short.kernels must be a tuple of 2"):
        nb.simulate(plant, Short(), duration=0.01)
