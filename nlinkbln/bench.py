"""Benchmarks of the simulator: microseconds per RK4 step, and the two integrators at equal accuracy.

Used by ``nlinkbln bench``. Timings are figures to read, never asserted by tests.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
from collections.abc import Iterator
from typing import Any

__all__ = ["BENCH_CASES", "run_bench", "run_integrator_bench", "run_runtime_bench", "run_sweep_bench"]

PANDA_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")

#: (robot, locked joints, controller kind)
BENCH_CASES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("paper-2dof", (), "model-based"),
    ("paper-2dof", (), "state-feedback"),
    ("paper-2dof", (), "output-feedback"),
    ("ur5", (), "model-based"),
    ("ur5", (), "state-feedback"),
    ("panda", PANDA_FINGERS, "state-feedback"),
)
#: Serial chains (``nlinkbln.chain.serial_chain_urdf``) timed too: their joint counts.
CHAIN_LENGTHS = (14, 28)


def run_bench(
    *,
    repeats: int = 5,
    steps: int = 20000,
    dt: float = 1e-4,
    cases: tuple[tuple[str, tuple[str, ...], str], ...] = BENCH_CASES,
    chains: bool = True,
) -> list[dict[str, Any]]:
    """Time each case: ``steps`` RK4 steps, ``repeats`` times, after one warm-up run.

    The cases, then state and output feedback on the serial chains of :data:`CHAIN_LENGTHS`
    joints (``chains=True``).

    Returns:
        One dict per case: ``robot``, ``controller``, ``n``, ``path`` ("native" when the compiled
        shim is there, else "python"), ``us_per_step`` (median, of that path), ``us_per_step_min``,
        ``realtime_factor`` (simulated / wall seconds at the median), ``us_per_step_python`` (the
        Python path, NLINKBLN_NATIVE=0, alternated with the native one in the same run),
        ``us_per_aba`` (one ABA call of the same robot from Python, median, same run) and
        ``aba_calls`` (Python path us_per_step / us_per_aba); with the shim also
        ``us_per_step_native``, ``native_over_python``, ``us_per_aba_cpp`` (one ABA call timed
        in C++) and ``aba_calls_cpp`` (native us_per_step / us_per_aba_cpp).
    """
    import tempfile
    from pathlib import Path

    from . import _native
    from .chain import serial_chain_urdf
    from .experiment import Experiment
    from .simulate import RK4_STABILITY, simulate

    native = _native.library() is not None
    folder = Path(tempfile.mkdtemp(prefix="nlinkbln-bench-"))
    chain_cases = []
    for k in CHAIN_LENGTHS if chains else ():
        path = folder / f"chain{k}.urdf"
        path.write_text(serial_chain_urdf(k))
        chain_cases += [(str(path), (), "state-feedback"), (str(path), (), "output-feedback")]
    rows = []
    for spec, locked, kind in (*cases, *chain_cases):
        exp = Experiment.for_robot(spec, locked_joints=locked, controller=kind)
        robot = exp.load_robot()
        plant, ctrl, ref = exp.build(robot)
        rate, _ = ctrl.fastest_mode()  # an observer too stiff for dt (the chains' output feedback): its limit
        h = min(dt, 0.9 * RK4_STABILITY / rate) if rate > 0 else dt
        paths = ("python", "native") if native else ("python",)
        times: dict[str, list[float]] = {p: [] for p in paths}
        for path in paths:  # warm-up (compiled kernels load)
            with _path(path):
                simulate(plant, ctrl, ref, duration=200 * h, integrator="rk4", dt=h)
        for _ in range(repeats):
            for path in paths:  # alternated, so both see the same machine
                with _path(path):
                    r = simulate(
                        plant,
                        ctrl,
                        ref,
                        duration=steps * h,
                        integrator="rk4",
                        dt=h,
                        record_every=max(1, int(round(1e-3 / h))),
                    )
                times[path].append(1e6 * r.wall_seconds / max(r.steps, 1))
        med = {p: statistics.median(t) for p, t in times.items()}
        faster = "native" if "native" in med else "python"
        best = med[faster]
        aba = _us_per_aba(plant.true_robot, repeats)
        row = {
            "robot": Path(spec).stem if spec.endswith(".urdf") else spec,
            "controller": kind,
            "n": robot.n,
            "path": faster,
            "us_per_step": round(best, 3),
            "us_per_step_min": round(min(times[faster]), 3),
            "realtime_factor": round(h / (best * 1e-6), 2),
            "dt": h,
            "us_per_step_python": round(med["python"], 3),
            "us_per_aba": round(aba, 3),
            "aba_calls": round(med["python"] / aba, 2),
            "status": r.status,
        }
        if "native" in med:
            cpp = _us_per_aba_cpp(plant.true_robot, repeats)
            row.update(
                us_per_step_native=round(med["native"], 3),
                native_over_python=round(med["native"] / med["python"], 3),
                us_per_aba_cpp=round(cpp, 3),
                aba_calls_cpp=round(med["native"] / cpp, 2),
            )
        rows.append(row)
    return rows


@contextlib.contextmanager
def _path(path: str) -> Iterator[None]:
    """Runs inside take the Python path (``path`` "python": NLINKBLN_NATIVE=0) or the shim's."""
    old = os.environ.get("NLINKBLN_NATIVE")
    os.environ["NLINKBLN_NATIVE"] = "0" if path == "python" else "auto"
    try:
        yield
    finally:
        if old is None:
            del os.environ["NLINKBLN_NATIVE"]
        else:
            os.environ["NLINKBLN_NATIVE"] = old


