"""The high-gain observer of Lemma 2."""

from __future__ import annotations

import numpy as np
import pytest

import nlinkbln as nb


def test_paper_poles() -> None:
    obs = nb.HighGainObserver()
    poles = np.sort(obs.poles().real)
    # eps^2 s^2 + 4 eps s + 1 = 0  ->  s = (-2 +- sqrt 3) / eps
    np.testing.assert_allclose(poles, [(-2 - np.sqrt(3)) / 5e-4, (-2 + np.sqrt(3)) / 5e-4], rtol=1e-12)
    assert obs.max_rk4_step() == pytest.approx(2.78 / 7464.1, rel=1e-3)


@pytest.mark.parametrize("lam", [(4.0,), (3.0, 3.0), (4.0, 6.0, 4.0)])
def test_estimate_converges_to_the_derivative(lam: tuple[float, ...]) -> None:
    obs = nb.HighGainObserver(eps=1e-3, lam=lam)
    dt = 1e-4
    t = np.arange(0, 1.0 + dt / 2, dt)
    x = np.column_stack([np.sin(3 * t), 0.2 * t**2])
    dx = np.column_stack([3 * np.cos(3 * t), 0.4 * t])
    pi = obs.initial_state(x[0])
    err = []
    for k in range(t.size - 1):
        pi = obs.exact_step(pi, x[k], x[k + 1], dt)
        err.append(np.abs(obs.estimate(pi) - dx[k + 1]))
    err = np.array(err)
    # after the transient the error is O(eps): here below 3 % of the signal's slope
    late = err[t[1:] > 0.2].max()
    assert late < 0.1
    # and it is the observer's O(eps) error: half the eps, about half the error (an exact step, so
    # no discretisation error enters)
    fast = nb.HighGainObserver(eps=5e-4, lam=lam)
    pi = fast.initial_state(x[0])
    err2 = []
    for k in range(t.size - 1):
        pi = fast.exact_step(pi, x[k], x[k + 1], dt)
        err2.append(np.abs(fast.estimate(pi) - dx[k + 1]))
    ratio = np.array(err2)[t[1:] > 0.2].max() / late
    assert 0.3 < ratio < 0.7


def test_exact_step_equals_continuous_solution() -> None:
    obs = nb.HighGainObserver(eps=5e-4, lam=(4.0,))
    pi0 = np.array([[0.01, -0.002], [0.3, 0.001]])
    x0, x1, dt = np.array([0.02, 0.25]), np.array([0.05, 0.21]), 2e-3  # dt is 15x the RK4 limit
    exact = obs.exact_step(pi0, x0, x1, dt)
    # reference: fine RK4 of the same linear ODE with the input interpolated linearly
    m = 20000
    h = dt / m
    pi = pi0.copy()
    for k in range(m):
        xa = x0 + (x1 - x0) * (k * h / dt)
        xm = x0 + (x1 - x0) * ((k + 0.5) * h / dt)
        xb = x0 + (x1 - x0) * ((k + 1) * h / dt)
        k1 = obs.derivative(pi, xa)
        k2 = obs.derivative(pi + 0.5 * h * k1, xm)
        k3 = obs.derivative(pi + 0.5 * h * k2, xm)
        k4 = obs.derivative(pi + h * k3, xb)
        pi = pi + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(exact, pi, rtol=1e-9, atol=1e-13)


def test_lemma2_form() -> None:
    obs = nb.HighGainObserver(eps=0.1, lam=(2.0, 3.0))
    A, B = obs.matrices()
    # eps pi1' = pi2, eps pi2' = pi3, eps pi3' = -l1 pi3 - l2 pi2 - pi1 + x1
    np.testing.assert_allclose(A * 0.1, [[0, 1, 0], [0, 0, 1], [-1, -3, -2]])
    np.testing.assert_allclose(B * 0.1, [0, 0, 1])
