"""Gaussian radial-basis-function networks, eq. (7).

.. math:: S_k(X) = \\exp\\left(-\\frac{\\|(X - \\mu_k) / s\\|^2}{\\eta_k^2}\\right)

The paper's "sigma = 100" is read as eta^2 = 100 (eta = 10), as in the authors' public
code; ``s`` is an optional per-input scale (1 for the paper).

The kernel :func:`network` (the basis, W^T S and the update law (29)-(30) for every joint)
reads a :class:`NetworkRecord`: the centres, 1/eta^2, 1/s, Gamma_i and sigma_i, and the
factorisation of a basis whose nodes share one width.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numba.experimental import structref

from ._checks import as_tuple, per_joint
from ._records import FP, INT, IP, Record, RecordProxy, address, c_array, c_int_array, keep, shift
from ._serial import register
from .exceptions import ConfigurationError

__all__ = ["RBFNetwork"]


@structref.register
class NetworkType(Record):
    """Numba type of :class:`NetworkRecord`."""


class NetworkRecord(RecordProxy):
    """One network and its adaptation law (see :func:`network`)."""


structref.define_boxing(NetworkType, NetworkRecord)
NETWORK_T = NetworkType(
    [
        ("nodes", INT),  # N (0: no network)
        ("dim", INT),  # d
        ("centres", FP),  # (N, d)
        ("inv_eta2", FP),  # 1 / eta_k^2 (N,)
        ("inv_scale", FP),  # 1 / s_j (d,)
        ("gamma", FP),  # Gamma_i (n,)
        ("sigma", FP),  # sigma_i (n,)
        ("factored", INT),  # 1: one width, S from per-input factors
        ("grid", INT),  # 1: a full grid in product order (S by outer products)
        ("n_values", INT),  # U
        ("fac_values", FP),  # the distinct centre coordinates (U,)
        ("fac_input", IP),  # the input of each (U,)
        ("fac_index", IP),  # node k, input j -> its factor (N, d); unused on a grid
        ("grid_counts", IP),  # factors per input on a grid (d,)
        ("scaled", INT),  # 1: joint i's four signals are divided by their own input scales first
        ("inv_input", FP),  # 1 / input_scale (n, 4): joint i's q, q', alpha, alpha' (or tau, q, q', alpha)
    ]
)


@njit(cache=True)
def _new_network(
    nodes,
    dim,
    centres,
    inv_eta2,
    inv_scale,
    gamma,
    sigma,
    factored,
    grid,
    values,
    inputs,
    index,
    counts,
    scaled,
    inv_in,
):
    r = structref.new(NETWORK_T)
    r.nodes, r.dim, r.centres, r.inv_eta2, r.inv_scale = (
        nodes,
        dim,
        address(centres),
        address(inv_eta2),
        address(inv_scale),
    )
    r.gamma, r.sigma, r.factored, r.grid = address(gamma), address(sigma), factored, grid
    r.n_values, r.fac_values, r.fac_input = values.size, address(values), address(inputs)
    r.fac_index, r.grid_counts = address(index), address(counts)
    r.scaled, r.inv_input = scaled, address(inv_in)
    return r


def _network_record(
    nodes: int, dim: int, arrays: tuple, factored: int, grid: int, ints: tuple, scaled: int = 0
) -> NetworkRecord:
    c, ie, isc, g, sg, values, inv_in = arrays
    inputs, index, counts = ints
    return keep(
        _new_network(nodes, dim, c, ie, isc, g, sg, factored, grid, values, inputs, index, counts, scaled, inv_in),
        arrays,
        ints,
    )


def empty_network_record(n: int) -> NetworkRecord:
    """The record of an absent network (no nodes: its output is 0)."""
    z1, zi = np.zeros(1), np.zeros(1, dtype=np.int64)
    return _network_record(
        0,
        0,
        (np.zeros((1, 1)), z1, z1, np.zeros(n), np.zeros(n), z1, z1),
        0,
        0,
        (zi, np.zeros((1, 1), dtype=np.int64), zi),
    )


@njit(cache=True, inline="always")
def basis(net, X, S, F):
    """S(X) into S[:N] (eq. 7), X a pointer to the d inputs; F is scratch for the per-input factors."""
    N, d = net.nodes, net.dim
    isc = net.inv_scale
    if net.factored == 1:
        # one eta for all nodes: exp(-sum_j a_j) = prod_j exp(-a_j), with one factor per
        # distinct centre coordinate (8 exponentials for the paper's 2^4 grid, not 16)
        ie = net.inv_eta2[0]
        vals, inp = net.fac_values, net.fac_input
        for a in range(net.n_values):
            j = inp[a]
            diff = (X[j] - vals[a]) * isc[j]
            F[a] = math.exp(-diff * diff * ie)
        if net.grid == 1:
            # a full grid in lexicographic order: S is the outer product of the per-input
            # factors, built in place (2 + 4 + 8 + 16 products for 2^4)
            S[0] = 1.0
            size = 1
            base = 0
            counts = net.grid_counts
            for j in range(d):
                m = counts[j]
                for a in range(size - 1, -1, -1):
                    sa = S[a]
                    for c in range(m - 1, -1, -1):
                        S[a * m + c] = sa * F[base + c]
                size *= m
                base += m
        else:
            idx = net.fac_index
            for k in range(N):
                p = 1.0
                for j in range(d):
                    p *= F[idx[k * d + j]]
                S[k] = p
    else:
        c, ie = net.centres, net.inv_eta2
        for k in range(N):  # eq. (7)
            acc = 0.0
            for j in range(d):
                diff = (X[j] - c[k * d + j]) * isc[j]
                acc += diff * diff
            S[k] = math.exp(-acc * ie[k])


@njit(cache=True, inline="always")
def network(net, X, perjoint, e2, W, dW, S, F, out, n):
    """W_i^T S(X_i) per joint into out, and the update law (29)/(30) into dW, for n joints.

    W, dW: (N x n) row-major, column i is joint i's W_i. X: per joint, joint i's four inputs
    at 4 i; globally, all 4n inputs (one basis for every joint), the four n-blocks in turn.
    W_i' = -Gamma_i (S e2_i + sigma_i W_i). With input scales, X is divided by them in place first.
    """
    N = net.nodes
    if N == 0:
        for i in range(n):
            out[i] = 0.0
        return
    if net.scaled == 1:
        inv = net.inv_input
        for i in range(n):
            for j in range(4):
                X[4 * i + j if perjoint == 1 else j * n + i] *= inv[4 * i + j]
    gam, sig = net.gamma, net.sigma
    for i in range(n):
        if perjoint == 1 or i == 0:
            basis(net, shift(X, 4 * i) if perjoint == 1 else X, S, F)
        gi, si, ei = gam[i], sig[i], e2[i]
        acc = 0.0
        for k in range(N):
            wk = W[k * n + i]
            sk = S[k]
            acc += wk * sk
            dW[k * n + i] = -gi * (sk * ei + si * wk)  # eq. (29)-(30), (55)-(56)
        out[i] = acc


@njit(cache=True)
def _basis_rows(net, X):
    S = np.empty((X.shape[0], net.nodes))
    F = np.empty(max(net.n_values, 1))
    for a in range(X.shape[0]):
        basis(net, address(X[a]), address(S[a]), address(F))
    return S


@register
@dataclass(frozen=True)
class RBFNetwork:
    """Centres, widths and input scales of one Gaussian RBF network.

    Attributes:
        centres: (N, d) node centres mu_k.
        eta: Width eta (a number, or one per node); the exponent divides by eta^2.
        scale: Per-input scale s (a number or d numbers): S reads (X - mu) / s.
        input_scale: Per-joint scales r of the controllers' four signals, applied before the
            network: joint i's [q_i, q_i', alpha_i, alpha_i'] (or [tau_i, q_i, q_i', alpha_i] for
            the deadzone network) are divided by row i of r, so that a light joint and a heavy one
            each see their own range (a number, 4 numbers shared by the joints, or an (n, 4)
            table; the default 1 leaves X as it is). :meth:`basis` takes the scaled input.
    """

    centres: Any = ()
    eta: Any = 10.0
    scale: Any = 1.0
    input_scale: Any = 1.0

    def __post_init__(self) -> None:
        try:
            c = np.asarray(self.centres, dtype=float)
        except (TypeError, ValueError):
            raise ConfigurationError("RBF centres must be an (N, d) array of numbers (rows of equal length)") from None
        if c.ndim != 2 or c.shape[0] == 0:
            raise ConfigurationError(f"RBF centres must be an (N, d) array with N >= 1, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ConfigurationError("RBF centres must be finite numbers; found NaN or inf")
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
        r = np.asarray(self.input_scale, dtype=float)
        if r.ndim > 2 or (r.ndim >= 1 and r.shape[-1] != 4) or np.any(~np.isfinite(r)) or np.any(r <= 0):
            raise ConfigurationError(
                f"RBF input_scale must be > 0: a number, 4 numbers or an (n, 4) table, got {self.input_scale!r}"
            )
        for name in ("centres", "eta", "scale", "input_scale"):
            object.__setattr__(self, name, as_tuple(getattr(self, name)))

    # ------------------------------------------------------------ constructors
    @classmethod
    def paper(cls, dim: int = 4, *, half_width: float = 0.5, eta: float = 10.0) -> RBFNetwork:
        """The paper's 16 nodes: the 2^4 corners of [-0.5, 0.5]^4, eta^2 = 100."""
        return cls.grid(dim, 2, -half_width, half_width, eta=eta)

    @classmethod
    def grid(
        cls,
        dim: int,
        per_axis: int,
        low: Any,
        high: Any,
        *,
        eta: float = 10.0,
        scale: Any = 1.0,
        input_scale: Any = 1.0,
    ) -> RBFNetwork:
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
        return cls(centres=np.array(list(itertools.product(*axes))), eta=eta, scale=scale, input_scale=input_scale)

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
        """S(X) for X of shape (d,) -> (N,), or (m, d) -> (m, N) (the simulator's kernel)."""
        x = np.asarray(X, dtype=float)
        if x.shape[-1] != self.dim:
            raise ConfigurationError(f"RBF input must have {self.dim} entries, got shape {x.shape}")
        S = _basis_rows(self.record(1, 1.0, 0.0, input_scale=False), c_array(x.reshape(-1, self.dim)))
        return S[0] if x.ndim == 1 else S.reshape(x.shape[:-1] + (self.nodes,))

    def record(
        self, n: int, gamma: Any, sigma: Any, *, name: str = "network", input_scale: bool = True
    ) -> NetworkRecord:
        """The kernels' record with Gamma_i and sigma_i of the update law, for n joints (without
        the per-joint input scales when ``input_scale`` is False)."""
        c, eta2, sc = self.arrays()
        g = per_joint(f"{name} gamma", gamma, n, positive=True)
        sg = per_joint(f"{name} sigma", sigma, n, nonneg=True)
        fac = _factorisation(c, eta2)
        N, d = c.shape
        if fac is None:
            values, inputs, index, counts, grid = np.zeros(0), np.zeros(1), np.zeros((1, d)), np.zeros(1), 0
        else:
            values, inputs, index = fac
            grid = 1 if index.ndim == 1 else 0
            counts = index[1:] if grid else np.zeros(1)
            index = np.zeros((1, d)) if grid else index
        r = np.asarray(self.input_scale if input_scale else 1.0, dtype=float)
        if r.ndim == 2 and r.shape[0] != n:
            raise ConfigurationError(f"{name} input_scale has {r.shape[0]} rows, one per joint: expected {n}")
        scaled = 0 if np.all(r == 1.0) else 1
        inv_in = c_array(1.0 / np.broadcast_to(r, (n, 4)))
        arrays = (c_array(c), c_array(1.0 / eta2), c_array(1.0 / sc), c_array(g), c_array(sg), c_array(values), inv_in)
        ints = (c_int_array(inputs), c_int_array(index), c_int_array(counts))
        return _network_record(N, d, arrays, 0 if fac is None else 1, grid, ints, scaled)


def _factorisation(c: np.ndarray, eta2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Per-input factors of a basis whose nodes share one width, when that saves exponentials.

    Returns (values, input index of each value, node x input index into the values), or None
    when the widths differ or the distinct centre coordinates are not fewer than the nodes.
    For a full grid in product order the last item is ``[-1, count per input]`` instead.
    """
    if not np.all(eta2 == eta2[0]):
        return None
    values: list[float] = []
    dims: list[int] = []
    idx = np.empty(c.shape, dtype=float)
    for j in range(c.shape[1]):
        uniq, inv = np.unique(c[:, j], return_inverse=True)
        idx[:, j] = len(values) + inv
        values.extend(uniq.tolist())
        dims.extend([j] * len(uniq))
    if len(values) >= c.shape[0]:
        return None
    counts = [int(np.sum(np.asarray(dims) == j)) for j in range(c.shape[1])]
    axes = [np.unique(c[:, j]) for j in range(c.shape[1])]
    if np.array_equal(c, np.array(list(itertools.product(*axes)))):
        # a full grid in product order: the kernel builds S by outer products ([-1, counts])
        return np.array(values), np.array(dims, dtype=float), np.array([-1.0, *counts])
    return np.array(values), np.array(dims, dtype=float), idx
