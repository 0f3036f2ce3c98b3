"""External disturbances f_dis(t) of eq. (1): the paper's, none, and seeded noise on top."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._checks import as_tuple, per_joint, positive_scalar
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["Disturbance"]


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
        m = int(math.ceil(duration / self.noise_dt)) + 2
        return np.random.default_rng(self.seed).normal(0.0, self.noise_std, size=(m, n))

    def __call__(self, t: Any, n: int, *, duration: float | None = None) -> np.ndarray:
        """f_dis at time(s) t, shape (n,) for a scalar t or (len(t), n).

        Args:
            t: Time [s], scalar or array, >= 0.
            n: Number of joints.
            duration: Horizon of the noise table (default: max(t)); the simulator uses the
                run's duration, so the same seed gives the same samples.
        """
        ts = np.atleast_1d(np.asarray(t, dtype=float))
        P = self.params(n)
        f = P[0] * (1.0 - np.exp(-P[1] * ts[:, None])) * np.sin(P[2] * ts[:, None])
        if self.noise_std > 0:
            table = self.noise_table(n, float(duration if duration is not None else ts.max()))
            k = np.minimum((ts / self.noise_dt).astype(int), table.shape[0] - 1)
            f = f + table[k]
        return f[0] if np.ndim(t) == 0 else f