def _us_per_aba_cpp(robot: Any, repeats: int, calls: int = 20000) -> float:
    """Median us of one ABA call of ``robot`` through the compiled shim, timed in C++."""
    import numpy as np

    from . import _native

    lib, h = _native.library(), _native.handle(robot.model)
    assert lib is not None and h is not None
    n, m = robot.n, robot.model
    qp, v, u = robot.to_pinocchio(np.zeros(n)), np.zeros(m.nv), np.ones(m.nv)
    return statistics.median(1e6 * lib.aba_seconds(h, qp, v, u, calls) for _ in range(repeats))


def _us_per_aba(robot: Any, repeats: int, calls: int = 5000) -> float:
    """Median us of one forward-dynamics call (ABA, or CRBA + RNEA with mimic joints) of ``robot``."""
    import numpy as np

    m, d, n = robot.model, robot.data, robot.n
    qp, v, u = robot.to_pinocchio(np.zeros(n)), np.zeros(m.nv), np.ones(m.nv)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            robot.aba(m, d, qp, v, u)
        out.append(1e6 * (time.perf_counter() - t0) / calls)
    return statistics.median(out)


#: RK4 steps and adaptive tolerances tried, coarsest first, to meet the accuracy target.
RK4_STEPS = (1e-3, 5e-4, 2.5e-4, 1e-4, 5e-5, 2.5e-5, 1e-5, 5e-6)
RTOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)


def run_integrator_bench(
    *,
    duration: float = 1.0,
    repeats: int = 3,
    target: float = 1e-3,
    cases: tuple[tuple[str, tuple[str, ...], str], ...] = BENCH_CASES,
) -> list[dict[str, Any]]:
    """Wall time per simulated second of RK4 and of the adaptive integrator at equal accuracy.

    For each case a tight reference run (adaptive, rtol 1e-10, atol 1e-12) gives e1(t). RK4
    takes the longest step of :data:`RK4_STEPS`, and the adaptive integrator the loosest rtol
    of :data:`RTOLS` (atol = rtol / 100), whose e1 stays within ``target`` times b of the
    reference at every record and on every joint (``*_dev_over_b``); each is then timed
    ``repeats`` times (median). The gap in max_t |e1_i|, the reproduction's figure, is shown
    too (``*_maxe1_gap_over_b``). The paper's output-feedback loop chatters at 200 Hz with a
    phase that any perturbation moves (see the tests), so pointwise it meets the target only
    at fine settings, if at all: ``met`` says so.

    Returns:
        One dict per case: ``robot``, ``controller``, ``n``, ``rk4_dt``, ``rk4_s_per_sim_s``,
        ``adaptive_rtol``, ``adaptive_s_per_sim_s``, ``speedup`` (RK4 time / adaptive time),
        the deviations, and ``met`` (False where no setting tried met the target).
    """
    import numpy as np

    from .experiment import Experiment
    from .simulate import simulate

    rows = []
    for spec, locked, kind in cases:
        exp = Experiment.for_robot(spec, locked_joints=locked, controller=kind)
        robot = exp.load_robot()
        plant, ctrl, ref = exp.build(robot)
        b = ctrl.bound(robot.n)
        tight = simulate(plant, ctrl, ref, duration=duration, rtol=1e-10, atol=1e-12)

        def gap(r: Any, tight: Any = tight, b: Any = b) -> tuple[float, float]:
            dmax = float(np.max(np.abs(r.max_abs_e1() - tight.max_abs_e1()) / b))
            m = min(len(r.t), len(tight.t))
            dev = float(np.max(np.abs(r.e1[:m] - tight.e1[:m]) / b))
            return dmax, dev

        def timed(kw: dict[str, Any], run: Any = (plant, ctrl, ref)) -> float:
            walls = [simulate(*run, duration=duration, **kw).wall_seconds for _ in range(repeats)]
            return statistics.median(walls) / duration

        row: dict[str, Any] = {"robot": spec, "controller": kind, "n": robot.n, "met": True}
        for name, key, values, make in (
            ("rk4", "rk4_dt", RK4_STEPS, lambda v: {"integrator": "rk4", "dt": v}),
            ("adaptive", "adaptive_rtol", RTOLS, lambda v: {"rtol": v, "atol": v * 1e-2}),
        ):
            chosen = None
            for v in values:
                try:
                    r = simulate(plant, ctrl, ref, duration=duration, **make(v))
                except Exception:  # e.g. an RK4 step too long for the observer
                    continue
                if r.status == tight.status and gap(r)[1] <= target:
                    chosen = v
                    break
            if chosen is None:
                row["met"] = False
                chosen = values[-1]
            r = simulate(plant, ctrl, ref, duration=duration, **make(chosen))
            row[key] = chosen
            row[f"{name}_s_per_sim_s"] = round(timed(make(chosen)), 4)
            row[f"{name}_maxe1_gap_over_b"], row[f"{name}_dev_over_b"] = (float(f"{x:.3g}") for x in gap(r))
            row[f"{name}_steps_per_sim_s"] = round(r.steps / duration)
        row["speedup"] = round(row["rk4_s_per_sim_s"] / row["adaptive_s_per_sim_s"], 2)
        rows.append(row)
    return rows


