"""The paper's Section IV: its cases, figures 5-14, the summary table and the five claims.

``reproduce()`` runs the 12 cases {model-based, state feedback, output feedback} x
{constrained, unconstrained} x {gain 5, gain 50} on the paper arm over [0, 20] s, plus the
three constrained gain-5 cases without the disturbance (the evidence for claim 5), in
parallel processes, and writes figures, ``summary.csv``, ``claims.json``, ``REPORT.md`` and
every run's ``result.npz`` (reused on the next call when its configuration is unchanged).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import output_dir
from ._serial import to_plain
from .barrier import LogBarrier, Quadratic
from .controllers import ModelBased, OutputFeedback, StateFeedback
from .controllers.base import Controller
from .deadzone import NonlinearDeadzone
from .disturbance import Disturbance
from .exceptions import ConfigurationError, NlinkblnError
from .plant import Plant
from .result import SimulationResult, source_hash
from .robot import load_robot
from .trajectory import Sinusoid

__all__ = [
    "CASES",
    "Claim",
    "PaperCase",
    "Reproduction",
    "check_claims",
    "make_figures",
    "paper_controller",
    "paper_plant",
    "reproduce",
    "ripple",
]

BOUND = 0.005
GAINS = (5.0, 50.0)
KINDS = ("model-based", "state-feedback", "output-feedback")
DURATION = 20.0
#: The reproduction integrates with fixed-step RK4 at DT: converged (a run at DT / 10 moves
#: every case's max |e1| by less than 1 % of b; see REPORT.md) and the reference of the claims.
INTEGRATOR = "rk4"
DT = 1e-4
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
        "without noise, b = 0.005, fixed-step RK4 with dt = 1e-4 s, recorded every 1 ms.",
    ),
    (
        "Convergence",
        "RK4 at dt = 1e-4 s is converged: all 15 runs repeated at dt = 1e-5 s keep their statuses and claims, "
        "and every max |e1| moves by at most 0.28 % of b (of-c-g5-nodis; 0.07 % for of-c-g5, 0.06 % for "
        "sf-c-g5, 0 for model-based). The adaptive Dormand-Prince integrator at its defaults (rtol 1e-6) "
        "agrees as closely (at most 0.28 % of b, every claim holding); RK4 stays the reference so that "
        "the numbers are those of the earlier releases.",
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
    from . import __version__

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
    from .simulate import simulate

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
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C stops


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
) -> dict[str, SimulationResult]:
    """Run the cases in ``jobs`` processes (default: all cores) with a progress bar.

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
    pool = ctx.Pool(jobs, initializer=_init_worker, initargs=(queue,))
    try:
        pending = pool.imap_unordered(_worker, [(c, str(out), duration, dt) for c in order])
        remaining = len(order)
        while remaining:
            try:
                cid, reused, _ = pending.next(timeout=0.1)
                done.append(cid)
                remaining -= 1
                if reused:
                    bar.update(duration)
            except mp.TimeoutError:
                pass
            while not queue.empty():
                bar.update(queue.get_nowait())
        pool.close()
    except KeyboardInterrupt:
        pool.terminate()
        bar.close()
        kept = ", ".join(sorted(done)) or "none"
        print(f"interrupted: kept the finished runs ({kept}) in {out / 'runs'}; run again to finish the rest")
        raise
    finally:
        pool.join()
        bar.close()
    return {c.id: SimulationResult.load(out / "runs" / c.id / "result.npz") for c in cases}


def _progress_bar(total: float, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="sim s",
        desc="simulating",
        disable=not enabled,
        bar_format=("{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]"),
    )


