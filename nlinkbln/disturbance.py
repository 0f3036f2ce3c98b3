"""External disturbances f_dis(t) of eq. (1): the paper's, none, and seeded noise on top.

The maths is the kernels :func:`disturbance` and :func:`disturbance_known` of this module (the
simulator's stages and :meth:`Disturbance.__call__` both run them), reading a
:class:`DisturbanceRecord`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numba.experimental import structref

from ._checks import as_tuple, check_seed, per_joint, positive_scalar
from ._records import FLOAT, FP, INT, Record, RecordProxy, address, c_array, keep
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["Disturbance"]


@structref.register
class DisturbanceType(Record):
    """Numba type of :class:`DisturbanceRecord`."""


class DisturbanceRecord(RecordProxy):
    """amplitude A, rate r, frequency w (n,), the held noise samples (m, n) and their hold time."""


structref.define_boxing(DisturbanceType, DisturbanceRecord)
DISTURBANCE_T = DisturbanceType(
    [
        ("amplitude", FP),
        ("rate", FP),
        ("frequency", FP),
        ("noise", FP),  # (rows, n): sample k of joint i at k n + i
        ("noise_rows", INT),
        ("n", INT),
        ("noise_dt", FLOAT),
    ]
)


@njit(cache=True)
def _new_disturbance(amplitude, rate, frequency, noise, noise_dt):
    r = structref.new(DISTURBANCE_T)
    r.amplitude, r.rate, r.frequency = address(amplitude), address(rate), address(frequency)
    r.noise, r.noise_rows, r.n, r.noise_dt = address(noise), noise.shape[0], noise.shape[1], noise_dt
    return r


@njit(cache=True, inline="always")
def disturbance_known(dis, t, i):
    """The deterministic part A (1 - exp(-r t)) sin(w t) of f_dis_i(t) (what a model may know)."""
    return dis.amplitude[i] * (1.0 - math.exp(-dis.rate[i] * t)) * math.sin(dis.frequency[i] * t)


@njit(cache=True, inline="always")
def disturbance(dis, t, tn, i):
    """f_dis_i(t) = A (1 - exp(-r t)) sin(w t) + the Gaussian noise sample held at time tn.

    The simulator passes the midpoint of the integration step as tn, so every stage of a step
    that ends on a hold boundary reads the interval's own sample.
    """
    f = disturbance_known(dis, t, i)
    rows = dis.noise_rows
    if rows > 0:
        k = int(tn / dis.noise_dt)
        if k >= rows:
            k = rows - 1
        f += dis.noise[k * dis.n + i]
    return f


@njit(cache=True)
def _sample(dis, ts, n):
    out = np.empty((ts.size, n))
    for a in range(ts.size):
        for i in range(n):
            out[a, i] = disturbance(dis, ts[a], ts[a], i)
    return out


#: The most held noise samples a run may draw (all joints together).
MAX_NOISE_SAMPLES = 50_000_000


@register
@dataclass(frozen=True)
class Disturbance:
    """f_dis_i(t) = A_i (1 - exp(-r_i t)) sin(w_i t) + n_i(t), the same form on every joint.

    It enters eq. (1) on the left with a plus sign, so it opposes the input. The paper's
    values are A = 1.5 [N m], r = 0.28 [1/s], w = 0.5 pi [rad/s]. The optional noise n_i(t)
    is zero-mean Gaussian with standard deviation ``noise_std`` [N m], held constant over
    intervals of ``noise_dt`` [s] (so a fixed-step integrator sees a well-defined input), and
    reproducible from ``seed``.

    Attributes:
        amplitude: A [N m], a number or one per joint (0 turns the deterministic part off).
        rate: r [1/s], >= 0.
        frequency: w [rad/s].
        noise_std: Standard deviation of the noise [N m], >= 0.
        noise_dt: Hold interval of the noise [s], > 0.
        seed: Seed of the noise generator.
    """

    amplitude: Any = 1.5
    rate: Any = 0.28
    frequency: Any = 0.5 * math.pi
    noise_std: float = 0.0
    noise_dt: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("amplitude", "rate", "frequency"):
            object.__setattr__(self, name, as_tuple(getattr(self, name)))
            if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                raise ConfigurationError(f"disturbance {name} must be finite, got {getattr(self, name)!r}")
        if np.any(np.asarray(self.rate, dtype=float) < 0):
            raise ConfigurationError(f"disturbance rate must be >= 0, got {self.rate!r}")
        if not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ConfigurationError(f"disturbance noise_std must be >= 0, got {self.noise_std!r}")
        positive_scalar("disturbance noise_dt", self.noise_dt)
        check_seed("disturbance seed", self.seed)

    @classmethod
    def paper(cls, *, noise_std: float = 0.0, seed: int = 0) -> Disturbance:
        """The paper's 1.5 (1 - exp(-0.28 t)) sin(0.5 pi t) on every joint."""
        return cls(noise_std=noise_std, seed=seed)

    @classmethod
    def none(cls) -> Disturbance:
        """No disturbance."""
        return cls(amplitude=0.0, noise_std=0.0)

    def params(self, n: int) -> np.ndarray:
        """(3, n): amplitude, rate, frequency per joint."""
        return np.array(
            [
                per_joint("disturbance amplitude", self.amplitude, n),
                per_joint("disturbance rate", self.rate, n, nonneg=True),
                per_joint("disturbance frequency", self.frequency, n),
            ]
        )

    def noise_table(self, n: int, duration: float) -> np.ndarray:
        """The held noise samples covering [0, duration], shape (m, n); (0, n) without noise."""
        if self.noise_std == 0.0:
            return np.zeros((0, n))
        m = math.ceil(duration / self.noise_dt) + 2
        if m * n > MAX_NOISE_SAMPLES:
            raise ConfigurationError(
                f"disturbance noise_dt = {self.noise_dt:g} s over {duration:g} s needs {m:.3g} samples per joint, "
                f"beyond the budget of {MAX_NOISE_SAMPLES:g} in all; raise noise_dt or shorten the run"
            )
        return np.random.default_rng(self.seed).normal(0.0, self.noise_std, size=(m, n))

    def __call__(self, t: Any, n: int, *, duration: float | None = None) -> np.ndarray:
        """f_dis at time(s) t, shape (n,) for a scalar t or (len(t), n).

        Args:
            t: Time [s], scalar or array, >= 0.
            n: Number of joints.
            duration: Horizon of the noise table (default: max(t)); the simulator uses the
                run's duration, so the same seed gives the same samples.
        """
        ts = c_array(np.atleast_1d(np.asarray(t, dtype=float)))
        f = _sample(self.record(n, float(duration if duration is not None else ts.max())), ts, n)
        return f[0] if np.ndim(t) == 0 else f

    def record(self, n: int, duration: float) -> DisturbanceRecord:
        """The kernels' record for n joints, with the noise samples covering [0, duration]."""
        P = self.params(n)
        arrays = (c_array(P[0]), c_array(P[1]), c_array(P[2]), c_array(self.noise_table(n, duration)))
        return keep(_new_disturbance(*arrays, float(self.noise_dt)), arrays)
