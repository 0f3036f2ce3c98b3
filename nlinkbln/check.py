"""The conformance check: every controller on every robot, a few seconds each, one table.

``nlinkbln check [SPEC ...]`` and :func:`check`. A run passes when it completes, keeps
max |e1_i| <= 0.5 b_i on every joint and every joint's received torque within its effort
limit, with nothing but the robot and the controller chosen (the defaults of
:func:`~nlinkbln.experiment.Experiment.for_robot`).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .controllers import CONTROLLERS
from .exceptions import ConfigurationError, NlinkblnError

__all__ = ["ARMS", "CheckRow", "check", "format_table"]

#: Every fixed-base example-robot-data arm (``nlinkbln check --all``), and the paper's arm.
ARMS = (
    "paper-2dof",
    "ur3",
    "ur3_gripper",
    "ur3_limited",
    "ur5",
    "ur5_gripper",
    "ur5_limited",
    "ur10",
    "ur10_limited",
    "panda",
    "panda_collision",
    "z1",
    "kinova",
    "xarm7",
    "talos_arm",
    "bravo7_gripper",
    "bravo7_no_ee",
    "asr_twodof",
    "double_pendulum",
    "double_pendulum_continuous",
    "double_pendulum_simple",
    "finger_edu",
)
#: The pass criterion's share of the bound.
E1_SHARE = 0.5


@dataclass(frozen=True)
class CheckRow:
    """One robot under one controller.

    Attributes:
        robot, controller: What ran.
        n: Joints.
        status: The run's status, or ``"error"`` when it could not start (``message`` says why).
        max_e1_over_b: max over joints and time of |e1_i| / b_i.
        max_dtau_over_limit: max over joints and time of |received torque_i| / effort_i (0
            without limits).
        saturated_fraction: The largest share of samples a joint spent at its limit.
        wall_seconds: Wall time of the run.
        message: The run's message ("" when it completed).
    """

    robot: str
    controller: str
    n: int
    status: str
    max_e1_over_b: float
    max_dtau_over_limit: float
    saturated_fraction: float
    wall_seconds: float
    message: str = ""

    @property
    def passed(self) -> bool:
        """Completed, inside 0.5 b on every joint, within every effort limit."""
        return self.status == "completed" and self.max_e1_over_b <= E1_SHARE and self.max_dtau_over_limit <= 1.0 + 1e-9


def check_one(robot: str, controller: str, duration: float = 3.0) -> CheckRow:
    """Run one robot under one controller with its defaults; never raises for the robot's sake."""
    from .experiment import Experiment

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exp = Experiment.for_robot(robot, controller=controller)
            exp = dataclasses.replace(exp, duration=duration)
            r = exp.run()
    except NlinkblnError as exc:
        return CheckRow(robot, controller, 0, "error", np.nan, np.nan, np.nan, time.perf_counter() - t0, str(exc))
    lim = r.effort_limits()
    with np.errstate(divide="ignore", invalid="ignore"):
        over = np.where(np.isfinite(lim), np.abs(r.dtau).max(axis=0) / lim, 0.0) if r.t.size else np.zeros(r.n)
    return CheckRow(
        robot=robot,
        controller=controller,
        n=r.n,
        status=r.status,
        max_e1_over_b=float((r.max_abs_e1() / r.bound).max()),
        max_dtau_over_limit=float(np.max(over)),
        saturated_fraction=float(np.max(r.saturated_fraction())),
        wall_seconds=time.perf_counter() - t0,
        message=r.message,
    )


def _work(args: tuple[str, str, float]) -> CheckRow:
    return check_one(*args)


def check(
    robots: Sequence[str] = ARMS,
    *,
    controllers: Sequence[str] = tuple(CONTROLLERS),
    duration: float = 3.0,
    jobs: int | None = None,
    progress: Callable[[CheckRow], None] | None = None,
) -> list[CheckRow]:
    """Run every controller on every robot in ``jobs`` processes (default: all cores).

    Args:
        robots: Robot specs (names or URDF paths).
        controllers: Controller kinds (default: all four).
        duration: Simulated seconds per run.
        jobs: Worker processes.
        progress: Called with each row as it finishes.

    Returns:
        The rows, in the order robots x controllers.
    """
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ConfigurationError(f"duration must be a number > 0, got {duration!r}")
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise ConfigurationError(f"unknown controller {unknown[0]!r}; expected one of {', '.join(CONTROLLERS)}")
    tasks = [(r, c, float(duration)) for r in robots for c in controllers]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    rows: dict[tuple[str, str], CheckRow] = {}
    if jobs == 1:
        for t in tasks:
            row = _work(t)
            rows[(row.robot, row.controller)] = row
            if progress:
                progress(row)
    else:
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with ctx.Pool(jobs) as pool:
            for row in pool.imap_unordered(_work, tasks):
                rows[(row.robot, row.controller)] = row
                if progress:
                    progress(row)
    return [rows[(r, c)] for r, c, _ in tasks]


def format_table(rows: Sequence[CheckRow]) -> str:
    """The table ``nlinkbln check`` prints, with a pass count at the end."""
    w = max([len("robot"), *(len(r.robot) for r in rows)]) + 2
    lines = [
        f"{'robot':<{w}}{'controller':<17}{'n':>3}  {'status':<20}{'|e1|/b':>8}{'|tau|/lim':>10}{'sat':>7}{'wall s':>8}  pass"
    ]
    for r in rows:
        lines.append(
            f"{r.robot:<{w}}{r.controller:<17}{r.n:>3}  {r.status:<20}{r.max_e1_over_b:>8.3f}{r.max_dtau_over_limit:>10.2f}"
            f"{r.saturated_fraction:>7.2f}{r.wall_seconds:>8.1f}  {'yes' if r.passed else 'NO'}"
        )
    failed = [r for r in rows if not r.passed]
    lines.append(f"{len(rows) - len(failed)} of {len(rows)} pass (completed, max |e1| <= 0.5 b, torque within limits)")
    for r in failed:
        if r.message:
            lines.append(f"  {r.robot} / {r.controller}: {r.message}")
    return "\n".join(lines)