def run_sweep_bench(*, workers: tuple[int, ...] = (1, 2), duration: float = 2.0) -> list[dict[str, Any]]:
    """Points per minute of a 16-point sweep (paper-2dof, k1 x b, ``duration`` s each) per worker count.

    Each count runs the whole grid afresh in a local process pool (nothing reused). Returns
    one dict per count: ``workers``, ``seconds``, ``points_per_minute``, ``efficiency``
    (points per minute over the single worker's, divided by the workers).
    """
    import tempfile

    from .experiment import Experiment
    from .sweep import Sweep, sweep

    base = Experiment.for_robot("paper-2dof").to_plain()
    base["duration"] = duration
    spec = Sweep(
        base=base, grid={"controller.k1": [2.0, 3.0, 5.0, 8.0], "controller.barrier.b": [0.004, 0.005, 0.01, 0.02]}
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        sweep(spec, f"{tmp}/warm", jobs=1)  # compiled kernels on disk before timing
        for k in workers:
            t0 = time.perf_counter()
            sweep(spec, f"{tmp}/w{k}", jobs=k)
            sec = time.perf_counter() - t0
            rows.append({"workers": k, "seconds": round(sec, 2), "points_per_minute": round(16 * 60 / sec, 1)})
    one = rows[0]["points_per_minute"]
    for r in rows:
        r["efficiency"] = round(r["points_per_minute"] / one / r["workers"], 2)
    return rows


def run_runtime_bench(*, calls: int = 20000, repeats: int = 5) -> list[dict[str, Any]]:
    """us per :meth:`Runtime.step <nlinkbln.runtime.Runtime.step>` call and per Pinocchio ABA call
    of the same robot, measured in the same run (medians of ``repeats``)."""
    import numpy as np
    import pinocchio as pin

    from .experiment import Experiment
    from .runtime import Runtime

    rows = []
    for spec, locked, kind in BENCH_CASES:
        exp = Experiment.for_robot(spec, locked_joints=locked, controller=kind)
        plant, ctrl, ref = exp.build()
        rt = Runtime(plant, ctrl, ref, dt=1e-3)
        n = plant.n
        q = np.asarray(ref(0.0, n)[0], dtype=float)
        dq = None if kind == "output-feedback" else np.zeros(n)
        rt.reset(q, dq)
        m, d = plant.robot.model, plant.robot.data
        qp, v, u = plant.robot.to_pinocchio(q), np.zeros(n), np.zeros(n)
        steps, abas = [], []
        for _ in range(repeats):
            rt.reset(q, dq)
            t0 = time.perf_counter()
            for k in range(calls):
                rt.step(k * 1e-6, q, dq)
            steps.append(1e6 * (time.perf_counter() - t0) / calls)
            t0 = time.perf_counter()
            for _ in range(calls):
                pin.aba(m, d, qp, v, u)
            abas.append(1e6 * (time.perf_counter() - t0) / calls)
        s, a = statistics.median(steps), statistics.median(abas)
        rows.append({"robot": spec, "controller": kind, "n": n, "us_per_step": round(s, 2), "us_per_aba": round(a, 2),
                     "aba_calls": round(s / a, 2)})  # fmt: skip
    return rows
