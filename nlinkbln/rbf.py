"""Gaussian radial-basis-function networks, eq. (7).

.. math:: S_k(X) = \\exp\\left(-\\frac{\\|(X - \\mu_k) / s\\|^2}{\\eta_k^2}\\right)

The paper's "sigma = 100" is read as eta^2 = 100 (eta = 10), as in the authors' public
code; ``s`` is an optional per-input scale (1 for the paper).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._checks import as_tuple
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["RBFNetwork"]


@register
@dataclass(frozen=True)
class RBFNetwork:
    """Centres, widths and input scales of one Gaussian RBF network.

    Attributes:
        centres: (N, d) node centres mu_k.
        eta: Width eta (a number, or one per node); the exponent divides by eta^2.
        scale: Per-input scale s (a number or d numbers); inputs are divided by it.
    """

    centres: Any = ()
    eta: Any = 10.0
    scale: Any = 1.0

    def __post_init__(self) -> None:
        c = np.asarray(self.centres, dtype=float)
        if c.ndim != 2 or c.shape[0] == 0:
            raise ConfigurationError(f"RBF centres must be an (N, d) array with N >= 1, got shape {c.shape}")
        eta = np.asarray(self.eta, dtype=float)
        if eta.ndim > 1 or (eta.ndim == 1 and eta.size != c.shape[0]) or np.any(~np.isfinite(eta)) or np.any(eta <= 0):
            raise ConfigurationError(
                f"RBF eta must be > 0, one number or one per node ({c.shape[0]}), got {self.eta!r}"
            )
        sc = np.asarray(self.scale, dtype=float)
        if sc.ndim > 1 or (sc.ndim == 1 and sc.size != c.shape[1]) or np.any(~np.isfinite(sc)) or np.any(sc <= 0):
            raise ConfigurationError(
                f"RBF scale must be > 0, one number or one per input ({c.shape[1]}), got {self.scale!r}"
            )
        for name in ("centres", "eta", "scale"):
            object.__setattr__(self, name, as_tuple(getattr(self, name)))

    # ------------------------------------------------------------ constructors
    @classmethod
    def paper(cls, dim: int = 4, *, half_width: float = 0.5, eta: float = 10.0) -> RBFNetwork:
        """The paper's 16 nodes: the 2^4 corners of [-0.5, 0.5]^4, eta^2 = 100."""
        return cls.grid(dim, 2, -half_width, half_width, eta=eta)

    @classmethod
    def grid(cls, dim: int, per_axis: int, low: Any, high: Any, *, eta: float = 10.0, scale: Any = 1.0) -> RBFNetwork:
        """A full grid: ``per_axis`` points per input between low and high (per input or one)."""
        lo = np.broadcast_to(np.asarray(low, dtype=float), (dim,))
        hi = np.broadcast_to(np.asarray(high, dtype=float), (dim,))
        if per_axis < 1 or per_axis**dim > 100_000:
            raise ConfigurationError(
                f"RBF grid of {per_axis}^{dim} nodes is not sensible; use 1..{int(100_000 ** (1 / dim))} per axis"
            )
        axes = [
            np.linspace(lo[j], hi[j], per_axis) if per_axis > 1 else np.array([0.5 * (lo[j] + hi[j])])
            for j in range(dim)
        ]
        return cls(centres=np.array(list(itertools.product(*axes))), eta=eta, scale=scale)

    @classmethod
    def random(
        cls,
        dim: int,
        count: int,
        low: Any,
        high: Any,
        *,
        eta: float = 10.0,
        seed: int = 0,
        method: str = "latin",
        scale: Any = 1.0,
    ) -> RBFNetwork:
        """Seeded random centres, ``method`` = ``"uniform"`` or ``"latin"`` (Latin hypercube)."""
        if count < 1:
            raise ConfigurationError(f"RBF count must be >= 1, got {count}")
        rng = np.random.default_rng(seed)
        lo = np.broadcast_to(np.asarray(low, dtype=float), (dim,))
        hi = np.broadcast_to(np.asarray(high, dtype=float), (dim,))
        if method == "uniform":
            u = rng.random((count, dim))
        elif method == "latin":
            u = (np.argsort(rng.random((count, dim)), axis=0) + rng.random((count, dim))) / count
        else:
            raise ConfigurationError(f"RBF method must be 'uniform' or 'latin', got {method!r}")
        return cls(centres=lo + u * (hi - lo), eta=eta, scale=scale)

    # --------------------------------------------------------------- queries
    @property
    def nodes(self) -> int:
        """Number of nodes N."""
        return len(self.centres)

    @property
    def dim(self) -> int:
        """Input dimension d."""
        return len(self.centres[0])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centres (N, d), eta^2 (N,), scale (d,)) as float arrays."""
        c = np.asarray(self.centres, dtype=float)
        eta = np.broadcast_to(np.asarray(self.eta, dtype=float), (c.shape[0],))
        return c, eta**2, np.broadcast_to(np.asarray(self.scale, dtype=float), (c.shape[1],)).copy()

    def basis(self, X: Any) -> np.ndarray:
        """S(X) for X of shape (d,) -> (N,), or (m, d) -> (m, N)."""
        c, eta2, sc = self.arrays()
        x = np.asarray(X, dtype=float)
        if x.shape[-1] != c.shape[1]:
            raise ConfigurationError(f"RBF input must have {c.shape[1]} entries, got shape {x.shape}")
        d = (x[..., None, :] - c) / sc
        return np.exp(-np.sum(d * d, axis=-1) / eta2)
