"""The reproduction's cases: the paper's settings (Section IV, :data:`CHOICES`), the 15 runs and
their cached, parallel execution."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._io import pool_worker_start
from .._serial import to_plain
from ..barriers import LogBarrier, Quadratic
from ..controllers import ModelBased, OutputFeedback, StateFeedback
from ..controllers.base import Controller
from ..deadzone import NonlinearDeadzone
from ..disturbance import Disturbance
from ..exceptions import ConfigurationError, NlinkblnError
from ..plant import Plant
from ..result import SimulationResult, source_hash
from ..robot import load_robot
from ..trajectory import Sinusoid

BOUND = 0.005
GAINS = (5.0, 50.0)
KINDS = ("model-based", "state-feedback", "output-feedback")
DURATION = 20.0
#: The reproduction integrates with fixed-step RK4 at DT: converged (a run at DT / 10 moves
#: every case's max |e1| by less than 1 % of b; see REPORT.md) and the reference of the claims.
#: 2.5e-4 s since the output-feedback observer is computed exactly at each stage (its poles near
#: -7500 1/s held explicit RK4 below 3.7e-4 s, and inaccurate above 1e-4 s); it was 1e-4 s before.
INTEGRATOR = "rk4"
DT = 2.5e-4
_SHORT = {"model-based": "mb", "state-feedback": "sf", "output-feedback": "of"}

#: The open choices this reproduction makes where the paper is ambiguous (READING.md).
CHOICES = [
    (
        "Deadzone",
        "D(tau) = 2 (tau - 2.5)(sin tau + 1) for tau >= 2.5, 0 in the band, (tau + 4.5)^3 for tau <= -4.5 "
        "(the printed third branch h_l(tau - b_r) read with (85)-(86) carrying their own offsets).",
    ),
    (
        "Model-based law",
        "Commands tau = D^-1(u) for the wanted torque u of eq. (25) (the smallest tau that reaches u "
        "on the non-monotone branch) instead of adding Delta tau, which depends on tau; it adds the known f_dis.",
    ),
    (
        "tau inside X_tau",
        "The algebraic loop of eq. (28)/(32) is broken by a 5 ms first-order lag of tau "
        "(tau_feedback='filtered'); the held previous sample ('previous-step') makes output feedback at gain 5 "
        "oscillate at the step rate and diverge.",
    ),
    (
        "RBF networks",
        "Per-joint networks, X_i = [q_i, q_i', alpha_i, alpha_i'] and X_tau,i = [tau_i, q_i, q_i', alpha_i], "
        "16 nodes at the corners of [-0.5, 0.5]^4 for both networks, S = exp(-|X - mu|^2 / eta^2) with eta^2 = 100 "
        "(the printed 'sigma = 100'), Gamma = 100 I, sigma_i = 0.02, W(0) = 0.",
    ),
    (
        "Observer",
        "eps pi1' = pi2, eps pi2' = -lambda_1 pi2 - pi1 + x1 with eps = 0.0005, lambda_1 = 4 (the printed "
        "lambda = [4, 2] read as the order-2 observer of (46)-(47)), pi(0) = 0; x2 estimated as pi2 / eps.",
    ),
    ("Unconstrained", "Same controllers with V1 = 1/2 e1^T e1: the term e1/(b^2 - e1^2) becomes e1."),
    (
        "Arm",
        "Point masses 1 kg at the link ends, l1 = 0.8 m, l2 = 0.7 m, angles from the horizontal, g = 9.81, "
        "C21 = +m2 l1 l2 q1' sin q2, G11 = (m1 + m2) l1 g cos q1 + m2 l2 g cos(q1 + q2) (Pinocchio, from urdf/paper_2dof.urdf).",
    ),
    (
        "Run",
        "q(0) = q'(0) = 0, q_d = 0.1 sin(0.5 t) on both joints, f_dis = 1.5 (1 - exp(-0.28 t)) sin(0.5 pi t) "
        "without noise, b = 0.005, fixed-step RK4 with dt = 2.5e-4 s (the output-feedback observer computed "
        "exactly at each stage), recorded every 1 ms.",
    ),
    (
        "Convergence",
        "RK4 at dt = 2.5e-4 s is converged: all 15 runs repeated at dt = 2.5e-5 s keep their statuses and "
        "claims, and every constrained max |e1| moves by at most 0.38 % of b (of-c-g5); against the earlier "
        "releases' RK4 at 1e-4 s (with the observer in the RK4 stages) by at most 0.37 % of b. A step of "
        "5e-4 s is not converged (state feedback moves by 3 % of b). RK4 stays the reference.",
    ),
]


@dataclass(frozen=True)
class PaperCase:
    """One run of the reproduction.

    Attributes:
        controller: ``"model-based"``, ``"state-feedback"`` or ``"output-feedback"``.
        constrained: Log barrier (True) or quadratic V1 (False).
        gain: g with k1 = k2 = g and K2 = diag(g, g).
        disturbance: Whether the paper's f_dis acts (False only for claim 5's evidence).
    """

    controller: str
    constrained: bool
    gain: float
    disturbance: bool = True

    @property
    def id(self) -> str:
        """A short name such as ``sf-c-g5`` or ``of-u-g50-nodis``."""
        return f"{_SHORT[self.controller]}-{'c' if self.constrained else 'u'}-g{self.gain:g}" + (
            "" if self.disturbance else "-nodis"
        )

    @property
    def label(self) -> str:
        """The legend label."""
        return self.controller + ("" if self.constrained else " (unconstrained)")


#: The 12 cases of Figs. 5-14, then the 3 without disturbance for claim 5.
CASES: tuple[PaperCase, ...] = tuple(PaperCase(k, c, g) for c in (True, False) for g in GAINS for k in KINDS) + tuple(
    PaperCase(k, True, 5.0, disturbance=False) for k in KINDS
)


def paper_plant(*, disturbance: bool = True) -> Plant:
    """The paper arm with the paper's deadzone and (optionally) its disturbance."""
    return Plant(
        load_robot("paper-2dof"),
        deadzone=NonlinearDeadzone(2.5, -4.5),
        disturbance=Disturbance.paper() if disturbance else Disturbance.none(),
    )


