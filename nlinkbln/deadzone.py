"""Input deadzones D(tau), applied per joint: the paper's nonlinear one, a linear one, none.

Every deadzone has ``__call__`` (D) and ``inverse`` (the smallest-magnitude input that reaches
a wanted output). The maths runs in compiled kernels shared with the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from . import _kernels as K
from ._checks import as_tuple, per_joint
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["Deadzone", "LinearDeadzone", "NoDeadzone", "NonlinearDeadzone"]

#: The inverse of the paper's branch is tabulated up to this input [N m]; beyond, its
#: output saturates at the last hump's peak (about 4 * TAU_TABLE_MAX).
TAU_TABLE_MAX = 2000.0


class Deadzone:
    """Base of the deadzones. Subclasses set ``kind`` and define ``params(n)``."""

    kind: ClassVar[int]

    def params(self, n: int) -> np.ndarray:
        """Per-joint parameters as a (4, n) array: rows b_r, b_l, m_r, m_l."""
        raise NotImplementedError

    def humps(self, n: int) -> np.ndarray:
        """Table used by the inverse of a non-monotone branch, shape (n, K, 3)."""
        return np.zeros((n, 1, 3))

    def _as2d(self, x: Any) -> tuple[np.ndarray, tuple[int, ...]]:
        a = np.asarray(x, dtype=float)
        shape = a.shape
        a2 = a.reshape(1, 1) if a.ndim == 0 else a.reshape(-1, shape[-1])
        return np.ascontiguousarray(a2), shape

    def __call__(self, tau: Any) -> np.ndarray:
        """D(tau) for tau of shape (n,) or (m, n) (or a scalar, for one joint)."""
        a, shape = self._as2d(tau)
        return K.dz_apply(self.kind, self.params(a.shape[1]), a).reshape(shape)

    def inverse(self, u: Any) -> np.ndarray:
        """The input tau of smallest magnitude with D(tau) = u (0 for u = 0)."""
        a, shape = self._as2d(u)
        n = a.shape[1]
        return K.dz_inverse_apply(self.kind, self.params(n), self.humps(n), a).reshape(shape)


@register
@dataclass(frozen=True)
class NoDeadzone(Deadzone):
    """D(tau) = tau."""

    kind: ClassVar[int] = K.DZ_NONE

    def params(self, n: int) -> np.ndarray:  # noqa: D102
        return np.zeros((4, n))


@register
@dataclass(frozen=True)
class LinearDeadzone(Deadzone):
    """The standard linear deadzone.

    .. math:: D(\\tau) = m_r(\\tau - b_r)\\ (\\tau \\ge b_r),\\quad 0\\ (b_l<\\tau<b_r),\\quad
              m_l(\\tau - b_l)\\ (\\tau \\le b_l)

    Attributes:
        b_r: Right breakpoint [N m], > 0 (a number or one per joint).
        b_l: Left breakpoint [N m], < 0.
        m_r: Right slope, > 0.
        m_l: Left slope, > 0.
    """

    b_r: Any = 2.5
    b_l: Any = -4.5
    m_r: Any = 1.0
    m_l: Any = 1.0
    kind: ClassVar[int] = K.DZ_LINEAR

    def __post_init__(self) -> None:
        for name in ("b_r", "b_l", "m_r", "m_l"):
            object.__setattr__(self, name, as_tuple(getattr(self, name)))
        _check_breakpoints(self.b_r, self.b_l)
        for name in ("m_r", "m_l"):
            if np.any(np.asarray(getattr(self, name), dtype=float) <= 0):
                raise ConfigurationError(f"LinearDeadzone {name} must be > 0, got {getattr(self, name)!r}")

    def params(self, n: int) -> np.ndarray:  # noqa: D102
        return np.array([per_joint(f"deadzone {k}", getattr(self, k), n) for k in ("b_r", "b_l", "m_r", "m_l")])


@register
@dataclass(frozen=True)
class NonlinearDeadzone(Deadzone):
    """The paper's deadzone, eq. (2) with (85)-(86) as corrected in READING.md.

    .. math:: D(\\tau) = 2(\\tau - b_r)(\\sin\\tau + 1)\\ (\\tau \\ge b_r),\\quad
              0\\ (b_l<\\tau<b_r),\\quad (\\tau - b_l)^3\\ (\\tau \\le b_l)

    The right branch is not monotone: its gain vanishes where sin(tau) = -1, and its first
    hump peaks near tau = 8.2 at about 22.1 N m. ``inverse`` returns the smallest tau that
    reaches the wanted output.

    Attributes:
        b_r: Right breakpoint [N m], > 0 (paper: 2.5).
        b_l: Left breakpoint [N m], < 0 (paper: -4.5).
    """

    b_r: Any = 2.5
    b_l: Any = -4.5
    kind: ClassVar[int] = K.DZ_PAPER

    def __post_init__(self) -> None:
        object.__setattr__(self, "b_r", as_tuple(self.b_r))
        object.__setattr__(self, "b_l", as_tuple(self.b_l))
        _check_breakpoints(self.b_r, self.b_l)

    def params(self, n: int) -> np.ndarray:  # noqa: D102
        P = np.ones((4, n))
        P[0] = per_joint("deadzone b_r", self.b_r, n)
        P[1] = per_joint("deadzone b_l", self.b_l, n)
        return P

    def humps(self, n: int) -> np.ndarray:  # noqa: D102
        tables = [K.hump_table(float(br), TAU_TABLE_MAX) for br in per_joint("deadzone b_r", self.b_r, n)]
        k = min(t.shape[0] for t in tables)
        return np.ascontiguousarray(np.stack([t[:k] for t in tables]))


def _check_breakpoints(b_r: Any, b_l: Any) -> None:
    br, bl = np.asarray(b_r, dtype=float), np.asarray(b_l, dtype=float)
    if np.any(~np.isfinite(br)) or np.any(br <= 0):
        raise ConfigurationError(f"deadzone b_r must be > 0 (Assumption 3), got {b_r!r}")
    if np.any(~np.isfinite(bl)) or np.any(bl >= 0):
        raise ConfigurationError(f"deadzone b_l must be < 0 (Assumption 3), got {b_l!r}")
