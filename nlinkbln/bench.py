"""Benchmark of the simulator: microseconds per RK4 step, median of repeats.

Used by ``nlinkbln bench``. Timings are figures to read, never asserted by tests.
"""

from __future__ import annotations

import statistics
from typing import Any

__all__ = ["BENCH_CASES", "run_bench"]

PANDA_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")

#: (robot, locked joints, controller kind)
BENCH_CASES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("paper-2dof", (), "model-based"),
    ("paper-2dof", (), "state-feedback"),
    ("paper-2dof", (), "output-feedback"),
    ("ur5", (), "state-feedback"),
    ("panda", PANDA_FINGERS, "state-feedback"),
)


def run_bench(
    *,
    repeats: int = 5,
    steps: int = 20000,
    dt: float = 1e-4,
    cases: tuple[tuple[str, tuple[str, ...], str], ...] = BENCH_CASES,
) -> list[dict[str, Any]]:
    """Time each case: ``steps`` RK4 steps, ``repeats`` times, after one warm-up run.

    Returns:
        One dict per case: ``robot``, ``controller``, ``n``, ``us_per_step`` (median),
        ``us_per_step_min``, ``realtime_factor`` (simulated / wall seconds at the median).
    """
    from .experiment import Experiment
    from .simulate import simulate

    rows = []
    for spec, locked, kind in cases:
        exp = Experiment.for_robot(spec, locked_joints=locked, controller=kind)
        robot = exp.load_robot()
        plant, ctrl, ref = exp.build(robot)
        simulate(plant, ctrl, ref, duration=200 * dt, dt=dt)  # warm-up (compiled kernels load)
        times = []
        for _ in range(repeats):
            r = simulate(plant, ctrl, ref, duration=steps * dt, dt=dt, record_every=max(1, int(round(1e-3 / dt))))
            times.append(1e6 * r.wall_seconds / max(r.steps, 1))
        med = statistics.median(times)
        rows.append(
            {
                "robot": spec,
                "controller": kind,
                "n": robot.n,
                "us_per_step": round(med, 3),
                "us_per_step_min": round(min(times), 3),
                "realtime_factor": round(dt / (med * 1e-6), 2),
                "status": r.status,
            }
        )
    return rows
