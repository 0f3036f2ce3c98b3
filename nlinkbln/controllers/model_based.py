"""The model-based BLF controller, eq. (25), and the PD-plus-gravity baseline: classes, law
records and stage kernels (both use :func:`~nlinkbln.controllers.common.prepare`, then Pinocchio's
terms, then their ``finish`` kernel)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numba import njit
from numba.experimental import structref

from .._checks import as_tuple, gain_matrix
from .._integrate import stage_c
from .._records import FP, INT, Record, RecordProxy, address, c_array, keep, shift
from .._serial import register
from ..barriers import LogBarrier, Quadratic
from ..barriers.base import BARRIER_T
from ..deadzone import deadzone_inverse
from ..disturbance import disturbance_known
from ..plant import plant_input
from .base import Controller, register_controller
from .common import prepare

__all__ = ["ModelBased", "PDGravity"]


@structref.register
class ModelLawType(Record):
    """Numba type of the model-based law's record."""


@structref.register
class PDLawType(Record):
    """Numba type of the PD + gravity law's record."""


class LawRecord(RecordProxy):
    """A controller's law record."""


structref.define_boxing(ModelLawType, LawRecord)
structref.define_boxing(PDLawType, LawRecord)
MODEL_LAW_T = ModelLawType([("k1", FP), ("K2", FP), ("barrier", BARRIER_T), ("feedforward", INT)])  # K2: (n, n)
PD_LAW_T = PDLawType([("k1", FP), ("kp", FP), ("kd", FP), ("barrier", BARRIER_T)])  # kp, kd: (n, n)


@njit(cache=True)
def _new_model_law(k1, K2, barrier, feedforward):
    r = structref.new(MODEL_LAW_T)
    r.k1, r.K2, r.barrier, r.feedforward = address(k1), address(K2), barrier, feedforward
    return r


@njit(cache=True)
def _new_pd_law(k1, kp, kd, barrier):
    r = structref.new(PD_LAW_T)
    r.k1, r.kp, r.kd, r.barrier = address(k1), address(kp), address(kd), barrier
    return r


@njit(cache=True)
def model_finish(s, t, h, sys, law, R, C):
    """Eq. (25) after :func:`~nlinkbln.controllers.common.prepare` (s in 0-6).

    ``R`` = RNEA(q, q', alpha') = M alpha' + C q' + G and ``C`` the Coriolis matrix, so
    C alpha + G + M alpha' = R - C e2; the plant's viscous damping d q' is part of the known
    model and is added too. The law knows D and commands tau = D^-1(u) (READING.md).
    """
    work, plant = sys.work, sys.plant
    n = work.n
    dq = shift(work.ys, n)
    ts = t + stage_c(work, s) * h
    e2, bar, tau = work.e2, work.bar, work.tau
    K2 = law.K2
    dz, dis, damp = plant.deadzone, plant.disturbance, plant.damping
    sat, eff = plant.saturate, plant.effort
    for i in range(n):
        # eq. (25) without Delta tau: the wanted D(tau)
        acc = R[i] - bar[i]
        for j in range(n):
            acc -= (K2[i * n + j] + C[i, j]) * e2[j]
        if law.feedforward == 1:
            acc += disturbance_known(dis, ts, i)  # the noise is never known
        acc += damp[i] * dq[i]  # the model includes the plant's viscous damping
        if sat == 1:  # never ask for more than the joint can receive
            acc = min(max(acc, -eff[i]), eff[i])
        tau[i] = deadzone_inverse(dz, i, acc)
    return plant_input(plant, work, ts, t + 0.5 * h, dq, s)


