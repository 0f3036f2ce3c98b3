"""The high-gain observer of Lemma 2 (eq. 4-6), as used in eq. (45)-(51).

For one joint with measured x1 and order r >= 2:

.. math:: \\epsilon\\dot\\pi_i = \\pi_{i+1}\\ (i < r),\\qquad
          \\epsilon\\dot\\pi_r = -\\bar\\lambda_1\\pi_r - \\dots - \\bar\\lambda_{r-1}\\pi_2 - \\pi_1 + x_1

and x1' is estimated as pi_2 / eps. (Eq. 47 prints +lambda_1; the minus sign of Lemma 2 is
right, see READING.md.) The observer is linear in its own state, so a step with the input
interpolated linearly over the step (first-order hold) is exact: :meth:`exact_step`.

The kernels :func:`estimate` and :func:`derivative` read an :class:`ObserverRecord`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numba.experimental import structref

from ._checks import as_tuple, finite, per_joint, positive_scalar
from ._records import FLOAT, FP, INT, Record, RecordProxy, address, c_array, keep
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["HighGainObserver"]


@structref.register
class ObserverType(Record):
    """Numba type of :class:`ObserverRecord`."""


class ObserverRecord(RecordProxy):
    """order r, eps, 1/eps, lambda (r - 1,) and the velocity bound V (n,)."""


structref.define_boxing(ObserverType, ObserverRecord)
OBSERVER_T = ObserverType([("order", INT), ("eps", FLOAT), ("inv_eps", FLOAT), ("lam", FP), ("vmax", FP)])


@njit(cache=True)
def _new_observer(order, eps, lam, vmax):
    r = structref.new(OBSERVER_T)
    r.order, r.eps, r.inv_eps, r.lam, r.vmax = order, eps, 1.0 / eps, address(lam), address(vmax)
    return r


@njit(cache=True, inline="always")
def estimate(obs, pi, i):
    """sat(pi_2 / eps) of joint i, eq. (50) (pi: (n r,) row-major; sat at +-V_i, Khalil)."""
    v = pi[i * obs.order + 1] * obs.inv_eps
    vm = obs.vmax[i]
    return min(max(v, -vm), vm)


@njit(cache=True, inline="always")
def derivative(obs, pi, x1, dpi, n):
    """pi' of Lemma 2 with (46)-(47) as corrected in READING.md, for the n joints."""
    r = obs.order
    inv_eps = obs.inv_eps
    lam = obs.lam
    for i in range(n):
        b0 = i * r
        for j in range(r - 1):
            dpi[b0 + j] = pi[b0 + j + 1] * inv_eps
        acc = -pi[b0] + x1[i]
        for j in range(r - 1):
            acc -= lam[j] * pi[b0 + r - 1 - j]
        dpi[b0 + r - 1] = acc * inv_eps


@njit(cache=True)
def _estimate_rows(obs, pi, out):
    for i in range(out.size):
        out[i] = estimate(obs, address(pi), i)


@njit(cache=True)
def _derivative_rows(obs, pi, x1):
    out = np.empty_like(pi)
    derivative(obs, address(pi), address(x1), address(out), x1.size)
    return out


