"""Barrier functions on the tracking error e1: the log barrier of eq. (15) and the quadratic.

The controllers use only :meth:`term` (dV1/de1), which enters eq. (25), (28) and (54); the
unconstrained controllers of Figs. 11-14 are the same controllers with :class:`Quadratic`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._checks import as_tuple, per_joint
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["LogBarrier", "Quadratic"]


class _Bounded:
    """The bound b and the weight kappa shared by both barriers: validated once, broadcast per joint."""

    b: Any
    weight: Any
    constrained: bool

    def __post_init__(self) -> None:
        object.__setattr__(self, "b", as_tuple(self.b))
        object.__setattr__(self, "weight", as_tuple(self.weight))
        bb = np.asarray(self.b, dtype=float)
        if np.any(~np.isfinite(bb)) or np.any(bb <= 0):
            raise ConfigurationError(f"bound b must be > 0 on every joint, got {self.b!r}")
        kk = np.asarray(self.weight, dtype=float)
        if np.any(~np.isfinite(kk)) or np.any(kk <= 0):
            raise ConfigurationError(f"barrier weight must be > 0 on every joint, got {self.weight!r}")

    def bound(self, n: int) -> np.ndarray:
        """b as an (n,) array."""
        return per_joint("bound b", self.b, n, positive=True)

    def weights(self, n: int) -> np.ndarray:
        """kappa as an (n,) array."""
        return per_joint("barrier weight", self.weight, n, positive=True)

    def as_kind(self, constrained: bool, b: Any = None) -> _Bounded:
        """The log barrier (constrained) or the quadratic, with this weight and b (or a new b)."""
        cls = LogBarrier if constrained else Quadratic
        return cls(self.b if b is None else b, self.weight)


@register
@dataclass(frozen=True)
class LogBarrier(_Bounded):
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
    constrained = True

    def value(self, e1: Any) -> np.ndarray:
        """V1(e1); +inf outside the domain |e1_i| < b_i."""
        e = np.asarray(e1, dtype=float)
        b2 = self.bound(e.shape[-1]) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            v = 0.5 * self.weights(e.shape[-1]) * np.log(b2 / (b2 - e * e))
        v = np.where(np.abs(e) < np.sqrt(b2), v, np.inf)
        return v.sum(axis=-1)

    def term(self, e1: Any) -> np.ndarray:
        """dV1/de1_i = kappa_i e1_i / (b_i^2 - e1_i^2), the term of eq. (25), (28), (54)."""
        e = np.asarray(e1, dtype=float)
        b2 = self.bound(e.shape[-1]) ** 2
        if np.any(np.abs(e) ** 2 >= b2):
            raise ConfigurationError(
                f"e1 = {e.tolist()} is outside the barrier's domain |e1| < b = {np.sqrt(b2).tolist()}"
            )
        return self.weights(e.shape[-1]) * e / (b2 - e * e)


@register
@dataclass(frozen=True)
class Quadratic(_Bounded):
    """V1 = 1/2 sum kappa_i e1_i^2: no constraint. ``b`` is kept only to report violations and draw it.

    Attributes:
        b: The bound the results are judged against [rad or m] (not enforced).
        weight: kappa_i, as for :class:`LogBarrier` (paper: 1).
    """

    b: Any = 0.005
    weight: Any = 1.0
    constrained = False

    def value(self, e1: Any) -> np.ndarray:
        """V1(e1) = 1/2 sum kappa_i e1_i^2."""
        e = np.asarray(e1, dtype=float)
        return 0.5 * np.sum(self.weights(e.shape[-1]) * e * e, axis=-1)

    def term(self, e1: Any) -> np.ndarray:
        """dV1/de1 = kappa e1."""
        e = np.asarray(e1, dtype=float)
        return self.weights(e.shape[-1]) * e
