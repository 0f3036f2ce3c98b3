"""The quadratic V1: no constraint (the unconstrained controllers of Figs. 11-14)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from numba import njit

from .._serial import register
from .base import Barrier, register_barrier

KIND = 1


@njit(cache=True, inline="always")
def term(e1, b, kappa):
    """kappa e1 (always inside)."""
    return kappa * e1, True


@njit(cache=True, inline="always")
def value(e1, b, kappa):
    """kappa e1^2 / 2."""
    return 0.5 * kappa * e1 * e1


@register
@register_barrier("quadratic")
@dataclass(frozen=True)
class Quadratic(Barrier):
    """V1 = 1/2 sum kappa_i e1_i^2: no constraint. ``b`` is kept only to report violations and draw it.

    Attributes:
        b: The bound the results are judged against [rad or m] (not enforced).
        weight: kappa_i, as for :class:`~nlinkbln.barriers.LogBarrier` (paper: 1).
    """

    b: Any = 0.005
    weight: Any = 1.0
    kind = KIND
    constrained = False
