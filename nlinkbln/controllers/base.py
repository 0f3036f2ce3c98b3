"""The small interface every controller shares."""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, ClassVar

import numpy as np

from .._checks import gain_matrix, per_joint
from .._program import Program
from .._serial import to_plain
from ..barrier import LogBarrier, Quadratic
from ..exceptions import ConfigurationError

__all__ = ["Controller", "GainWarning"]


class GainWarning(UserWarning):
    """The gains break a sufficient condition of the paper's stability proof."""


class Controller:
    """Base of the controllers.

    A controller is a frozen dataclass of its parameters. It owns an internal state z
    (network weights, observer states) as one flat array; the simulator integrates it with
    the plant. Subclasses set ``mode`` and implement ``state_size``, ``initial_state`` and
    ``pack`` (which writes their parameters for the compiled kernels).

    The unconstrained variant of a controller is the same class with a
    :class:`~nlinkbln.barrier.Quadratic` barrier: see :meth:`unconstrained`.
    """

    mode: ClassVar[int]
    label: ClassVar[str]
    #: The sufficient condition on K2 of the stability proof: lambda_min(K2 - c I) > 0.
    k2_margin: ClassVar[float] = 0.0
    barrier: Any

    @property
    def constrained(self) -> bool:
        """True with the log barrier of eq. (15)."""
        return bool(self.barrier.constrained)

    @property
    def name(self) -> str:
        """e.g. ``"state-feedback"`` or ``"state-feedback (unconstrained)"``."""
        return self.label + ("" if self.constrained else " (unconstrained)")

    def unconstrained(self) -> Controller:
        """The same controller with the quadratic V1 = 1/2 e1^T e1 (b kept for reporting)."""
        return dataclasses.replace(self, barrier=self.barrier.as_kind(False))  # type: ignore[type-var]

    def with_barrier(self, barrier: LogBarrier | Quadratic) -> Controller:
        """A copy with another barrier."""
        return dataclasses.replace(self, barrier=barrier)  # type: ignore[type-var]

    def bound(self, n: int) -> np.ndarray:
        """The bound b (n,) on |e1| (enforced when constrained, reported otherwise)."""
        return self.barrier.bound(n)

    def state_size(self, n: int) -> int:
        """Length of z for n joints."""
        return 0

    def initial_state(self, n: int, q0: np.ndarray, dq0: np.ndarray) -> np.ndarray:
        """z(0)."""
        return np.zeros(self.state_size(n))

    def state_joints(self, n: int) -> np.ndarray:
        """The joint each entry of z belongs to (int array of length ``state_size(n)``)."""
        return np.zeros(self.state_size(n), dtype=int)

    def weight_blocks(self, n: int) -> list[tuple[str, slice]]:
        """Named slices of z that hold network weights (for the weight-norm plots)."""
        return []

    def pack(self, prog: Program, plant: Any) -> None:
        """Write this controller's parameters into ``prog`` (once, before the loop)."""
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        """A plain dict of every parameter; ``nlinkbln._serial.from_plain`` rebuilds the controller."""
        return to_plain(self)

    # helpers for subclasses
    def _pack_gains(self, prog: Program, n: int, k1: Any, K2: Any, *, e2_gain: Any = None) -> None:
        from .. import _kernels as K

        if not isinstance(self.barrier, (LogBarrier, Quadratic)):
            raise ConfigurationError(f"barrier must be LogBarrier or Quadratic, got {self.barrier!r}")
        k1v = per_joint("k1", k1, n, positive=True)
        K2m = gain_matrix("K2", K2, n)
        prog.put(K.F_K1, k1v)
        prog.put(K.F_K2, K2m)
        prog.put(K.F_B, self.barrier.bound(n))
        prog.put(K.F_KAPPA, self.barrier.weights(n))
        prog.ix[K.I_CONSTR] = 1 if self.constrained else 0
        prog.ix[K.I_MODE] = self.mode
        c = np.ones(n) if e2_gain is None else np.asarray(e2_gain, dtype=float)
        lam_min = float(np.linalg.eigvalsh(K2m - self.k2_margin * np.diag(c)).min())
        if self.k2_margin and lam_min <= 0:
            warnings.warn(
                f"{self.label}: lambda_min(K2 - {self.k2_margin:g} C) = {lam_min:g} <= 0 with C = diag(e2_gain), "
                f"so the sufficient condition lambda_min(K2 - {self.k2_margin:g} C) > 0 of the stability proof "
                "does not hold; raise K2",
                GainWarning,
                stacklevel=3,
            )
