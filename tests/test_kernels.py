"""The compiled stages against the paper's formulas written out here, and the integrator against
a textbook RK4 built from :func:`nlinkbln.evaluate`."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _formulas import basis, deadzone_paper, disturbance_paper, observer2

import nlinkbln as nb

B = 0.005
CENTRES = np.array(nb.RBFNetwork.paper().centres, dtype=float)


@pytest.fixture(scope="module")
def plant(paper_robot: nb.RobotModel) -> nb.Plant:
    return nb.Plant(paper_robot, saturation=False)


def _state(ctrl: nb.Controller, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, 0.3, ctrl.state_size(2))


@pytest.mark.parametrize(
    "ctrl", [nb.StateFeedback(), nb.OutputFeedback(observer_steps="explicit"), nb.ModelBased()], ids=["sf", "of", "mb"]
)
def test_simulator_is_a_textbook_rk4_of_evaluate(plant: nb.Plant, ctrl: nb.Controller) -> None:
    """y' = f(t, y) with f from evaluate() (y = [q, q', z]), classic RK4 at h: the same numbers
    (output feedback with its observer stepped by the RK4 stages; the exact observer: below)."""
    n, h, steps = 2, 1e-4, 12
    ref = nb.Sinusoid.paper()
    q0, dq0 = np.array([0.0005, -0.0005]), np.array([0.05, 0.05])  # near the reference's start
    z0 = ctrl.initial_state(n, q0, dq0)

    def f(t: float, y: np.ndarray) -> np.ndarray:
        out = nb.evaluate(plant, ctrl, ref, t=t, q=y[:n], dq=y[n : 2 * n], z=y[2 * n :])
        return np.concatenate([y[n : 2 * n], out["ddq"], out["zdot"]])

    y = np.concatenate([q0, dq0, z0])
    ys = [y]
    for j in range(steps):
        t = j * h
        k1 = f(t, y)
        k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
        k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
        k4 = f(t + 1.0 * h, y + 1.0 * h * k3)
        y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        ys.append(y)
    r = nb.simulate(plant, ctrl, ref, duration=steps * h, integrator="rk4", dt=h, q0=q0, dq0=dq0, record_every=1)
    expected = np.array(ys)
    np.testing.assert_array_equal(r.q, expected[:, :n])
    np.testing.assert_array_equal(r.dq, expected[:, n : 2 * n])
    np.testing.assert_array_equal(r.z_final, expected[-1, 2 * n :])


def test_filtered_torque_mode_is_eq28_with_a_lag(plant: nb.Plant) -> None:
    """The default: X_tau reads tau_f, a state with T_f tau_f' = tau - tau_f."""
    ctrl = nb.StateFeedback(k1=3.0, K2=4.0)
    assert ctrl.tau_feedback == "filtered"
    n, N = 2, 16
    z = _state(ctrl, 2)
    t, dq = 0.4, np.array([0.05, -0.1])
    qd, dqd, ddqd = nb.Sinusoid.paper()(t, n)
    q = qd + [0.001, 0.002]
    out = nb.evaluate(plant, ctrl, t=t, q=q, dq=dq, z=z)
    e1 = q - qd
    alpha, dalpha = -(3.0 * e1 - dqd), -3.0 * (dq - dqd) + ddqd
    e2 = dq - alpha
    W, Wt, tau_f = z[: N * n].reshape(N, n), z[N * n : 2 * N * n].reshape(N, n), z[2 * N * n :]
    S = np.array([basis([q[i], dq[i], alpha[i], dalpha[i]], CENTRES) for i in range(n)])
    St = np.array([basis([tau_f[i], q[i], dq[i], alpha[i]], CENTRES) for i in range(n)])
    tau = -4.0 * e2 - e2 - e1 / (B**2 - e1**2) + np.sum(W.T * S, axis=1) + np.sum(Wt.T * St, axis=1)
    np.testing.assert_allclose(out["tau"], tau, rtol=1e-12)
    dW, dWt = -100.0 * (S.T * e2 + 0.02 * W), -100.0 * (St.T * e2 + 0.02 * Wt)
    np.testing.assert_allclose(out["zdot"], np.concatenate([dW.ravel(), dWt.ravel(), (tau - tau_f) / 5e-3]), rtol=1e-12)
    np.testing.assert_allclose(out["dtau"], deadzone_paper(tau), rtol=1e-12)
    np.testing.assert_allclose(out["fdis"], disturbance_paper(t), rtol=1e-14)


