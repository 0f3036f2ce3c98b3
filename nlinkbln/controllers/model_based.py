"""The model-based BLF controller, eq. (25), and the PD-plus-gravity baseline."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .. import _kernels as K
from .._checks import as_tuple, gain_matrix
from .._program import Program
from .._serial import register
from ..barrier import LogBarrier, Quadratic
from .base import Controller

__all__ = ["ModelBased", "PDGravity"]


@register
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

    mode: ClassVar[int] = K.MODE_MODEL
    label: ClassVar[str] = "model-based"

    def __post_init__(self) -> None:
        object.__setattr__(self, "k1", as_tuple(self.k1))
        object.__setattr__(self, "K2", as_tuple(self.K2))

    def pack(self, prog: Program, plant: Any) -> None:  # noqa: D102
        self._pack_gains(prog, plant.n, self.k1, self.K2)
        prog.ix[K.I_FFDIS] = 1 if self.compensate_disturbance else 0


@register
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

    mode: ClassVar[int] = K.MODE_PD
    label: ClassVar[str] = "pd"

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", as_tuple(self.kp))
        object.__setattr__(self, "kd", as_tuple(self.kd))

    def pack(self, prog: Program, plant: Any) -> None:  # noqa: D102
        n = plant.n
        self._pack_gains(prog, n, np.ones(n), self.kd)  # k1 is unused by PD
        prog.put(K.F_KP, gain_matrix("kp", self.kp, n))
        prog.ix[K.I_CONSTR] = 0