# ----------------------------------------------------------------------- claims
@dataclass
class Claim:
    """One claim of the paper, judged from the runs."""

    claim: str
    holds: bool
    evidence: dict[str, Any] = field(default_factory=dict)
    criterion: str = ""

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly."""
        return {"claim": self.claim, "holds": bool(self.holds), "criterion": self.criterion, "evidence": self.evidence}


def ripple(r: SimulationResult, *, after: float = 0.0, window: float = 0.1) -> float:
    """RMS of e1 about its own moving average over ``window`` seconds, for t >= after.

    The moving average keeps the slow error; what is left, the oscillation faster than
    1/window, is what makes an error curve look "oscillatory" (claim 3). The whole run
    counts by default, as the paper's error figures show the start-up transient too.
    Summed in quadrature over the joints [rad].
    """
    sel = r.t >= after
    if np.count_nonzero(sel) < 3:
        return float("nan")
    e = r.e1[sel]
    dt = float(np.median(np.diff(r.t)))
    k = max(1, int(round(window / dt)))
    kernel = np.ones(k) / k
    trend = np.column_stack(
        [
            np.convolve(np.pad(e[:, j], (k // 2, k - 1 - k // 2), mode="edge"), kernel, mode="valid")
            for j in range(e.shape[1])
        ]
    )
    return float(np.sqrt(np.mean(np.sum((e - trend) ** 2, axis=1))))


def _peak(r: SimulationResult) -> float:
    return float(np.abs(r.e1).max())


def _r(x: float) -> float:
    return float(f"{x:.4g}")


def check_claims(results: Mapping[str, SimulationResult], *, bound: float = BOUND) -> list[Claim]:
    """The five claims of READING.md, each judged from the results (keys: :attr:`PaperCase.id`)."""

    def get(kind: str, constrained: bool, gain: float, disturbance: bool = True) -> SimulationResult | None:
        return results.get(PaperCase(kind, constrained, gain, disturbance).id)

    claims = []
    # 1 ------------------------------------------------------------------------------
    ev: dict[str, Any] = {}
    ok = True
    for g in GAINS:
        for k in KINDS:
            r = get(k, True, g)
            if r is None:
                ok = False
                continue
            ev[f"{k} gain {g:g}"] = {"max_abs_e1": [_r(v) for v in r.max_abs_e1()], "status": r.status}
            ok &= r.status == "completed" and _peak(r) < bound
    claims.append(
        Claim(
            "Constrained model-based, state-feedback and output-feedback controllers track q_d and never leave "
            "|e1_i| < 0.005 (Figs. 5-6, 9-10), at gains 5 and 50.",
            ok,
            ev,
            "every constrained run completes 20 s with max_t |e1_i| < b on both joints",
        )
    )
    # 2 ------------------------------------------------------------------------------
    ev = {}
    ok = True
    for g in GAINS:
        peaks = {k: (_peak(r) if (r := get(k, True, g)) is not None else math.nan) for k in KINDS}
        rms = {
            k: (
                float(np.sqrt(np.nanmean(r.rms_e1(after=0.0) ** 2))) if (r := get(k, True, g)) is not None else math.nan
            )
            for k in KINDS
        }
        ev[f"gain {g:g}"] = {
            "max_abs_e1": {k: _r(v) for k, v in peaks.items()},
            "rms_e1": {k: _r(v) for k, v in rms.items()},
        }
        ok &= peaks["model-based"] < peaks["state-feedback"] < peaks["output-feedback"]
    claims.append(
        Claim(
            "Model-based has the smallest error, then state feedback, then output feedback.",
            ok,
            ev,
            "max_t,i |e1_i| ordered model-based < state-feedback < output-feedback at both gains (RMS shown too)",
        )
    )
    # 3 ------------------------------------------------------------------------------
    ev = {}
    ok = True
    for k in KINDS:
        lo, hi = get(k, True, 5.0), get(k, True, 50.0)
        if lo is None or hi is None:
            ok = False
            continue
        r5, r50 = ripple(lo), ripple(hi)
        ev[k] = {"ripple_gain5": _r(r5), "ripple_gain50": _r(r50)}
        ok &= r50 < r5
    claims.append(
        Claim(
            "Higher gains (50) make the error less oscillatory.",
            ok,
            ev,
            "ripple (RMS of e1 about its 0.1 s moving average over the whole run) lower at gain 50 than at gain 5 "
            "for every constrained controller",
        )
    )
    # 4 ------------------------------------------------------------------------------
    ev = {}
    ok = True
    for k in ("state-feedback", "output-feedback"):
        u5, u50, c50 = get(k, False, 5.0), get(k, False, 50.0), get(k, True, 50.0)
        if u5 is None or u50 is None or c50 is None:
            ok = False
            continue
        ev[k] = {
            "unconstrained_gain5_max_abs_e1_over_b": _r(_peak(u5) / bound),
            "unconstrained_gain5_first_violation_s": u5.first_violation_time(),
            "unconstrained_gain50_max_abs_e1": _r(_peak(u50)),
            "constrained_gain50_max_abs_e1": _r(_peak(c50)),
            "unconstrained_gain50_rms_e1": _r(float(np.sqrt(np.mean(u50.e1**2)))),
            "constrained_gain50_rms_e1": _r(float(np.sqrt(np.mean(c50.e1**2)))),
        }
        ok &= u5.violated() and not u50.violated() and _peak(u50) > _peak(c50)
    mb = get("model-based", False, 5.0)
    if mb is not None:
        ev["model-based (not in the paper's figures)"] = {
            "unconstrained_gain5_max_abs_e1_over_b": _r(_peak(mb) / bound)
        }
    claims.append(
        Claim(
            "Unconstrained controllers at gain 5 violate the bound with a large overshoot (Figs. 11-12); at gain 50 "
            "they stay inside but with more error than the constrained ones (Figs. 13-14).",
            ok,
            ev,
            "state and output feedback: unconstrained gain 5 reaches |e1| >= b; unconstrained gain 50 stays below b "
            "with a larger max |e1| than the constrained gain-50 run",
        )
    )
    # 5 ------------------------------------------------------------------------------
    ev = {}
    ok = True
    for k in KINDS:
        a, b0 = get(k, True, 5.0), get(k, True, 5.0, disturbance=False)
        if a is None or b0 is None:
            ok = False
            continue
        d_peak = abs(_peak(a) - _peak(b0))
        d_rms = abs(float(np.sqrt(np.mean(a.e1**2))) - float(np.sqrt(np.mean(b0.e1**2))))
        ev[k] = {
            "max_abs_e1_with": _r(_peak(a)),
            "max_abs_e1_without": _r(_peak(b0)),
            "change_in_max_over_b": _r(d_peak / bound),
            "change_in_rms_over_b": _r(d_rms / bound),
        }
        ok &= d_peak < 0.1 * bound and d_rms < 0.1 * bound
    claims.append(
        Claim(
            "The disturbance has little visible effect.",
            ok,
            ev,
            "constrained gain-5 runs with and without f_dis: max |e1| and RMS e1 differ by less than 10 % of b "
            "(the scale of the error figures)",
        )
    )
    return claims


# ---------------------------------------------------------------------- figures
FIGURES: dict[int, tuple[str, str, tuple[PaperCase, ...]]] = {
    5: (
        "tracking",
        "Fig. 5: tracking, constrained, k1 = k2 = 5, K2 = diag(5, 5)",
        tuple(PaperCase(k, True, 5.0) for k in KINDS),
    ),
    6: ("error", "Fig. 6: error, constrained, gain 5", tuple(PaperCase(k, True, 5.0) for k in KINDS)),
    7: ("torque", "Fig. 7: torque inputs, constrained, gain 5", tuple(PaperCase(k, True, 5.0) for k in KINDS)),
    8: (
        "weights",
        "Fig. 8: norms of the RBF network weights, constrained, gain 5",
        tuple(PaperCase(k, True, 5.0) for k in KINDS[1:]),
    ),
    9: (
        "tracking",
        "Fig. 9: tracking, constrained, k1 = k2 = 50, K2 = diag(50, 50)",
        tuple(PaperCase(k, True, 50.0) for k in KINDS),
    ),
    10: ("error", "Fig. 10: error, constrained, gain 50", tuple(PaperCase(k, True, 50.0) for k in KINDS)),
    11: ("tracking", "Fig. 11: tracking, unconstrained, gain 5", tuple(PaperCase(k, False, 5.0) for k in KINDS[1:])),
    12: ("error", "Fig. 12: error, unconstrained, gain 5", tuple(PaperCase(k, False, 5.0) for k in KINDS[1:])),
    13: ("tracking", "Fig. 13: tracking, unconstrained, gain 50", tuple(PaperCase(k, False, 50.0) for k in KINDS[1:])),
    14: ("error", "Fig. 14: error, unconstrained, gain 50", tuple(PaperCase(k, False, 50.0) for k in KINDS[1:])),
}


def _draw_figure(results: Mapping[str, SimulationResult], num: int, out: Path, fmt: str, dpi: int) -> Path | None:
    from . import plots

    kind, title, cases = FIGURES[num]
    draw = {
        "tracking": plots.plot_tracking,
        "error": plots.plot_error,
        "torque": plots.plot_torque,
        "weights": plots.plot_weight_norms,
    }[kind]
    present = [c for c in cases if c.id in results]
    if not present:
        return None
    fig = draw([results[c.id] for c in present], [c.label for c in present], title=title)
    path = out / f"fig{num:02d}.{fmt}"
    fig.savefig(path, dpi=dpi)
    return path


_FIG_RESULTS: Mapping[str, SimulationResult] = {}


def _figure_worker(args: tuple[int, str, str, int]) -> str | None:
    num, out, fmt, dpi = args
    path = _draw_figure(_FIG_RESULTS, num, Path(out), fmt, dpi)
    return None if path is None else str(path)


def make_figures(
    results: Mapping[str, SimulationResult], out: Path, *, fmt: str = "png", dpi: int = 200, jobs: int = 1
) -> list[Path]:
    """Write ``fig05.<fmt>`` ... ``fig14.<fmt>`` into ``out`` (in ``jobs`` forked processes)."""
    global _FIG_RESULTS

    if fmt not in ("png", "pdf", "svg"):
        raise ConfigurationError(f"figure format must be png, pdf or svg, got {fmt!r}")
    out.mkdir(parents=True, exist_ok=True)
    nums = list(FIGURES)
    if jobs > 1 and "fork" in mp.get_all_start_methods():
        _FIG_RESULTS = results  # the forked workers inherit it: nothing is pickled
        try:
            with mp.get_context("fork").Pool(min(jobs, len(nums))) as pool:
                done = pool.map(_figure_worker, [(n, str(out), fmt, dpi) for n in nums])
        finally:
            _FIG_RESULTS = {}
        return [Path(p) for p in done if p is not None]
    paths = [_draw_figure(results, n, out, fmt, dpi) for n in nums]
    return [p for p in paths if p is not None]


# ----------------------------------------------------------------- tables, report
_CSV_FIELDS = (
    "case",
    "controller",
    "constrained",
    "gain",
    "disturbance",
    "status",
    "max_abs_e1_1",
    "max_abs_e1_2",
    "rms_e1_after_5s_1",
    "rms_e1_after_5s_2",
    "violated",
    "first_violation_s",
    "max_abs_tau_1",
    "max_abs_tau_2",
    "ripple",
    "wall_seconds",
)


def summary_rows(results: Mapping[str, SimulationResult]) -> list[dict[str, Any]]:
    """One row per case (what ``summary.csv`` holds)."""
    rows = []
    for case in CASES:
        r = results.get(case.id)
        if r is None:
            continue
        e, rms, tau = r.max_abs_e1(), r.rms_e1(after=5.0), r.max_abs_tau()
        fv = r.first_violation_time()
        rows.append(
            {
                "case": case.id,
                "controller": case.controller,
                "constrained": case.constrained,
                "gain": case.gain,
                "disturbance": case.disturbance,
                "status": r.status,
                "max_abs_e1_1": _r(e[0]),
                "max_abs_e1_2": _r(e[1]),
                "rms_e1_after_5s_1": _r(rms[0]),
                "rms_e1_after_5s_2": _r(rms[1]),
                "violated": "yes" if r.violated() else "no",
                "first_violation_s": "" if fv is None else _r(fv),
                "max_abs_tau_1": _r(tau[0]),
                "max_abs_tau_2": _r(tau[1]),
                "ripple": _r(ripple(r)),
                "wall_seconds": round(r.wall_seconds, 2),
            }
        )
    return rows


def write_summary_csv(results: Mapping[str, SimulationResult], path: Path) -> Path:
    """Write ``summary.csv``."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=_CSV_FIELDS)
        w.writeheader()
        w.writerows(summary_rows(results))
    return path


