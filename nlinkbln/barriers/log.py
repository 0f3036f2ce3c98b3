"""The log barrier of eq. (15)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from numba import njit

from .._serial import register
from .base import Barrier, register_barrier

KIND = 0


@njit(cache=True, inline="always")
def term(e1, b, kappa):
    """kappa e1 / (b^2 - e1^2) and whether |e1| < b."""
    den = b * b - e1 * e1
    if den <= 0.0:
        return kappa * e1 / 1e-300, False
    return kappa * (e1 / den), True


@njit(cache=True, inline="always")
def value(e1, b, kappa):
    """kappa / 2 ln(b^2 / (b^2 - e1^2)); inf outside."""
    den = b * b - e1 * e1
    if den <= 0.0:
        return math.inf
    return 0.5 * kappa * math.log(b * b / den)


@register
@register_barrier("log")
@dataclass(frozen=True)
class LogBarrier(Barrier):
    """V1 = 1/2 sum kappa_i ln(b_i^2 / (b_i^2 - e1_i^2)), eq. (15); finite only for |e1_i| < b_i.

    The paper's barrier has kappa = 1. Any kappa_i > 0 keeps it a barrier Lyapunov function
    (the proof of Theorem 1 goes through with kappa_i scaling the e1 terms), and the law's
    term becomes kappa_i e1_i / (b_i^2 - e1_i^2): near e1 = 0 a spring of stiffness
    kappa_i / b_i^2. The generic defaults choose kappa_i from each joint's inertia.

    Attributes:
        b: The bound on |e1_i| [rad or m], a number or one per joint, > 0.
        weight: kappa_i [N m rad or N m], a number or one per joint, > 0 (paper: 1).
    """

    b: Any = 0.005
    weight: Any = 1.0
    kind = KIND
    constrained = True
