"""A run's cost, estimated before it starts from the stiffest linear part of its closed loop.

An explicit integrator's step is bounded by its stability limit over the fastest decaying mode
(:data:`DOPRI5_STABILITY` over the rate, for Dormand-Prince). On robots whose
URDF damping d_i sits on a light link (a finger, a wrist), the velocity mode M q'' = -(D + K2 + C) q'
decays at lambda_max(M^-1 (D + K2 + C)), up to 10^6 1/s (Allegro's fingertips), and would set an
explicit step whatever the tolerances: 10^5-10^6 steps per simulated second. A run whose damping
alone is that fast (:func:`stiff_damping`: lambda_max(M^-1 D) over :data:`STIFF_DAMPING_RATE`) takes
the additive pair instead (:data:`nlinkbln._integrate.INTEG_ARK`: the velocity equation implicit),
whose step that mode no longer bounds. :func:`run_cost` estimates the steps and the wall time of
the integrator the run takes; :func:`warn_slow_run` says so in one line when the estimate is over a
minute.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

__all__ = ["RunCost", "RunCostWarning", "run_cost", "stiff_damping", "velocity_rate", "warn_slow_run"]

#: Dormand-Prince 5(4)'s and classic RK4's stability limits on the negative real axis (|h lambda|).
DOPRI5_STABILITY = 3.3
RK4_STABILITY = 2.78
#: Over this estimated wall time [s] a run says so before it starts.
SLOW_RUN_SECONDS = 60.0
#: The per-stage cost model [us]: STAGE_US0 + STAGE_US2 n^2 (the compiled shim's stage on this
#: package's laws: about 1.5 us for the paper arm, 7 us for a 16-joint hand); Dormand-Prince
#: evaluates 6 stages per accepted step, and about 10 % of its steps are rejected.
STAGE_US0, STAGE_US2 = 1.0, 0.025
DP_STAGES, REJECTED_SHARE = 6, 1.1
#: The Python stage (no shim, or a law of the user's) is about this much slower.
PYTHON_FACTOR = 5.0
#: Over this decay rate [1/s] of the URDF damping's fastest mode, lambda_max(M^-1 D) at the start,
#: an adaptive run takes the additive pair (3000 explicit steps per simulated second for that mode
#: alone; a step of the pair costs about ARK_STAGES + n stages: 5 implicit stages of about 2
#: evaluations, the new state, and the Jacobian's n differences).
STIFF_DAMPING_RATE = 1e4
ARK_STAGES = 12


class RunCostWarning(UserWarning):
    """A run is estimated to take over a minute (see :func:`warn_slow_run`)."""


class RunCost:
    """What :func:`run_cost` estimates: ``rate`` [1/s], the joint ``joint`` that dominates it,
    ``steps`` for the run, and ``seconds`` of wall time."""

    def __init__(self, rate: float, joint: str, steps: float, seconds: float) -> None:
        self.rate, self.joint, self.steps, self.seconds = rate, joint, steps, seconds

    def __repr__(self) -> str:
        return (
            f"RunCost(rate={self.rate:.3g}, joint={self.joint!r}, steps={self.steps:.3g}, seconds={self.seconds:.3g})"
        )


def _matrix(v: Any, n: int) -> np.ndarray:
    """A gain given as a number, a diagonal or an n x n matrix, as an n x n matrix (zeros if None)."""
    if v is None:
        return np.zeros((n, n))
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(n)
    if a.ndim == 1 and a.size == n:
        return np.diag(a)
    if a.shape == (n, n):
        return 0.5 * (a + a.T)
    return np.zeros((n, n))


def velocity_rate(M: np.ndarray, damping: np.ndarray, controller: Any) -> tuple[float, int]:
    """(rate [1/s], joint index): lambda_max(M^-1 (D + K2 + C)), the decay rate of the closed loop's
    fastest velocity mode (D the plant's viscous damping, K2 and C = diag(c) the law's gains on
    e2 = q' - alpha, or a PD law's kd), and the joint with the largest share of its eigenvector."""
    n = M.shape[0]
    gain = np.diag(np.asarray(damping, dtype=float))
    for name in ("K2", "kd"):
        gain = gain + _matrix(getattr(controller, name, None), n)
    gain = gain + _matrix(getattr(controller, "e2_gain", None), n)
    if not np.all(np.isfinite(gain)) or not np.any(gain):
        return 0.0, 0
    try:  # M^-1 S with S symmetric PSD: real, non-negative eigenvalues
        w, v = np.linalg.eig(np.linalg.solve(M, gain))
    except np.linalg.LinAlgError:
        return 0.0, 0
    k = int(np.argmax(w.real))
    return float(w.real[k]), int(np.argmax(np.abs(v[:, k])))


def _damping(plant: Any) -> np.ndarray:
    """The plant's viscous damping d (n,), zeros when it has none."""
    n = plant.true_robot.n
    return plant.damping_vector if getattr(plant, "damping", True) is not False else np.zeros(n)