def test_output_feedback_tau_is_eq54_to_56(plant: nb.Plant) -> None:
    """Every e2 and x2 is the observer's: x2_hat = pi_2 / eps in X, X_tau, alpha', e2_hat."""
    ctrl = nb.OutputFeedback(k1=5.0, K2=[[6.0, 0.2], [0.2, 5.0]])
    n, N = 2, 16
    z = _state(ctrl, 4)
    sl = ctrl.observer_block(n)
    pi = np.array([[0.002, 0.00004], [-0.001, -0.00002]])
    z[sl] = pi.ravel()
    t = 0.9
    qd, dqd, ddqd = nb.Sinusoid.paper()(t, n)
    q = qd + [0.0005, -0.001]
    out = nb.evaluate(plant, ctrl, t=t, q=q, dq=np.array([9.0, 9.0]), z=z)  # dq is not read
    eps = ctrl.observer.eps
    x2 = pi[:, 1] / eps
    e1 = q - qd
    alpha, dalpha = -(5.0 * e1 - dqd), -5.0 * (x2 - dqd) + ddqd
    e2 = x2 - alpha
    W, Wt, tau_f = z[: N * n].reshape(N, n), z[N * n : 2 * N * n].reshape(N, n), z[sl.stop :]
    S = np.array([basis([q[i], x2[i], alpha[i], dalpha[i]], CENTRES) for i in range(n)])
    St = np.array([basis([tau_f[i], q[i], x2[i], alpha[i]], CENTRES) for i in range(n)])
    K2 = np.array([[6.0, 0.2], [0.2, 5.0]])
    tau = -K2 @ e2 - e2 - e1 / (B**2 - e1**2) + np.sum(W.T * S, axis=1) + np.sum(Wt.T * St, axis=1)
    np.testing.assert_allclose(out["tau"], tau, rtol=1e-11)
    np.testing.assert_allclose(out["zdot"][sl], observer2(pi, q, eps, 4.0).ravel(), rtol=1e-12)
    np.testing.assert_allclose(out["zdot"][: N * n], (-100.0 * (S.T * e2 + 0.02 * W)).ravel(), rtol=1e-11)


def test_global_inputs_with_the_deadzone_network(plant: nb.Plant) -> None:
    """inputs='global': one basis over X = [q, x2, alpha, alpha'] (4n) and X_tau = [tau_f, q, x2, alpha]."""
    n = 2
    net = nb.RBFNetwork.random(4 * n, 10, -1, 1, seed=5)
    net_tau = nb.RBFNetwork.random(4 * n, 7, -1, 1, seed=6)
    ctrl = nb.StateFeedback(inputs="global", network=net, deadzone_network=net_tau)
    z = _state(ctrl, 7)
    t, dq = 0.2, np.array([0.03, 0.01])
    qd, dqd, ddqd = nb.Sinusoid.paper()(t, n)
    q = qd + [-0.001, 0.0015]
    out = nb.evaluate(plant, ctrl, t=t, q=q, dq=dq, z=z)
    e1 = q - qd
    alpha, dalpha = -(5.0 * e1 - dqd), -5.0 * (dq - dqd) + ddqd
    e2 = dq - alpha
    W, Wt, tau_f = z[:20].reshape(10, n), z[20:34].reshape(7, n), z[34:]
    c1, c2 = np.array(net.centres), np.array(net_tau.centres)
    S = basis(np.concatenate([q, dq, alpha, dalpha]), c1)
    St = basis(np.concatenate([tau_f, q, dq, alpha]), c2)
    tau = -6.0 * e2 - e1 / (B**2 - e1**2) + W.T @ S + Wt.T @ St
    np.testing.assert_allclose(out["tau"], tau, rtol=1e-12)
    dWt = -100.0 * (np.outer(St, e2) + 0.02 * Wt)
    np.testing.assert_allclose(out["zdot"][20:34], dWt.ravel(), rtol=1e-12)


