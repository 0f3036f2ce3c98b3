"""The tan-type barrier Lyapunov function."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from .._checks import as_tuple
from .._serial import register
from .base import Barrier, register_barrier

KIND = 2


@njit(cache=True, inline="always")
def term(e1, b, kappa):
    """kappa e1 / cos^2(pi e1^2 / (2 b^2)) and whether |e1| < b."""
    r = e1 * e1 / (b * b)
    if r >= 1.0:
        return kappa * e1 / 1e-300, False
    c = math.cos(0.5 * math.pi * r)
    return kappa * e1 / (c * c), True


@njit(cache=True, inline="always")
def value(e1, b, kappa):
    """kappa b^2 / pi tan(pi e1^2 / (2 b^2)); inf outside."""
    r = e1 * e1 / (b * b)
    if r >= 1.0:
        return math.inf
    return kappa * b * b / math.pi * math.tan(0.5 * math.pi * r)


@register
@register_barrier("tan")
@dataclass(frozen=True)
class TanBarrier(Barrier):
    """V1 = sum kappa_i b_i^2 / pi tan(pi e1_i^2 / (2 b_i^2)): finite only for |e1_i| < b_i.

    The law's term is dV1/de1_i = kappa_i e1_i / cos^2(pi e1_i^2 / (2 b_i^2)). Near e1 = 0 it is
    the quadratic's kappa_i e1_i (and V1 tends to the quadratic as b grows); it grows without
    bound as |e1_i| -> b_i, as (4 / pi^2) kappa_i e1_i / (1 - e1_i^2 / b_i^2)^2, faster than the
    log barrier's kappa_i e1_i / (b_i^2 (1 - e1_i^2 / b_i^2)).

    Swapping barriers (``--barrier tan``, :meth:`from_log_weight`) takes kappa_i = w_i / b_i^2 for a
    log barrier of weight w_i, so that both act alike on small errors: with the paper's weight
    1 and b = 0.005 that is kappa = 4e4. (With kappa = 1 the term is the quadratic's until
    |e1| is within a few per cent of b, and the paper's gain-5 cases reach the bound.)

    Attributes:
        b: The bound on |e1_i| [rad or m], a number or one per joint, > 0.
        weight: kappa_i, a number or one per joint, > 0.
    """

    b: Any = 0.005
    weight: Any = 1.0
    kind = KIND
    constrained = True

    @classmethod
    def from_log_weight(cls, b: Any, weight: Any) -> TanBarrier:
        """kappa_i = weight_i / b_i^2: the log barrier's small-error spring weight / b^2."""
        bb = np.asarray(as_tuple(b), dtype=float)
        return cls(b, as_tuple(np.asarray(as_tuple(weight), dtype=float) / bb**2))

    def log_weight(self) -> Any:
        """kappa_i b_i^2."""
        bb = np.asarray(self.b, dtype=float)
        return as_tuple(np.asarray(self.weight, dtype=float) * bb**2)