@register
@dataclass(frozen=True)
class HighGainObserver:
    """High-gain observer of order ``len(lam) + 1`` per joint.

    Attributes:
        eps: The small constant epsilon [s] (paper: 0.0005).
        lam: lambda_bar_1 .. lambda_bar_{r-1}; s^r + lam_1 s^(r-1) + ... + 1 must be Hurwitz.
            The paper's "lambda = [4, 2]" is read as lambda_1 = 4 of the order-2 observer of
            (46)-(47) (READING.md: poles near -7500 1/s).
        dq0_estimate: An initial estimate of q'(0) [rad/s or m/s] per joint (one value or n),
            which sets pi_2(0) = eps * dq0_estimate. None (default): pi_2(0) = 0, since output
            feedback measures q only and cannot start from the true velocity.
        velocity_bound: V_i [rad/s or m/s] per joint (one value or n): the controller uses
            sat(pi_2 / eps) in [-V_i, V_i], the standard remedy against the observer's peaking
            (Esfandiari and Khalil 1992; Khalil 2017): outside the set where the reference and
            the bound keep q', the estimate cannot drive the actuators. None (default, the
            paper): no saturation.
    """

    eps: float = 0.0005
    lam: Any = (4.0,)
    dq0_estimate: Any = None
    velocity_bound: Any = None

    def __post_init__(self) -> None:
        positive_scalar("observer eps", self.eps)
        object.__setattr__(self, "lam", as_tuple(np.atleast_1d(np.asarray(self.lam, dtype=float))))
        if self.velocity_bound is not None:
            vb = np.asarray(self.velocity_bound, dtype=float)
            if np.any(~(vb > 0)):
                raise ConfigurationError(f"observer velocity_bound must be > 0, got {self.velocity_bound!r}")
            object.__setattr__(self, "velocity_bound", as_tuple(self.velocity_bound))
        if self.dq0_estimate is not None:
            finite("observer dq0_estimate", self.dq0_estimate)
            object.__setattr__(self, "dq0_estimate", as_tuple(self.dq0_estimate))
        lam = np.asarray(self.lam, dtype=float)
        if lam.ndim != 1 or lam.size < 1 or not np.all(np.isfinite(lam)):
            raise ConfigurationError(f"observer lam must hold r - 1 >= 1 finite numbers, got {self.lam!r}")
        roots = np.roots(np.concatenate([[1.0], lam, [1.0]]))
        if np.any(roots.real >= 0):
            raise ConfigurationError(
                f"observer lam = {list(lam)} gives s^{lam.size + 1} + ... + 1 with roots {np.round(roots, 3).tolist()}, "
                "not Hurwitz; choose lam with all roots in the left half-plane (e.g. lam = [4])"
            )

    @property
    def order(self) -> int:
        """r, the number of states per joint."""
        return len(self.lam) + 1

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of pi' = A pi + B x1 for one joint."""
        r = self.order
        A = np.zeros((r, r))
        A[np.arange(r - 1), np.arange(1, r)] = 1.0
        A[r - 1, 0] = -1.0
        for j, lj in enumerate(self.lam):
            A[r - 1, r - 1 - j] = -lj
        B = np.zeros(r)
        B[r - 1] = 1.0
        return A / self.eps, B / self.eps

    def poles(self) -> np.ndarray:
        """Eigenvalues of A [1/s]."""
        return np.linalg.eigvals(self.matrices()[0])

    def max_rk4_step(self) -> float:
        """Largest dt for which classic RK4 is stable on the observer (|dt lambda| < 2.78)."""
        return 2.78 / float(np.max(np.abs(self.poles())))

    def record(self, n: int) -> ObserverRecord:
        """The kernels' record for n joints."""
        vb = (
            np.full(n, np.inf)
            if self.velocity_bound is None
            else per_joint("observer velocity_bound", self.velocity_bound, n)
        )
        arrays = (c_array(self.lam), c_array(vb))
        return keep(_new_observer(self.order, float(self.eps), *arrays), arrays)

    def derivative(self, pi: Any, x1: Any) -> np.ndarray:
        """pi' for pi of shape (n, r) and x1 of shape (n,) (the simulator's kernel)."""
        p = np.asarray(pi, dtype=float)
        x = c_array(np.atleast_1d(np.asarray(x1, dtype=float)))
        return _derivative_rows(self.record(x.size), c_array(p.ravel()), x).reshape(p.shape)

    def estimate(self, pi: Any) -> np.ndarray:
        """x1' estimate sat(pi_2 / eps), eq. (50) (saturated at the velocity bound, if any), for pi
        of shape (n, r) (the simulator's kernel)."""
        p = c_array(pi)
        n = p.shape[0]
        out = np.empty(n)
        _estimate_rows(self.record(n), p.ravel(), out)
        return out

    def initial_state(self, q0: Any) -> np.ndarray:
        """pi(0) with pi_1 = q(0), pi_2 = eps * dq0_estimate (0 without one), the rest 0; shape (n, r).

        Starting pi_1 at the measured q(0) avoids peaking when q(0) != 0. For the paper case
        q(0) = 0, so this is the paper's pi(0) = 0.
        """
        q = np.atleast_1d(np.asarray(q0, dtype=float))
        p = np.zeros((q.size, self.order))
        p[:, 0] = q
        if self.dq0_estimate is not None:
            p[:, 1] = self.eps * per_joint("observer dq0_estimate", self.dq0_estimate, q.size)
        return p

    def step_maps(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Phi, G0, G1) of one joint's exact step over dt: pi(dt) = Phi pi + G0 x1_start +
        G1 (x1_end - x1_start) for x1 linear over the step (G0 alone: x1 held)."""
        dt = positive_scalar("dt", dt)
        A, B = self.matrices()
        r = self.order
        # exp of [[A, B, 0], [0, 0, 1/dt], [0, 0, 0]] * dt gives the first-order-hold maps
        Z = np.zeros((r + 2, r + 2))
        Z[:r, :r] = A * dt
        Z[:r, r] = B * dt
        Z[r, r + 1] = 1.0
        E = _expm(Z)
        return E[:r, :r].copy(), E[:r, r].copy(), E[:r, r + 1].copy()

    def exact_step(self, pi: Any, x1_start: Any, x1_end: Any, dt: float) -> np.ndarray:
        """pi after dt with x1 linear between x1_start and x1_end: exact, any dt > 0."""
        Phi, G0, G1 = self.step_maps(dt)
        p = np.asarray(pi, dtype=float)
        u0 = np.asarray(x1_start, dtype=float)
        du = np.asarray(x1_end, dtype=float) - u0
        return p @ Phi.T + u0[:, None] * G0 + du[:, None] * G1


def _expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-18 Taylor series."""
    norm = np.linalg.norm(A, 1)
    s = max(0, int(np.ceil(np.log2(norm / 0.25))) if norm > 0.25 else 0)
    X = A / 2.0**s
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for k in range(1, 19):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E