def test_continuous_joint_and_damping_inside_the_kernel(prismatic_urdf) -> None:  # noqa: ANN001
    """rpc3: prismatic, revolute (damped) and continuous joints. The stage maps the continuous
    joint to (cos, sin), applies -d q' and the deadzone; q'' = M^-1 (D(tau) - f - d q' - C q' - G)."""
    robot = nb.load_robot(prismatic_urdf)
    assert robot.model.nq == 4 and np.any(robot.damping > 0)
    plant = nb.Plant(robot, saturation=False)
    ctrl = nb.StateFeedback(barrier=nb.LogBarrier(0.5))
    ref = nb.Sinusoid(amplitude=0.05, offset=(0.1, 0.3, 2.5))
    t = 0.6
    qd, _, _ = ref(t, 3)
    q, dq = qd + [0.01, -0.02, 0.03], np.array([0.2, -0.4, 1.5])
    z = np.random.default_rng(8).normal(0, 0.2, ctrl.state_size(3))
    out = nb.evaluate(plant, ctrl, ref, t=t, q=q, dq=dq, z=z)
    M, C, G = robot.mass_matrix(q), robot.coriolis_matrix(q, dq), robot.gravity(q)
    u = deadzone_paper(out["tau"]) - disturbance_paper(t) - robot.damping * dq
    np.testing.assert_allclose(out["ddq"], np.linalg.solve(M, u - C @ dq - G), rtol=1e-9, atol=1e-9)
    # one turn of the continuous joint is the same configuration: the model-based law (M, C, G
    # at Pinocchio's (cos, sin)) and the plant give the same q'' when the reference turns with it
    mb = nb.ModelBased(barrier=nb.LogBarrier(0.5))
    turned = nb.Sinusoid(amplitude=0.05, offset=(0.1, 0.3, 2.5 + 2 * math.pi))
    a = nb.evaluate(plant, mb, ref, t=t, q=q, dq=dq)
    b = nb.evaluate(plant, mb, turned, t=t, q=q + [0, 0, 2 * math.pi], dq=dq)
    np.testing.assert_allclose(b["tau"], a["tau"], rtol=1e-9)
    np.testing.assert_allclose(b["ddq"], a["ddq"], rtol=1e-9, atol=1e-9)


def test_a_run_with_disturbance_noise_reads_the_held_samples(plant: nb.Plant) -> None:
    """f_dis = the paper's + N(0, std) held over noise_dt, the sample of the step's midpoint."""
    noisy = nb.Disturbance.paper(noise_std=0.5, seed=11)
    p = nb.Plant(plant.robot, disturbance=noisy, saturation=False)
    h, dur = 1e-4, 0.2
    r = nb.simulate(p, nb.StateFeedback(), duration=dur, integrator="rk4", dt=h, record_every=10)
    quiet = nb.simulate(plant, nb.StateFeedback(), duration=dur, integrator="rk4", dt=h, record_every=10)
    table = np.random.default_rng(11).normal(0.0, 0.5, size=(int(math.ceil(dur / 1e-3)) + 2, 2))
    k = np.minimum(((r.t + 0.5 * h) / 1e-3).astype(int), table.shape[0] - 1)
    expected = np.array([disturbance_paper(t) for t in r.t])[:, None] + table[k]
    np.testing.assert_allclose(r.fdis, expected, rtol=1e-12, atol=1e-14)
    assert r.status == "completed" and np.abs(r.e1).max() < B
    assert np.abs(r.e1 - quiet.e1).max() > 1e-7  # the noise moves the arm