def claims_table_markdown(claims: list[Claim]) -> str:
    """The claims as a Markdown table."""
    lines = ["| # | claim | holds | evidence |", "|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        lines.append(f"| {i} | {c.claim} | {'yes' if c.holds else '**no**'} | {_evidence_text(c)} |")
    return "\n".join(lines)


def _evidence_text(c: Claim) -> str:
    parts = []
    for key, val in c.evidence.items():
        if isinstance(val, dict):
            inner = ", ".join(f"{k}={_fmt(v)}" for k, v in val.items())
            parts.append(f"{key}: {inner}")
        else:
            parts.append(f"{key}: {_fmt(val)}")
    return "; ".join(parts).replace("|", "/")


def _fmt(v: Any) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def write_report(
    results: Mapping[str, SimulationResult],
    claims: list[Claim],
    figures: list[Path],
    path: Path,
    *,
    wall_seconds: float,
    duration: float,
) -> Path:
    """Write ``REPORT.md``: claims, summary, figures and the choices made."""
    rows = summary_rows(results)
    lines = [
        "# Reproduction of He, David, Yin, Sun (IEEE TSMC 2016), Section IV",
        "",
        f"Generated by `nlinkbln reproduce` (nlinkbln {_version()}): {len(rows)} runs of {duration:g} s, "
        f"{wall_seconds:.1f} s wall.",
        "",
        "## The five claims",
        "",
        claims_table_markdown(claims),
        "",
        "Criteria: " + " ".join(f"({i}) {c.criterion}." for i, c in enumerate(claims, 1)),
        "",
        "## Summary",
        "",
        "| case | status | max abs e1 (1, 2) [rad] | RMS e1 after 5 s (1, 2) | violated | first violation [s] | max abs tau (1, 2) [N m] | ripple |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['case']} | {row['status']} | {row['max_abs_e1_1']:.3g}, {row['max_abs_e1_2']:.3g} | "
            f"{row['rms_e1_after_5s_1']:.3g}, {row['rms_e1_after_5s_2']:.3g} | {row['violated']} | "
            f"{row['first_violation_s']} | {row['max_abs_tau_1']:.3g}, {row['max_abs_tau_2']:.3g} | {row['ripple']:.3g} |"
        )
    lines += [
        "",
        "Case names: mb/sf/of = model-based/state-feedback/output-feedback, c/u = constrained/unconstrained, "
        "g = gain, nodis = without the disturbance.",
        "",
        "## Figures",
        "",
    ]
    for p in figures:
        lines.append(f"![{p.stem}]({p.name})")
        lines.append("")
    lines += ["## Choices where the paper is ambiguous", ""]
    lines += [f"- **{k}**: {v}" for k, v in CHOICES]
    path.write_text("\n".join(lines) + "\n")
    return path


def _version() -> str:
    from . import __version__

    return __version__


@dataclass
class Reproduction:
    """What :func:`reproduce` wrote and found."""

    out: Path
    results: dict[str, SimulationResult]
    claims: list[Claim]
    figures: list[Path]
    wall_seconds: float

    @property
    def all_completed(self) -> bool:
        """True when every run reached its duration or stopped on its own status (not interrupted)."""
        return all(r.status != "interrupted" for r in self.results.values())

    @property
    def all_claims_hold(self) -> bool:
        """True when the five claims hold."""
        return all(c.holds for c in self.claims)


def reproduce(
    out: str | os.PathLike[str] = "results",
    *,
    jobs: int | None = None,
    duration: float = DURATION,
    dt: float = DT,
    fmt: str = "png",
    show_progress: bool = True,
) -> Reproduction:
    """Run the paper's cases and write figures 5-14, summary.csv, claims.json and REPORT.md.

    Args:
        out: Output folder (created).
        jobs: Processes (default: all cores).
        duration: Simulated time per run [s] (the paper: 20).
        dt: RK4 step [s].
        fmt: Figure format, ``png``, ``pdf`` or ``svg``.
        show_progress: Draw a progress bar.

    Raises:
        KeyboardInterrupt: On Ctrl-C, after the finished runs are saved.
    """
    if fmt not in ("png", "pdf", "svg"):
        raise ConfigurationError(f"--format must be png, pdf or svg, got {fmt!r}")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ConfigurationError(f"duration must be a number > 0, got {duration!r}")
    if jobs is not None and jobs < 1:
        raise ConfigurationError(f"jobs must be >= 1, got {jobs}")
    out = output_dir("out", out)
    t0 = time.perf_counter()
    results = run_cases(CASES, out, jobs=jobs, duration=float(duration), dt=dt, show_progress=show_progress)
    claims = check_claims(results)
    figures = make_figures(results, out, fmt=fmt, jobs=jobs or os.cpu_count() or 1)
    write_summary_csv(results, out / "summary.csv")
    (out / "claims.json").write_text(json.dumps([c.as_dict() for c in claims], indent=2) + "\n")
    wall = time.perf_counter() - t0
    write_report(results, claims, figures, out / "REPORT.md", wall_seconds=wall, duration=float(duration))
    return Reproduction(out, results, claims, figures, wall)
