"""What every barrier shares: the bound b, the weight kappa, the kernels' record."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numba import njit
from numba.experimental import structref

from .._checks import as_tuple, check_kind, per_joint
from .._records import FLOAT, FP, INT, Record, RecordProxy, address, c_array, keep
from ..exceptions import ConfigurationError

__all__ = ["BARRIERS", "Barrier", "BarrierRecord", "register_barrier"]


@structref.register
class BarrierType(Record):
    """Numba type of :class:`BarrierRecord`."""


class BarrierRecord(RecordProxy):
    """kind, the bound b (n,) and the weight kappa (n,)."""


structref.define_boxing(BarrierType, BarrierRecord)
BARRIER_T = BarrierType(
    [
        ("kind", INT), ("b", FP), ("weight", FP),
        ("lo", FP), ("hi", FP), ("beta", FLOAT), ("intersect", INT),  # a time-varying barrier's (joint_limits)
    ]
)  # fmt: skip


@njit(cache=True)
def _new_barrier(kind, b, weight, lo, hi, beta, intersect):
    r = structref.new(BARRIER_T)
    r.kind, r.b, r.weight = kind, address(b), address(weight)
    r.lo, r.hi, r.beta, r.intersect = address(lo), address(hi), beta, intersect
    return r


#: CLI and TOML names -> barrier classes (filled by :func:`register_barrier`)
BARRIERS: dict[str, type[Barrier]] = {}


def register_barrier(name: str) -> Any:
    """Class decorator: make a barrier selectable as ``--barrier NAME`` and ``barrier = "NAME"``."""

    def deco(cls: type[Barrier]) -> type[Barrier]:
        BARRIERS[name] = cls
        cls.key = name
        return cls

    return deco


class Barrier:
    """Base of the barriers V1(e1) = sum_i kappa_i v(e1_i; b_i): validated b and kappa, per joint.

    A barrier is one module: its class (a frozen dataclass with fields ``b`` and ``weight``,
    ``kind`` and ``constrained`` set) and its kernels ``term(e1, b, kappa) -> (dV1/de1, inside)``
    and ``value(e1, b, kappa)``, dispatched on ``kind`` in :mod:`nlinkbln.barriers.kernels`.
    """

    kind: ClassVar[int]
    key: ClassVar[str]
    #: True when V1 is infinite at |e1_i| = b_i (the controller then keeps |e1| < b).
    constrained: ClassVar[bool]
    #: True when the bounds move with the reference (-k_a(t) < e1 < k_b(t): results record them).
    time_varying: ClassVar[bool] = False
    b: Any
    weight: Any

    def __new__(cls, *args: Any, **kwargs: Any) -> Barrier:
        from .kernels import KINDS

        check_kind(cls, KINDS, "barrier")
        return super().__new__(cls)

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

    def record(self, n: int) -> BarrierRecord:
        """The kernels' record for n joints."""
        arrays = (c_array(self.bound(n)), c_array(self.weights(n)))
        lo, hi, beta, intersect = self._extra(n)
        lo, hi = c_array(lo), c_array(hi)
        return keep(_new_barrier(self.kind, *arrays, lo, hi, beta, intersect), arrays, lo, hi)

    def _extra(self, n: int) -> tuple[np.ndarray, np.ndarray, float, int]:
        """The record's fields of a time-varying barrier (lower, upper, beta, intersect); none here."""
        return np.zeros(n), np.zeros(n), 0.0, 0

    @classmethod
    def from_log_weight(cls, b: Any, weight: Any) -> Barrier:
        """This kind of barrier with bound b whose law acts on small errors like a log barrier of
        weight ``weight`` (the same dterm/de1 at e1 = 0); the quadratic keeps the paper's
        convention instead (the same weight: Figs. 11-14 use 1 for both)."""
        return cls(b, weight)  # type: ignore[call-arg]

    def log_weight(self) -> Any:
        """The weight of the log barrier that acts like this one on small errors (see
        :meth:`from_log_weight`)."""
        return self.weight

    def as_kind(self, constrained: bool, b: Any = None) -> Barrier:
        """This barrier (constrained; the log barrier if this one is not) or the quadratic, with b
        (or a new b) and the weight converted by :meth:`from_log_weight`."""
        from .log import LogBarrier
        from .quadratic import Quadratic

        cls: type[Barrier]
        if constrained:
            cls = type(self) if self.constrained else LogBarrier
        else:
            cls = Quadratic
        return cls.from_log_weight(self.b if b is None else b, self.log_weight())

    def _rows(self, e1: Any) -> tuple[np.ndarray, tuple[int, ...]]:
        e = np.asarray(e1, dtype=float)
        shape = e.shape
        return np.ascontiguousarray(e.reshape(-1, shape[-1] if e.ndim else 1)), shape

    def term(self, e1: Any) -> np.ndarray:
        """dV1/de1_i, the term of eq. (25), (28), (54), for e1 of shape (n,) or (m, n).

        Raises:
            ConfigurationError: e1 outside the barrier's domain |e1_i| < b_i.
        """
        from .kernels import apply_term

        e, shape = self._rows(e1)
        out, inside = apply_term(self.record(e.shape[1]), e)
        if not inside:
            raise ConfigurationError(
                f"e1 = {np.asarray(e1).tolist()} is outside the barrier's domain |e1| < b = "
                f"{self.bound(e.shape[1]).tolist()}"
            )
        return out.reshape(shape)

    def value(self, e1: Any) -> np.ndarray:
        """V1(e1), summed over the joints (last axis); +inf outside the domain."""
        from .kernels import apply_value

        e, shape = self._rows(e1)
        v = apply_value(self.record(e.shape[1]), e)
        return v[0] if len(shape) <= 1 else v.reshape(shape[:-1])
