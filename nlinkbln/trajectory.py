"""Reference trajectories t -> (q_d, q_d', q_d'').

The sinusoid and the quintic are evaluated by the same compiled kernel the simulator uses;
a user callable is evaluated in Python at every RK stage (slower, but any function works).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _kernels as K
from ._checks import as_tuple, per_joint
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["FunctionReference", "Quintic", "Reference", "Sinusoid"]

RefTriple = tuple[np.ndarray, np.ndarray, np.ndarray]


class Reference:
    """Base of the references: ``ref(t, n)`` returns (q_d, q_d', q_d'') each of shape (n,)."""

    kind: int = K.REF_EXTERNAL

    def table(self, n: int) -> np.ndarray:
        """The parameter matrix the kernel reads."""
        return np.zeros((1, n))

    def __call__(self, t: float, n: int) -> RefTriple:
        ix = np.zeros(K.IX_SIZE + 2 * n, dtype=np.int64)
        tab = np.ascontiguousarray(self.table(n), dtype=float)
        ix[K.I_N], ix[K.I_REFKIND], ix[K.I_NREF], ix[K.F_REF] = n, self.kind, tab.shape[0], 0
        out = np.zeros(3 * n)
        K.reference(tab.ravel(), ix, out, float(t), 0, n, 2 * n)
        return out[:n].copy(), out[n : 2 * n].copy(), out[2 * n :].copy()

    def sample(self, t: np.ndarray, n: int) -> RefTriple:
        """Evaluate at many times: three arrays of shape (len(t), n)."""
        vals = [self(float(ti), n) for ti in np.asarray(t, dtype=float)]
        return tuple(np.array([v[k] for v in vals]).reshape(len(vals), n) for k in range(3))  # type: ignore[return-value]

    def start(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """q_d(0) and q_d'(0)."""
        qd, dqd, _ = self(0.0, n)
        return qd, dqd


@register
@dataclass(frozen=True)
class Sinusoid(Reference):
    """q_d,i(t) = offset_i + amplitude_i sin(frequency_i t + phase_i).

    Each field is a number (every joint) or one value per joint.

    Attributes:
        amplitude: [rad or m].
        frequency: [rad/s].
        phase: [rad].
        offset: The nominal pose [rad or m].
    """

    amplitude: Any = 0.1
    frequency: Any = 0.5
    phase: Any = 0.0
    offset: Any = 0.0
    kind = K.REF_SINE

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency", "phase", "offset"):
            object.__setattr__(self, name, as_tuple(getattr(self, name)))

    @classmethod
    def paper(cls) -> Sinusoid:
        """The paper's q_d = 0.1 sin(0.5 t) on every joint (Section IV)."""
        return cls(amplitude=0.1, frequency=0.5)

    def table(self, n: int) -> np.ndarray:  # noqa: D102
        return np.array(
            [per_joint(f"reference {k}", getattr(self, k), n) for k in ("offset", "amplitude", "frequency", "phase")]
        )


@register
@dataclass(frozen=True)
class Quintic(Reference):
    """Quintic point-to-point motion through waypoints, at rest at each waypoint.

    Attributes:
        times: Increasing waypoint times [s], at least two.
        waypoints: One pose per time, shape (len(times), n) [rad or m].
    """

    times: Any = (0.0, 1.0)
    waypoints: Any = ((0.0,), (0.1,))
    kind = K.REF_QUINTIC

    def __post_init__(self) -> None:
        object.__setattr__(self, "times", as_tuple(self.times))
        object.__setattr__(self, "waypoints", as_tuple(self.waypoints))
        t = np.asarray(self.times, dtype=float)
        wp = np.asarray(self.waypoints, dtype=float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ConfigurationError(f"Quintic times must be >= 2 increasing numbers, got {self.times!r}")
        if wp.ndim != 2 or wp.shape[0] != t.size:
            raise ConfigurationError(
                f"Quintic waypoints must have one row per time ({t.size} rows), got shape {wp.shape}"
            )

    def table(self, n: int) -> np.ndarray:  # noqa: D102
        wp = np.asarray(self.waypoints, dtype=float)
        if wp.shape[1] != n:
            raise ConfigurationError(f"Quintic waypoints have {wp.shape[1]} columns but the robot has {n} joints")
        return np.column_stack([np.asarray(self.times, dtype=float), wp])


@dataclass(frozen=True)
class FunctionReference(Reference):
    """Any callable ``fn(t) -> (q_d, q_d', q_d'')``, each of shape (n,).

    Attributes:
        fn: The callable. It is called at every RK stage, in Python.
    """

    fn: Callable[[float], Any] = field(default=lambda t: (0.0, 0.0, 0.0))
    kind = K.REF_EXTERNAL

    def __call__(self, t: float, n: int) -> RefTriple:
        try:
            vals = self.fn(float(t))
            out = tuple(np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy() for v in vals)
        except Exception as exc:
            raise ConfigurationError(
                f"reference function must return (q_d, q_d', q_d'') each of shape ({n},): {exc}"
            ) from None
        if len(out) != 3:
            raise ConfigurationError(f"reference function returned {len(out)} arrays, expected 3")
        return out  # type: ignore[return-value]
