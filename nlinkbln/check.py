"""The conformance check: every controller on every robot, a few seconds each, one table.

``nlinkbln check [SPEC ...]`` and :func:`check`. A run passes when it completes, keeps
max |e1_i| <= 0.5 b_i on every joint, and commands no joint beyond its effort limit for more
than 1 % of the samples (:data:`SATURATED_SHARE`: with saturation on, the received torque is
clipped at the limit, so the criterion is the share of samples it sat there), with nothing but
the robot and the controller chosen (the defaults of
:func:`~nlinkbln.experiment.Experiment.for_robot`). With ``joint_limits`` (the URDF's ranges as
the constraint) it also keeps q strictly inside every range and e1 within 0.5 of its moving bound
(e1 / k_b, -e1 / k_a), and the tracking criterion stays the generic bound's: max |e1_i| <= 0.5 b_i.
With ``velocity_limits`` (``--velocity-limits``: the velocity barrier of each law, pd left out) it
also keeps max |q'_i| < v_max,i on every joint with a URDF velocity limit.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._io import pool_results
from .controllers import resolve_controller
from .exceptions import ConfigurationError, NlinkblnError

__all__ = ["ARMS", "CheckRow", "CheckTable", "check", "format_table"]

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
#: The largest share of samples a joint may spend commanded at or beyond its effort limit (the
#: torque it receives clipped there) in a passing run.
SATURATED_SHARE = 0.01


@dataclass(frozen=True)
class CheckRow:
    """One robot under one controller.

    Attributes:
        robot, controller: What ran.
        n: Joints.
        status: The run's status, or ``"error"`` when it could not start (``message`` says why).
        max_e1_over_b: max over joints and time of |e1_i| / b_i, b the generic design's bound (also
            in the joint-limits mode, where it is the tracking criterion).
        (Each is None for a run that could not start.)
        max_dtau_over_limit: max over the joints with an effort limit and over time of |received
            torque_i| / effort_i (None when no joint has a limit: the table prints n/a, the JSON null);
            with saturation on it cannot pass 1, the clip: :attr:`saturated_fraction` is the criterion.
        saturated_fraction: The largest share of samples a joint was commanded at or beyond its effort
            limit (where the received torque sat at the limit); a pass needs at most
            :data:`SATURATED_SHARE`.
        wall_seconds: Wall time of the run.
        message: The run's message ("" when it completed).
        limit_margin: With ``joint_limits``: the least distance of q to a limit of its joint's range over
            the run [rad or m] (negative: crossed; None otherwise).
        max_e1_over_k: With ``joint_limits``: max over joints and time of e1 over its moving bound
            (e1 / k_b, -e1 / k_a; None otherwise).
        max_dq_over_v_max: With ``velocity_limits``: max over the joints with a velocity limit and over
            time of |q'_i| / v_max,i (the plant's q'; None otherwise or when no joint has a limit).
    """

    robot: str
    controller: str
    n: int
    status: str
    max_e1_over_b: float | None
    max_dtau_over_limit: float | None
    saturated_fraction: float | None
    wall_seconds: float
    message: str = ""
    limit_margin: float | None = None
    max_e1_over_k: float | None = None
    max_dq_over_v_max: float | None = None

    @property
    def passed(self) -> bool:
        """Completed, inside 0.5 b on every joint (and, in the joint-limits mode, within 0.5 of the
        moving bound with q strictly inside every range; in the velocity-limits mode with every
        |q'_i| < v_max,i), within every effort limit, and commanded at or beyond a limit in at most
        :data:`SATURATED_SHARE` of the samples."""
        within = self.max_dtau_over_limit is None or self.max_dtau_over_limit <= 1.0 + 1e-9
        within = within and (self.saturated_fraction or 0.0) <= SATURATED_SHARE
        inside = self.limit_margin is None or self.limit_margin > 0
        moving = self.max_e1_over_k is None or self.max_e1_over_k <= E1_SHARE
        slow = self.max_dq_over_v_max is None or self.max_dq_over_v_max < 1.0
        return (
            self.status == "completed" and self.max_e1_over_b is not None and self.max_e1_over_b <= E1_SHARE
            and within and inside and moving and slow
        )  # fmt: skip


class CheckTable(list):
    """The rows :func:`check` returns (a list of :class:`CheckRow`), printed as ``nlinkbln check``'s
    table, drawn as an HTML table in a notebook, and as a pandas DataFrame with :meth:`to_pandas`."""

    def __str__(self) -> str:
        return format_table(self)

    def __repr__(self) -> str:
        return format_table(self)

    def _repr_html_(self) -> str:
        """The table as HTML (every name and message escaped)."""
        from ._display import check_table_html

        return check_table_html(self)

    @property
    def passed(self) -> bool:
        """Whether every row passed."""
        return all(r.passed for r in self)

    def to_pandas(self) -> Any:
        """One DataFrame row per run: every field of :class:`CheckRow` and ``passed``.

        Raises:
            ImportError: pandas is not installed (nlinkbln does not require it).
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("CheckTable.to_pandas needs pandas, which is not installed; pip install pandas") from None
        return pd.DataFrame([{**dataclasses.asdict(r), "passed": r.passed} for r in self])


def configured(
    config: dict,
    robot: str,
    lock: Sequence[str] = (),
    unlock: Sequence[str] = (),
    chain: str = "",
    package_dirs: Sequence[str] = (),
    xacro_args: Sequence[str] = (),
) -> Any:
    """The experiment ``check --config`` runs on ``robot``: ``config`` (a plain dict) with the files'
    settings, on ``robot`` when that is not the config's (its design re-derived), ``lock`` and
    ``unlock`` applied to its locks, then ``chain``; every setting the config gave kept.

    Raises:
        NlinkblnError: A setting cannot apply to ``robot`` (one line).
    """
    from .experiment import Experiment

    exp = Experiment.from_plain(config)
    files = {k: tuple(v) for k, v in (("package_dirs", package_dirs), ("xacro_args", xacro_args)) if v}
    if files:  # before the robot: they choose its files
        exp = exp.with_settings(files)
    if robot != exp.robot:  # the chain names the checked robot's links
        exp, _ = exp.with_robot(robot, chain=chain or None)
        chain = ""
    exp = exp.with_lock_flags(tuple(lock), tuple(unlock))
    return exp.with_chain(chain) if chain else exp


def check_one(
    robot: str,
    controller: str,
    duration: float = 3.0,
    *,
    lock: Sequence[str] = (),
    unlock: Sequence[str] = (),
    config: dict | None = None,
    joint_limits: bool = False,
    chain: str = "",
    package_dirs: Sequence[str] = (),
    xacro_args: Sequence[str] = (),
    velocity_limits: bool = False,
) -> CheckRow:
    """Run one robot under one controller with its defaults; never raises for the robot's sake.

    ``joint_limits``: with the URDF's ranges as the constraint (``--bound joint-limits``);
    ``velocity_limits``: with the law's velocity barrier (``--velocity-limits``).

    ``lock``, ``unlock``, ``chain``, ``package_dirs`` and ``xacro_args`` are as ``simulate
    --lock/--unlock/--chain/--package-dir/--xacro-arg``; ``config`` (an experiment as a plain
    dict) is the base instead of the defaults: on ``robot`` when that is not the config's
    (:meth:`~nlinkbln.experiment.Experiment.with_robot`), with the design for ``controller``.
    """
    from .experiment import Experiment

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if config is not None:
                exp = configured(config, robot, lock, unlock, chain, package_dirs, xacro_args)
                exp = exp.with_controller_kind(controller)
            else:
                exp = Experiment.for_robot(
                    robot, controller=controller, also_locked=tuple(lock), unlocked=tuple(unlock), chain=chain,
                    package_dirs=tuple(package_dirs), xacro_args=tuple(xacro_args),
                )  # fmt: skip
            exp = dataclasses.replace(exp, duration=duration)
            if joint_limits:
                exp = exp.with_joint_limits()
            if velocity_limits:
                exp = exp.with_velocity_limits()
            r = exp.run()
    except NlinkblnError as exc:
        return CheckRow(robot, controller, 0, "error", None, None, None, time.perf_counter() - t0, str(exc))
    lim = r.effort_limits()
    limited = np.isfinite(lim) & (lim > 0)
    over = np.abs(r.dtau[:, limited]).max(axis=0) / lim[limited] if r.t.size and limited.any() else None
    # the command against the limit: with saturation on the received torque sits at the limit
    # exactly when the command reached it (it cannot pass it), so the share of samples there is the criterion
    at_limit = np.abs(r.dtau[:, limited]) >= lim[limited] * (1 - 1e-9) if r.t.size and limited.any() else None
    return CheckRow(
        robot=robot,
        controller=controller,
        n=r.n,
        status=r.status,
        max_e1_over_b=float((np.abs(r.e1) / r.bound).max()) if r.t.size else None,
        max_dtau_over_limit=None if over is None else float(np.max(over)),
        saturated_fraction=0.0 if at_limit is None else float(at_limit.mean(axis=0).max()),
        wall_seconds=time.perf_counter() - t0,
        message=r.message,
        limit_margin=_limit_margin(r) if joint_limits else None,
        max_e1_over_k=float(r.bound_ratio().max()) if joint_limits and r.t.size else None,
        max_dq_over_v_max=_speed_ratio(r) if velocity_limits else None,
    )


def _speed_ratio(r: Any) -> float | None:
    """max over time and the joints with a velocity limit of |q'_i| / v_max,i (None: no limit or no sample)."""
    vmax = r.velocity_limits()
    if vmax is None or not r.t.size or not np.isfinite(vmax).any():
        return None
    lim = np.isfinite(vmax)
    return float((np.abs(r.dq[:, lim]) / vmax[lim]).max())


def _limit_margin(r: Any) -> float | None:
    """min over time and the limited joints of the distance of q to its range's limits (None: no limit)."""
    limits = r.joint_limits()
    if limits is None or not r.t.size:
        return None
    lo, hi = limits
    gap = np.minimum(r.q - lo, hi - r.q)
    gap = gap[:, np.isfinite(gap).all(axis=0)]
    return float(gap.min()) if gap.size else None


def _work(args: tuple[str, str, float, dict[str, Any]]) -> CheckRow:
    robot, controller, duration, kw = args
    return check_one(robot, controller, duration, **kw)


def check(
    robots: Sequence[str] = ARMS,
    *,
    controllers: Sequence[str] = ("model-based", "state-feedback", "output-feedback", "pd"),
    duration: float = 3.0,
    jobs: int | None = None,
    progress: Callable[[CheckRow], None] | None = None,
    lock: Sequence[str] = (),
    unlock: Sequence[str] = (),
    config: dict | None = None,
    joint_limits: bool = False,
    chain: str = "",
    package_dirs: Sequence[str] = (),
    xacro_args: Sequence[str] = (),
    velocity_limits: bool = False,
) -> CheckTable:
    """Run every controller on every robot in ``jobs`` processes (default: all cores).

    Args:
        robots: Robot specs (names or URDF paths).
        controllers: Controller kinds (default: all four).
        duration: Simulated seconds per run.
        jobs: Worker processes.
        progress: Called with each row as it finishes.
        lock, unlock, config, joint_limits, chain, package_dirs, xacro_args, velocity_limits: As for
            :func:`check_one`.

    Returns:
        The rows, in the order robots x controllers, as a :class:`CheckTable` (a list).
    """
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ConfigurationError(f"duration must be a number > 0, got {duration!r}")
    for c in controllers:  # a name of the registry or module:Class, refused in one line before anything runs
        resolve_controller(c)
    kw = {
        "lock": tuple(lock),
        "unlock": tuple(unlock),
        "config": config,
        "joint_limits": bool(joint_limits),
        "chain": chain,
        "package_dirs": tuple(package_dirs),
        "xacro_args": tuple(xacro_args),
        "velocity_limits": bool(velocity_limits),
    }
    tasks = [(r, c, float(duration), kw) for r in robots for c in controllers]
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
        for row in pool_results(ctx, jobs, _work, tasks, ordered=False):
            rows[(row.robot, row.controller)] = row
            if progress:
                progress(row)
    return CheckTable(rows[(r, c)] for r, c, _, _ in tasks)


def format_table(rows: Sequence[CheckRow]) -> str:
    """The table ``nlinkbln check`` prints, with a pass count at the end."""
    w = max([len("robot"), *(len(r.robot) for r in rows)]) + 2
    wc = max([15, *(len(r.controller) for r in rows)]) + 2
    limits = any(r.limit_margin is not None for r in rows)
    speeds = any(r.max_dq_over_v_max is not None for r in rows)
    extra = (f"{'e1/k':>8}{'to limit':>10}" if limits else "") + (f"{'|dq|/vmax':>10}" if speeds else "")
    lines = [
        f"{'robot':<{w}}{'controller':<{wc}}{'n':>3}  {'status':<20}{'|e1|/b':>8}{'|tau|/lim':>10}{'sat':>7}{extra}"
        f"{'wall s':>8}  pass"
    ]
    for r in rows:
        e1, lim, sat = (
            "n/a" if v is None else f"{v:.{d}f}"
            for v, d in ((r.max_e1_over_b, 3), (r.max_dtau_over_limit, 2), (r.saturated_fraction, 2))
        )
        margin = ("n/a" if r.limit_margin is None else f"{r.limit_margin:.4f}") if limits else ""
        ek = "n/a" if r.max_e1_over_k is None else f"{r.max_e1_over_k:.3f}"
        lines.append(
            f"{r.robot:<{w}}{r.controller:<{wc}}{r.n:>3}  {r.status:<20}{e1:>8}{lim:>10}{sat:>7}"
            + (f"{ek:>8}{margin:>10}" if limits else "")
            + (f"{'n/a' if r.max_dq_over_v_max is None else f'{r.max_dq_over_v_max:.3f}':>10}" if speeds else "")
            + f"{r.wall_seconds:>8.1f}  {'yes' if r.passed else 'NO'}"
        )
    failed = [r for r in rows if not r.passed]
    torque = (
        f"torque commanded at its limit in at most {SATURATED_SHARE:.0%} of the samples (sat <= {SATURATED_SHARE:g})"
    )
    what = (
        "completed, max |e1| <= 0.5 b, q inside every joint range, e1 within 0.5 of its moving bound k, " + torque
        if limits
        else "completed, max |e1| <= 0.5 b, " + torque
    )
    if speeds:
        what = what.replace(", torque", ", |q'| < v_max on every joint, torque")
    lines.append(f"{len(rows) - len(failed)} of {len(rows)} pass ({what})")
    for r in failed:
        if r.message:
            lines.append(f"  {r.robot} / {r.controller}: {r.message}")
    return "\n".join(lines)
