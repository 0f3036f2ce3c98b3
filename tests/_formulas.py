"""The paper's formulas written out with numpy, for the tests to compare the kernels with."""

from __future__ import annotations

import math

import numpy as np

B_R, B_L = 2.5, -4.5


def deadzone_paper(tau: np.ndarray, br: float = B_R, bl: float = B_L) -> np.ndarray:
    """Eq. (2) with (85)-(86)."""
    tau = np.asarray(tau, dtype=float)
    return np.where(tau >= br, 2 * (tau - br) * (np.sin(tau) + 1), np.where(tau <= bl, (tau - bl) ** 3, 0.0))


def disturbance_paper(t: float) -> float:
    """1.5 (1 - exp(-0.28 t)) sin(0.5 pi t), the same on every joint."""
    return 1.5 * (1 - math.exp(-0.28 * t)) * math.sin(0.5 * math.pi * t)


def basis(x: np.ndarray, centres: np.ndarray, eta2: float = 100.0) -> np.ndarray:
    """Eq. (7): exp(-|x - mu_k|^2 / eta^2) for every node."""
    return np.exp(-np.sum((np.asarray(x, dtype=float) - centres) ** 2, axis=1) / eta2)


def observer2(pi: np.ndarray, x1: np.ndarray, eps: float, lam1: float) -> np.ndarray:
    """(46)-(47) as corrected: eps pi1' = pi2, eps pi2' = -lam1 pi2 - pi1 + x1; pi (n, 2)."""
    return np.column_stack([pi[:, 1] / eps, (-lam1 * pi[:, 1] - pi[:, 0] + x1) / eps])