@njit(cache=True)
def pd_finish(s, t, h, sys, law, R, C):
    """PD + gravity after :func:`~nlinkbln.controllers.common.prepare`: tau = G - Kp e1 - Kd (q' - q_d'),
    ``R`` = G(q) (``C`` is not used)."""
    work, plant = sys.work, sys.plant
    n = work.n
    dq = shift(work.ys, n)
    ts = t + stage_c(work, s) * h
    e1, dqd, tau = work.e1, work.dqd, work.tau
    kp, kd = law.kp, law.kd
    sat, lo, hi = plant.saturate, plant.cmd_lo, plant.cmd_hi
    for i in range(n):
        acc = R[i]
        for j in range(n):
            acc -= kp[i * n + j] * e1[j] + kd[i * n + j] * (dq[j] - dqd[j])
        if sat == 1:
            acc = min(max(acc, lo[i]), hi[i])
        tau[i] = acc
    return plant_input(plant, work, ts, t + 0.5 * h, dq, s)


@register
@register_controller("model-based", order=0)
@dataclass(frozen=True)
class ModelBased(Controller):
    """Model-based BLF control, eq. (25), with the robot's own M, C, G (Pinocchio).

    .. math:: u = -K_2 e_2 - \\left[\\frac{e_{1i}}{b_i^2 - e_{1i}^2}\\right] + C\\alpha + G
              + M\\dot\\alpha + f_{dis},\\qquad \\tau = D^{-1}(u)

    The law knows the deadzone, so instead of adding Delta tau (which depends on tau) it
    commands tau = D^-1(u), the smallest-magnitude input that makes D(tau) = u; then
    D(tau) - Delta tau terms cancel exactly (READING.md). It knows the plant's viscous
    damping too (the URDF's ``<dynamics damping>``, applied by the plant as -d q') and adds
    d q' to u; the paper arm has none.

    Attributes:
        k1: Gains k_i of alpha, eq. (17), > 0.
        K2: K2 = K2^T > 0.
        barrier: :class:`LogBarrier` or :class:`Quadratic`.
        compensate_disturbance: Add the known deterministic f_dis(t) as eq. (25) does
            (the noise part, if any, is never known to the controller).
    """

    k1: Any = 5.0
    K2: Any = 5.0
    barrier: Any = field(default_factory=LogBarrier)
    compensate_disturbance: bool = True

    terms: ClassVar[str] = "rnea+coriolis"
    kernels: ClassVar[tuple[Any, ...]] = (prepare, model_finish)
    label: ClassVar[str] = "model-based"

    def __post_init__(self) -> None:
        object.__setattr__(self, "k1", as_tuple(self.k1))
        object.__setattr__(self, "K2", as_tuple(self.K2))

    def law(self, plant: Any) -> LawRecord:  # noqa: D102
        k1, K2 = self._gains(plant.n, self.k1, self.K2)
        arrays, bar = (c_array(k1), c_array(K2)), self.barrier.record(plant.n)
        return keep(_new_model_law(*arrays, bar, 1 if self.compensate_disturbance else 0), arrays, bar)


@register
@register_controller("pd", order=3)
@dataclass(frozen=True)
class PDGravity(Controller):
    """Baseline: tau = G(q) - Kp e1 - Kd (q' - q_d'), no deadzone compensation.

    Attributes:
        kp: Proportional gain [N m / rad], > 0 (number, diagonal or symmetric positive definite matrix).
        kd: Derivative gain [N m s / rad], > 0 (number, diagonal or matrix).
        barrier: Only its bound is used, to report violations (:class:`Quadratic`).
    """

    kp: Any = 400.0
    kd: Any = 40.0
    barrier: Any = field(default_factory=Quadratic)

    terms: ClassVar[str] = "gravity"
    kernels: ClassVar[tuple[Any, ...]] = (prepare, pd_finish)
    label: ClassVar[str] = "pd"

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", as_tuple(self.kp))
        object.__setattr__(self, "kd", as_tuple(self.kd))

    def law(self, plant: Any) -> LawRecord:  # noqa: D102
        n = plant.n
        k1, kd = self._gains(n, np.ones(n), self.kd, names=("k1", "kd"))  # k1 only forms the reported e2
        arrays = (c_array(k1), c_array(gain_matrix("kp", self.kp, n)), c_array(kd))
        bar = Quadratic(self.barrier.b, self.barrier.weight).record(n)
        return keep(_new_pd_law(*arrays, bar), arrays, bar)
