"""Packs a plant, a controller and a reference into the flat arrays the kernels read."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _kernels as K


class Program:
    """Accumulates float parameters (``fp``) and int slots (``ix``), then lays out ``w``."""

    def __init__(self, n: int, nq: int, nz: int) -> None:
        self.n, self.nq, self.nz = n, nq, nz
        self.ix = np.zeros(K.IX_SIZE + 2 * n, dtype=np.int64)
        self.ix[K.I_N], self.ix[K.I_NQ], self.ix[K.I_NZ] = n, nq, nz
        self._fp: list[np.ndarray] = []
        self._len = 0
        self.filled: set[int] = set()

    def put(self, slot: int, values: Any) -> None:
        """Append values to fp and store their offset in ix[slot]."""
        a = np.ascontiguousarray(values, dtype=float).ravel()
        self.ix[slot] = self._len
        self.filled.add(slot)
        self._fp.append(a)
        self._len += a.size

    def finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(w, ix, fp) with the workspace laid out."""
        n, ny = self.n, 2 * self.n + self.nz
        fp = np.concatenate(self._fp + [np.zeros(1)])
        sizes = [
            (K.W_Y0, ny),
            (K.W_YS, ny),
            (K.W_K, 7 * ny),  # slopes: 4 for RK4, 7 for Dormand-Prince
            (K.W_QP, self.nq),
            (K.W_U, n),
            (K.W_TAUH, n),
            (K.W_AUX, K.N_AUX * n),
            (K.W_REF, 3 * n),
            (K.W_S, max(self.ix[K.I_N1] + self.ix[K.I_U1], self.ix[K.I_N2] + self.ix[K.I_U2], 1)),
            (K.W_X, 4 * n),
            (K.W_T, K.N_T * n),
        ]
        off = 0
        for slot, size in sizes:
            self.ix[slot] = off
            off += size
        return np.zeros(off), self.ix, fp