def stiff_damping(plant: Any, q0: np.ndarray) -> bool:
    """Whether the plant's URDF damping has a mode faster than :data:`STIFF_DAMPING_RATE`,
    lambda_max(M(q0)^-1 D): the adaptive run then takes the additive pair (the velocity implicit)."""
    d = _damping(plant)
    if not np.any(d > 0):
        return False
    M = plant.true_robot.mass_matrix(np.asarray(q0, dtype=float))
    rate, _ = velocity_rate(M, d, None)
    return rate > STIFF_DAMPING_RATE


def run_cost(plant: Any, controller: Any, q0: np.ndarray, duration: float, *, native: bool = True) -> RunCost:
    """The adaptive integrator's cost of a run, estimated at the start state: its steps are at least
    ``duration`` rate / 3.3 (the explicit part's stability limit on the real axis, ``rate`` from
    :func:`velocity_rate` and the controller's own fastest mode, plus rejections), each at the cost
    model's microseconds (:data:`STAGE_US0`, :data:`STAGE_US2`) times its stages. A run with
    :func:`stiff_damping` takes the additive pair: its velocity is implicit, so the damping's mode
    no longer counts (the gains' K2 + C still do), and a step costs ARK_STAGES + n stages."""

    robot = plant.true_robot
    n = robot.n
    M = robot.mass_matrix(np.asarray(q0, dtype=float))
    damping = _damping(plant)
    implicit = stiff_damping(plant, q0)
    rate, j = velocity_rate(M, np.zeros(n) if implicit else damping, controller)
    own, _ = controller.fastest_mode()
    rate = max(rate, float(own))
    steps = REJECTED_SHARE * duration * rate / DOPRI5_STABILITY
    stages = ARK_STAGES + n if implicit else DP_STAGES
    us = stages * (STAGE_US0 + STAGE_US2 * n * n) * (1.0 if native else PYTHON_FACTOR)
    return RunCost(rate, robot.joint_names[j], steps, steps * us * 1e-6)


def warn_slow_run(plant: Any, controller: Any, q0: np.ndarray, duration: float, *, native: bool = True) -> RunCost:
    """Warn (:class:`RunCostWarning`, one line) when :func:`run_cost` is over :data:`SLOW_RUN_SECONDS`:
    the estimate, the mode that sets the step and what shortens the run. Returns the estimate."""
    cost = run_cost(plant, controller, q0, duration, native=native)
    if cost.seconds > SLOW_RUN_SECONDS and math.isfinite(cost.seconds):
        warnings.warn(
            f"this run is estimated to take {_duration(cost.seconds)} ({cost.steps:.2g} steps): a velocity mode "
            f"decaying at {cost.rate:.3g} 1/s (joint {cost.joint!r}: its damping or gains over a light inertia) "
            f"sets the step; lock that joint (--lock {cost.joint}), drop the URDF damping (damping = false), or "
            "shorten the duration",
            RunCostWarning,
            stacklevel=3,
        )
    return cost


def _duration(seconds: float) -> str:
    """Seconds as '95 s', '12 min' or '3.1 h'."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.2g} h"