def test_the_exact_observer_maps_solve_its_ode_for_a_cubic_input() -> None:
    """hermite_maps + exact_pi: pi(tau) for q the cubic Hermite through (q0, v0), (q1, v1) equals a
    fine RK4 integration of eps pi1' = pi2, eps pi2' = -lambda pi2 - pi1 + q (and order 3), for
    tau from 0.05 eps to 20 eps (the stiff end the explicit stages could not take)."""
    from numba import njit

    from nlinkbln._records import address
    from nlinkbln.observer import AUG, augmented_matrix, exact_pi, hermite_maps

    @njit
    def run(M, r, tau, pi0, q0, v0, q1, v1):
        m = r + AUG
        maps = np.zeros(r * r + AUG * r)
        E, t1, t2 = np.zeros(m * m), np.zeros(m * m), np.zeros(m * m)
        hermite_maps(address(M), r, tau, address(maps), address(E), address(t1), address(t2))
        out = np.zeros(pi0.size)
        exact_pi(address(maps), r, q0.size, address(pi0), address(q0), address(v0), address(q1), address(v1), tau,
                 address(out))  # fmt: skip
        return out

    for lam in ((4.0,), (3.0, 3.0)):
        obs = nb.HighGainObserver(eps=5e-4, lam=lam)
        A, B = obs.matrices()
        r = obs.order
        M = np.ascontiguousarray(augmented_matrix(obs).ravel())
        q0, v0, q1, v1 = np.array([0.1]), np.array([0.4]), np.array([0.1003]), np.array([0.2])
        pi0 = np.linspace(0.09, 0.0, r) * np.array([1.0] + [1e-3] * (r - 1))
        for tau in (0.05 * obs.eps, obs.eps, 20 * obs.eps):
            dq = (q1 - q0) / tau
            a, b = (3 * dq - 2 * v0 - v1) / tau, (-2 * dq + v0 + v1) / tau**2
            coef = (q0[0], v0[0], float(a[0]), float(b[0]))

            def f(s: float, p: np.ndarray, coef: tuple = coef, A: np.ndarray = A, B: np.ndarray = B) -> np.ndarray:
                return A @ p + B * (coef[0] + coef[1] * s + coef[2] * s * s + coef[3] * s**3)

            p, m = pi0.copy(), 20000
            hh = tau / m
            for k in range(m):
                s = k * hh
                k1 = f(s, p)
                k2 = f(s + hh / 2, p + hh / 2 * k1)
                k3 = f(s + hh / 2, p + hh / 2 * k2)
                k4 = f(s + hh, p + hh * k3)
                p = p + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            got = run(M, r, tau, np.ascontiguousarray(pi0), q0, v0, q1, v1)
            np.testing.assert_allclose(got, p, rtol=1e-9, atol=1e-13)


def test_the_exact_observer_keeps_the_accuracy_and_takes_steps_the_explicit_one_cannot(
    paper_robot: nb.RobotModel,
) -> None:
    """Output feedback over 0.3 s (a linear deadzone: the paper's kinks make any two discretisations
    of its 200 Hz chatter part) against a run at dt = 1e-6 (explicit): with the observer computed
    exactly at each stage, RK4 at 2.5e-4 is as close as the explicit observer at that step
    (|q - q_fine| < 1e-7 rad), and at 5e-4, beyond the explicit observer's stability limit
    (refused), it still follows within 1e-6 rad."""
    ref = nb.Sinusoid.paper()
    plant = nb.Plant(paper_robot, deadzone=nb.LinearDeadzone())
    fine = nb.simulate(plant, nb.OutputFeedback(k1=50.0, K2=50.0, observer_steps="explicit"), ref, duration=0.3,
                       integrator="rk4", dt=1e-6, record_every=1000)  # fmt: skip
    errs = {}
    for steps, dt in (("exact", 2.5e-4), ("explicit", 2.5e-4), ("exact", 5e-4)):
        c = nb.OutputFeedback(k1=50.0, K2=50.0, observer_steps=steps)
        r = nb.simulate(plant, c, ref, duration=0.3, integrator="rk4", dt=dt, record_every=int(round(1e-3 / dt)))
        assert r.status == "completed"
        errs[(steps, dt)] = float(np.abs(r.q - fine.q).max())
    assert errs[("exact", 2.5e-4)] < 1e-7 and errs[("exact", 2.5e-4)] < 1.2 * errs[("explicit", 2.5e-4)]
    assert errs[("exact", 5e-4)] < 1e-6
    with pytest.raises(nb.ConfigurationError, match="too long for the observer"):
        nb.simulate(plant, nb.OutputFeedback(observer_steps="explicit"), ref, duration=0.1, integrator="rk4", dt=5e-4)