def paper_controller(kind: str, *, gain: float = 5.0, constrained: bool = True) -> Controller:
    """A controller with the paper's Section IV settings (see :data:`CHOICES`)."""
    barrier = LogBarrier(BOUND) if constrained else Quadratic(BOUND)
    if kind == "model-based":
        return ModelBased(k1=gain, K2=gain, barrier=barrier)
    if kind == "state-feedback":
        return StateFeedback(k1=gain, K2=gain, barrier=barrier)
    if kind == "output-feedback":
        return OutputFeedback(k1=gain, K2=gain, barrier=barrier)
    raise ConfigurationError(f"unknown paper controller {kind!r}; expected one of {', '.join(KINDS)}")


def _case_key(case: PaperCase, duration: float, dt: float) -> str:
    from .._version import __version__

    doc = {
        "case": to_plain(case),
        "controller": to_plain(paper_controller(case.controller, gain=case.gain, constrained=case.constrained)),
        "plant": paper_plant(disturbance=case.disturbance).config(),
        "duration": duration,
        "integrator": INTEGRATOR,
        "dt": dt,
        "version": __version__,
        "source": source_hash(),
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def run_case(
    case: PaperCase,
    out: Path,
    *,
    duration: float = DURATION,
    dt: float = DT,
    progress: Callable[[float, float], None] | None = None,
) -> tuple[SimulationResult, bool]:
    """Run one case into ``out/runs/<id>/result.npz``, or reuse it if its key matches.

    Returns:
        (result, reused).
    """
    from ..simulate import simulate

    path = out / "runs" / case.id / "result.npz"
    key = _case_key(case, duration, dt)
    if path.is_file():
        try:
            old = SimulationResult.load(path)
            if old.config.get("case_key") == key and old.status in ("completed", "constraint_violated", "diverged"):
                return old, True
        except NlinkblnError:
            pass
    r = simulate(
        paper_plant(disturbance=case.disturbance),
        paper_controller(case.controller, gain=case.gain, constrained=case.constrained),
        Sinusoid.paper(),
        duration=duration,
        integrator=INTEGRATOR,
        dt=dt,
        progress=progress,
        metadata={"label": case.label, "case": case.id, "case_key": key},
    )
    if r.status != "interrupted":
        r.save(path)
    return r, False


# ------------------------------------------------------------------ parallel runs
_QUEUE: Any = None


def _init_worker(queue: Any) -> None:
    global _QUEUE
    _QUEUE = queue
    pool_worker_start()  # the parent decides what Ctrl-C stops; SIGTERM ends the worker


def _worker(args: tuple[PaperCase, str, float, float]) -> tuple[str, bool, float]:
    case, out, duration, dt = args
    last = [0.0]

    def progress(t: float, total: float) -> None:
        if _QUEUE is not None:
            _QUEUE.put(t - last[0])
            last[0] = t

    r, reused = run_case(case, Path(out), duration=duration, dt=dt, progress=progress)
    if _QUEUE is not None and not reused:
        _QUEUE.put(duration - last[0])
    return case.id, reused, r.wall_seconds


def run_cases(
    cases: Iterable[PaperCase],
    out: Path,
    *,
    jobs: int | None = None,
    duration: float = DURATION,
    dt: float = DT,
    show_progress: bool = True,
    after: Any = None,
) -> dict[str, SimulationResult]:
    """Run the cases in ``jobs`` processes (default: all cores) with a progress bar.

    ``after`` (optional) gives more work to the same pool as the runs end: ``after.ready(done)``,
    called with the ids of the runs finished so far, returns the tasks ``(function, args)`` that
    can start now (e.g. the figures whose runs are all there), and ``after.collect(value)`` takes
    each one's return value. The processes then never wait for the last run, nor start again.

    Finished runs are on disk as they finish; Ctrl-C stops the rest and re-raises
    KeyboardInterrupt after saying which runs were kept.
    """
    cases = list(cases)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(cases)))
    out.mkdir(parents=True, exist_ok=True)
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    queue = ctx.Queue()
    bar = _progress_bar(len(cases) * duration, show_progress)
    done: list[str] = []
    # the longest (model-based) runs first, so the pool finishes together
    order = sorted(cases, key=lambda c: c.controller != "model-based")
    results: dict[str, SimulationResult] = {}
    pool = ctx.Pool(jobs, initializer=_init_worker, initargs=(queue,))
    try:
        pending = {pool.apply_async(_worker, ((c, str(out), duration, dt),)): True for c in order}
        while pending:
            finished = [a for a in pending if a.ready()]
            if not finished:
                next(iter(pending)).wait(0.05)  # the oldest; the others are seen at the next look
            for a in finished:
                is_case = pending.pop(a)
                value = a.get()  # a worker's exception is raised here
                if not is_case:
                    after.collect(value)
                    continue
                cid, reused, _ = value
                done.append(cid)
                results[cid] = SimulationResult.load(out / "runs" / cid / "result.npz")  # while the rest run
                if reused:
                    bar.update(duration)
                for fn, args in after.ready(frozenset(done)) if after is not None else ():
                    pending[pool.apply_async(fn, args)] = False
            while not queue.empty():
                bar.update(queue.get_nowait())
        pool.close()
    except KeyboardInterrupt:
        pool.terminate()
        bar.close()
        kept = ", ".join(sorted(done)) or "none"
        print(f"interrupted: kept the finished runs ({kept}) in {out / 'runs'}; run again to finish the rest")
        raise
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
        bar.close()
    return {c.id: results[c.id] for c in cases}


def _progress_bar(total: float, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="sim s",
        desc="simulating",
        disable=not enabled,
        bar_format=("{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]"),
    )
