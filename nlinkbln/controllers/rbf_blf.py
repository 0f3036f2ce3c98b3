"""Adaptive RBF-network controllers with the barrier: state feedback (28)-(30) and output
feedback with the high-gain observer (45)-(56)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .. import _kernels as K
from .._checks import as_tuple, per_joint, positive_scalar
from .._program import Program
from .._serial import register
from ..barrier import LogBarrier
from ..exceptions import ConfigurationError
from ..observer import HighGainObserver
from ..rbf import RBFNetwork
from .base import Controller

__all__ = ["OutputFeedback", "StateFeedback"]

INPUT_MODES = ("per-joint", "global")
TAU_FEEDBACK = ("filtered", "previous-step")


@register
@dataclass(frozen=True)
class StateFeedback(Controller):
    """State-feedback RBF-BLF control, eq. (28)-(30).

    .. math:: \\tau = -K_2 e_2 - e_2 - \\left[\\frac{e_{1i}}{b_i^2 - e_{1i}^2}\\right]
              + \\hat W^T S(X) + \\hat W_\\tau^T S(X_\\tau)

    with W_i' = -Gamma_i (S_i(X) e2_i + sigma_i W_i) for each joint i, and the same law for
    W_tau. Two networks: ``network`` approximates C alpha + G + M alpha' (eq. 31), and
    ``deadzone_network`` approximates Delta tau = tau - D(tau) (eq. 32).

    Inputs (``inputs``):

    * ``"per-joint"`` (default, as the authors' code): joint i's networks read its own four
      signals X_i = [q_i, q_i', alpha_i, alpha_i'] and X_tau,i = [tau_i, q_i, q_i', alpha_i];
      the networks have d = 4 inputs and the cost is linear in n.
    * ``"global"``: one basis over the whole X (4n entries) shared by all joints.

    The algebraic loop of X_tau, which contains tau itself (eq. 28/32), is broken in one
    named way, ``tau_feedback``:

    * ``"filtered"`` (default): X_tau reads tau_f, a first-order lag of the control,
      T_f tau_f' = tau - tau_f with T_f = ``tau_filter_time`` (5 ms), integrated with the
      rest of the state. The loop is then an ODE, independent of dt, that settles on a
      solution of tau = F(tau) whenever dF/dtau < 1.
    * ``"previous-step"``: X_tau reads the torque computed at the start of the previous
      integration step, held over the step (the "last applied sample"). This makes the loop
      a map tau_k = F(tau_{k-1}) at the step rate, which oscillates when |dF/dtau| > 1: on the
      paper case it does for output feedback at gain 5 (the run diverges at t = 1.54 s with
      dt = 1e-4 and reaches the bound at 1.29 s with dt = 5e-5), so it is not the default.

    Attributes:
        k1: Gains k_i of alpha, eq. (17), > 0 (a number or one per joint).
        K2: Gain K2 = K2^T > 0 (a number, a diagonal, or an n x n matrix).
        barrier: :class:`LogBarrier` (constrained) or :class:`Quadratic` (unconstrained).
        network: The dynamics network (paper: 16 nodes on the corners of [-0.5, 0.5]^4, eta^2 = 100).
        deadzone_network: The deadzone network (same by default; ``None`` drops it).
        gamma, sigma: Gamma_i (a scalar times I) and sigma_i of eq. (29) (paper: 100, 0.02).
        gamma_tau, sigma_tau: The same for eq. (30).
        inputs: ``"per-joint"`` or ``"global"``.
        tau_feedback: ``"filtered"`` or ``"previous-step"`` (see above).
        tau_filter_time: T_f [s] of the filtered torque, > 0.
        e2_gain: The weight c_i of the law's -e2 term, tau_i = -(K2 e2)_i - c_i e2_i - ...
            (paper: 1, a number or one per joint, > 0). The proof needs K2 - c I > 0 (condition
            (40)) and K2 - 3 c I > 0 for output feedback (77); the generic defaults scale c with
            each joint's inertia, like K2.
    """

    k1: Any = 5.0
    K2: Any = 5.0
    barrier: Any = field(default_factory=LogBarrier)
    network: RBFNetwork = field(default_factory=RBFNetwork.paper)
    deadzone_network: RBFNetwork | None = field(default_factory=RBFNetwork.paper)
    gamma: Any = 100.0
    sigma: Any = 0.02
    gamma_tau: Any = 100.0
    sigma_tau: Any = 0.02
    inputs: str = "per-joint"
    tau_feedback: str = "filtered"
    tau_filter_time: float = 5e-3
    e2_gain: Any = 1.0

    mode: ClassVar[int] = K.MODE_RBF
    label: ClassVar[str] = "state-feedback"
    k2_margin: ClassVar[float] = 1.0  # condition (40)
    output_feedback: ClassVar[bool] = False

    def __post_init__(self) -> None:
        for name in ("k1", "K2", "gamma", "sigma", "gamma_tau", "sigma_tau", "e2_gain"):
            object.__setattr__(self, name, as_tuple(getattr(self, name)))
        if self.tau_feedback not in TAU_FEEDBACK:
            raise ConfigurationError(f"tau_feedback must be one of {TAU_FEEDBACK}, got {self.tau_feedback!r}")
        positive_scalar("tau_filter_time", self.tau_filter_time)
        if self.inputs not in INPUT_MODES:
            raise ConfigurationError(f"inputs must be one of {INPUT_MODES}, got {self.inputs!r}")
        if not isinstance(self.network, RBFNetwork):
            raise ConfigurationError(f"network must be an RBFNetwork, got {self.network!r}")
        if self.deadzone_network is not None and not isinstance(self.deadzone_network, RBFNetwork):
            raise ConfigurationError(f"deadzone_network must be an RBFNetwork or None, got {self.deadzone_network!r}")

    def _nodes(self) -> tuple[int, int]:
        return self.network.nodes, (self.deadzone_network.nodes if self.deadzone_network else 0)

    def _filter_size(self, n: int) -> int:
        return n if self.tau_feedback == "filtered" and self.deadzone_network is not None else 0

    def state_size(self, n: int) -> int:  # noqa: D102
        N1, N2 = self._nodes()
        return (N1 + N2) * n + self._filter_size(n)

    def state_joints(self, n: int) -> np.ndarray:  # noqa: D102
        # weights (N x n) row-major: column i is joint i's; the torque filter: one per joint
        N1, N2 = self._nodes()
        return np.concatenate([np.tile(np.arange(n), N1 + N2), np.arange(self._filter_size(n)) % max(n, 1)])

    def weight_blocks(self, n: int) -> list[tuple[str, slice]]:  # noqa: D102
        N1, N2 = self._nodes()
        blocks = [("W", slice(0, N1 * n))]
        if N2:
            blocks.append(("W_tau", slice(N1 * n, (N1 + N2) * n)))
        return blocks

    def pack(self, prog: Program, plant: Any) -> None:  # noqa: D102
        n = plant.n
        c = per_joint("e2_gain", self.e2_gain, n, positive=True)
        self._pack_gains(prog, n, self.k1, self.K2, e2_gain=c)
        prog.put(K.F_E2G, c)
        if self._filter_size(n):
            prog.ix[K.I_TAUF] = 1
            prog.put(K.F_TAUF, [self.tau_filter_time])
        d = 4 if self.inputs == "per-joint" else 4 * n
        prog.ix[K.I_PERJOINT] = 1 if self.inputs == "per-joint" else 0
        nets = [
            (
                self.network,
                "network",
                K.I_N1,
                K.I_D1,
                K.I_U1,
                K.F_C1,
                K.F_ETA1,
                K.F_SC1,
                K.F_G1,
                K.F_SIG1,
                (K.F_FV1, K.F_FD1, K.F_FI1),
                self.gamma,
                self.sigma,
            ),
            (
                self.deadzone_network,
                "deadzone_network",
                K.I_N2,
                K.I_D2,
                K.I_U2,
                K.F_C2,
                K.F_ETA2,
                K.F_SC2,
                K.F_G2,
                K.F_SIG2,
                (K.F_FV2, K.F_FD2, K.F_FI2),
                self.gamma_tau,
                self.sigma_tau,
            ),
        ]
        for net, name, i_n, i_d, i_u, f_c, f_eta, f_sc, f_g, f_sig, f_fac, gamma, sigma in nets:
            if net is None:
                prog.ix[i_n] = 0
                continue
            if net.dim != d:
                raise ConfigurationError(
                    f"{name} has {net.dim} inputs but inputs={self.inputs!r} with {n} joints needs {d}; "
                    f"build it with RBFNetwork.paper(dim={d}) or similar"
                )
            c, eta2, sc = net.arrays()
            prog.ix[i_n], prog.ix[i_d] = net.nodes, d
            prog.put(f_c, c)
            prog.put(f_eta, 1.0 / eta2)
            prog.put(f_sc, 1.0 / sc)
            factors = _factorisation(c, eta2)
            if factors is not None:
                prog.ix[i_u] = factors[0].size
                for slot, values in zip(f_fac, factors, strict=True):
                    prog.put(slot, values)
            prog.put(f_g, per_joint(f"{name} gamma", gamma, n, positive=True))
            prog.put(f_sig, per_joint(f"{name} sigma", sigma, n, nonneg=True))


@register
@dataclass(frozen=True)
class OutputFeedback(StateFeedback):
    """Output-feedback RBF-BLF control, eq. (45)-(56): only q is measured.

    The high-gain observer estimates x2 = q' as pi_2 / eps; e2_hat = pi_2/eps - alpha
    replaces e2 everywhere in (28)-(30), and X, X_tau use the estimate (eq. 54-56).

    Attributes:
        observer: The :class:`HighGainObserver` (paper: eps = 0.0005, lambda_1 = 4).
        (the rest as :class:`StateFeedback`)
    """

    observer: HighGainObserver = field(default_factory=HighGainObserver)

    label: ClassVar[str] = "output-feedback"
    k2_margin: ClassVar[float] = 3.0  # condition (77)
    output_feedback: ClassVar[bool] = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.observer, HighGainObserver):
            raise ConfigurationError(f"observer must be a HighGainObserver, got {self.observer!r}")

    def state_size(self, n: int) -> int:  # noqa: D102
        return super().state_size(n) + n * self.observer.order

    def state_joints(self, n: int) -> np.ndarray:  # noqa: D102
        sj = super().state_joints(n)
        blk = self.observer_block(n)
        obs = np.repeat(np.arange(n), self.observer.order)  # pi[i, j] at i * r + j
        return np.concatenate([sj[: blk.start], obs, sj[blk.start :]])

    def observer_block(self, n: int) -> slice:
        """The slice of z holding pi, row-major (n, r): after the weights, before the filter."""
        start = sum(self._nodes()) * n
        return slice(start, start + n * self.observer.order)

    def initial_state(self, n: int, q0: np.ndarray, dq0: np.ndarray) -> np.ndarray:  # noqa: D102
        z = np.zeros(self.state_size(n))
        pi0 = self.observer.initial_state(q0)  # q is measured, q' is not: dq0 is not used
        z[self.observer_block(n)] = pi0.ravel()
        return z

    def pack(self, prog: Program, plant: Any) -> None:  # noqa: D102
        super().pack(prog, plant)
        prog.ix[K.I_OUTFB] = 1
        prog.ix[K.I_OBSR] = self.observer.order
        prog.put(K.F_EPS, [self.observer.eps])
        prog.put(K.F_LAM, np.asarray(self.observer.lam, dtype=float))
        vb = self.observer.velocity_bound
        prog.put(
            K.F_VMAX, np.full(plant.n, np.inf) if vb is None else per_joint("observer velocity_bound", vb, plant.n)
        )


def _factorisation(c: np.ndarray, eta2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Per-input factors of a basis whose nodes share one width, when that saves exponentials.

    Returns (values, input index of each value, node x input index into the values), or None
    when the widths differ or the distinct centre coordinates are not fewer than the nodes.
    For a full grid in product order the last item is ``[-1, count per input]`` instead.
    """
    if not np.all(eta2 == eta2[0]):
        return None
    values: list[float] = []
    dims: list[int] = []
    idx = np.empty(c.shape, dtype=float)
    for j in range(c.shape[1]):
        uniq, inv = np.unique(c[:, j], return_inverse=True)
        idx[:, j] = len(values) + inv
        values.extend(uniq.tolist())
        dims.extend([j] * len(uniq))
    if len(values) >= c.shape[0]:
        return None
    counts = [int(np.sum(np.asarray(dims) == j)) for j in range(c.shape[1])]
    axes = [np.unique(c[:, j]) for j in range(c.shape[1])]
    if np.array_equal(c, np.array(list(itertools.product(*axes)))):
        # a full grid in product order: the kernel builds S by outer products ([-1, counts])
        return np.array(values), np.array(dims, dtype=float), np.array([-1.0, *counts])
    return np.array(values), np.array(dims, dtype=float), idx
