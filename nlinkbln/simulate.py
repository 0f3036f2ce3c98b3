"""Simulation of plant + controller over y = [q, q', z]: error-controlled Dormand-Prince 5(4) by
default, or fixed-step RK4 (``integrator="rk4"``); and :func:`evaluate`, one stage at a state."""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from . import _integrate as K
from ._checks import LIMIT_CHECK_DT, limit_check_times, per_joint, positive_scalar
from ._cost import DOPRI5_STABILITY, RK4_STABILITY, stiff_damping, warn_slow_run  # stability limits, cost, tableau
from ._loop import Loop, Recorder, bind_law
from ._numba_cache import compile_seconds
from ._serial import to_plain
from ._system import build_system
from .controllers.base import Controller, GainWarning
from .exceptions import ConfigurationError
from .plant import Plant
from .result import SimulationResult, package_versions
from .robot import singular_motion_advice
from .trajectory import REF_EXTERNAL, FunctionReference, Quintic, Reference, Sinusoid

__all__ = [
    "INTEGRATORS", "LIMIT_CHECK_DT", "build_system", "evaluate", "limit_check_times", "max_step", "simulate",
    "validate_run",
]  # fmt: skip

DIVERGENCE_Q = K.DIVERGENCE_Q
#: The integrators of :func:`simulate`.
INTEGRATORS = ("adaptive", "rk4")
#: Default tolerances of the adaptive integrator, and its smallest step [s].
DEFAULT_RTOL, DEFAULT_ATOL, MIN_STEP, MAX_STEPS = 1e-6, 1e-8, 1e-9, 4_000_000


def _for_run(plant: Any, controller: Any, reference: Any, duration: Any) -> Any:
    """``controller.for_run`` (settings derived from the run: a barrier that reads the robot,
    velocity margins) once the arguments are of the right kinds (else validate_run says what)."""
    if not isinstance(controller, Controller) or not isinstance(plant, Plant):
        return controller
    ref = Sinusoid.paper() if reference is None else reference
    if not isinstance(ref, Reference):
        ref = FunctionReference(ref) if callable(ref) else None
    if ref is None or not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        return controller
    return controller.for_run(plant, ref, float(duration))


def _for_start(controller: Any, robot: Any, reference: Any, q0: Any) -> Any:
    """A barrier that reads the start error (its ``for_start(controller, e1(0), joint names)``:
    :class:`~nlinkbln.barriers.PrescribedBarrier`'s derived rho0, rho_inf, l) made concrete for a
    start at q0 (None: on the reference, e1(0) = 0). Idempotent."""
    bar = getattr(controller, "barrier", None)
    if not hasattr(bar, "for_start"):
        return controller
    n = robot.n
    e10 = np.zeros(n) if q0 is None else per_joint("q0", q0, n) - reference.start(n)[0]
    new = bar.for_start(controller, e10, list(robot.joint_names))
    return controller if new == bar else controller.with_barrier(new)


def validate_run(
    plant: Plant,
    controller: Controller,
    reference: Reference | Any | None = None,
    *,
    duration: float,
    dt: float = 1e-4,
    q0: Any = None,
    dq0: Any = None,
    record_every: int | None = None,
    integrator: str = "adaptive",
) -> tuple[Reference, float, float, np.ndarray, np.ndarray, int]:
    """Check a run's settings once, before anything runs; raise ConfigurationError on the first problem.

    The controller is checked as :meth:`~nlinkbln.controllers.base.Controller.for_run` makes it.

    Returns:
        (reference, duration, dt, q0, dq0, record_every) with the defaults filled in.
    """
    if not isinstance(plant, Plant):
        raise ConfigurationError(f"plant must be a Plant, got {type(plant).__name__}")
    if not isinstance(controller, Controller):
        raise ConfigurationError(
            f"controller must be a Controller (ModelBased, StateFeedback, ...), got {type(controller).__name__}"
        )
    controller.check_interface()
    reference = Sinusoid.paper() if reference is None else reference
    if not isinstance(reference, Reference):
        if callable(reference):
            reference = FunctionReference(reference)
        else:
            raise ConfigurationError(
                f"reference must be a Reference or a callable t -> (q_d, dq_d, ddq_d), got {reference!r}"
            )
    duration = positive_scalar("duration", duration)
    dt = positive_scalar("dt", dt)
    if dt > duration:
        raise ConfigurationError(f"dt = {dt:g} s is longer than duration = {duration:g} s; use a smaller dt")
    if dt < MIN_DT:  # 5e-324 made 1e-3 / dt infinite (an OverflowError traceback)
        raise ConfigurationError(f"dt = {dt:g} s is below {MIN_DT:g} s, where t + dt no longer moves past t; raise dt")
    controller = controller.for_run(plant, reference, duration)
    robot = plant.robot
    n = robot.n
    qd0, _ = reference.start(n)
    q0 = qd0.copy() if q0 is None else per_joint("q0", q0, n)
    dq0 = np.zeros(n) if dq0 is None else per_joint("dq0", dq0, n)
    controller = _for_start(controller, robot, reference, q0)
    bound = controller.bound(n)
    e10 = q0 - qd0
    if getattr(controller.barrier, "time_bound", False):
        _check_inside_time_bound(robot, controller, e10)
    elif getattr(controller.barrier, "time_varying", False):
        _check_inside_limits(robot, controller.barrier, reference, q0, duration)
    elif controller.constrained and np.any(np.abs(e10) >= bound):
        i = int(np.argmax(np.abs(e10) / bound))
        raise ConfigurationError(
            f"initial error |e1| = {abs(e10[i]):.4g} on joint {robot.joint_names[i]!r} is not below the bound "
            f"b = {bound[i]:.4g}; the barrier needs |q0 - q_d(0)| < b (start on the reference or raise b)"
        )
    if getattr(controller, "velocity_limits", False) and getattr(controller, "velocity_bound", None) is not None:
        _check_initial_speed(robot, controller, reference, q0, dq0)
    if hasattr(controller, "check_start"):  # the RBF laws' velocity barrier: s(0) < kc^2
        controller.check_start(robot, reference, q0, dq0)
    if integrator not in INTEGRATORS:
        raise ConfigurationError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if integrator == "adaptive" and getattr(controller, "tau_feedback", "") == "previous-step":
        raise ConfigurationError(
            "tau_feedback = 'previous-step' holds the torque over one fixed step; use integrator = 'rk4' "
            "with it, or tau_feedback = 'filtered' with the adaptive integrator"
        )
    rate, what = controller.fastest_mode()
    if integrator == "rk4" and rate > 0 and dt > RK4_STABILITY / rate:
        raise ConfigurationError(
            f"dt = {dt:g} s is too long for {what}: RK4 needs dt <= {RK4_STABILITY / rate:.3g} s; lower dt"
            + (" or raise eps" if "observer" in what else "")
        )
    singular = singular_motion_advice(robot, q0)
    if singular:  # M(q0) singular: the error estimate would need a step of 0 at t = 0
        raise ConfigurationError(singular)
    _check_feasible(plant, reference, q0, duration)
    if record_every is None:
        record_every = max(1, int(round(1e-3 / dt)))
    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) or record_every < 1:
        raise ConfigurationError(f"record_every must be a whole number >= 1, got {record_every!r}")
    record_every = int(record_every)
    _check_budget(n, duration, dt, record_every, integrator)

    with warnings.catch_warnings():  # the run itself warns about gains, once
        warnings.simplefilter("ignore", GainWarning)
        build_system(plant, controller, reference, duration=duration)  # gains, networks, lengths
    return reference, duration, dt, q0, dq0, record_every


def _check_inside_time_bound(robot: Any, controller: Any, e10: np.ndarray) -> None:
    """A compiled time-varying barrier (``compute_bound``): |e1(0)| < k(0) on every joint and no
    velocity limits (sized for a fixed bound), else one line naming the joint."""
    bar = controller.barrier
    if getattr(controller, "velocity_limits", False):
        raise ConfigurationError(
            f"velocity_limits with {type(bar).__name__} (a bound that moves with time) is not supported: the "
            "velocity margin is sized for a fixed bound; drop one of them"
        )
    k0 = bar.bounds_at(0.0, robot.n)[0][0]
    bad = np.flatnonzero(~(np.abs(e10) < k0))
    if bad.size:
        i = int(bad[0])
        raise ConfigurationError(
            f"initial error |e1| = {abs(e10[i]):.4g} on joint {robot.joint_names[i]!r} is not below the bound "
            f"k(0) = {k0[i]:.4g} of {type(bar).__name__}; start nearer the reference or widen the bound at t = 0"
        )


def _check_initial_speed(robot: Any, controller: Any, reference: Reference, q0: np.ndarray, dq0: np.ndarray) -> None:
    """The velocity-limited law needs |e2_i(0)| < kc_i, e2 = q' - alpha: else one line naming the joint."""
    n = robot.n
    qd, dqd, ddqd = (v[0] for v in reference.sample(np.zeros(1), n))
    k1 = per_joint("k1", controller.k1, n, positive=True)
    bar = controller.barrier
    kbar = bar.along(qd, dqd, ddqd)[2] if getattr(bar, "time_varying", False) else np.zeros(n)
    e2 = dq0 - (-(k1 + kbar) * (q0 - qd) + dqd)
    kc = per_joint("velocity_bound", controller.velocity_bound, n, positive=True)
    bad = np.flatnonzero(np.abs(e2) >= kc)
    if bad.size:
        i = int(bad[0])
        raise ConfigurationError(
            f"initial e2 = q' - alpha = {e2[i]:.4g} on joint {robot.joint_names[i]!r} is not inside the velocity bound "
            f"kc = {kc[i]:.4g}; start at the reference's velocity (dq0 = q_d'(0))"
        )


def _check_inside_limits(robot: Any, barrier: Any, reference: Reference, q0: np.ndarray, duration: float) -> None:
    """A time-varying barrier on the joint ranges: q0 and the reference over [0, duration] strictly
    inside every limited joint's range (sampled every :data:`LIMIT_CHECK_DT`), else one line naming
    the joint and the time."""
    n = robot.n
    lo, hi = barrier.limits(n)
    names = robot.joint_names
    bad = np.flatnonzero(~((q0 > lo) & (q0 < hi)))
    if bad.size:
        i = int(bad[0])
        raise ConfigurationError(
            f"q0 = {q0[i]:.6g} on joint {names[i]!r} is not inside its range ({lo[i]:.6g}, {hi[i]:.6g}); "
            "the joint-limit barrier needs every joint to start strictly inside"
        )
    ts = limit_check_times(duration)
    qd = reference.sample(ts, n)[0]
    ka, kb = barrier.bounds(qd)
    out = (ka <= 0) | (kb <= 0)
    if np.any(out):
        k, i = (int(v) for v in np.argwhere(out)[0])
        side = "lower" if ka[k, i] <= 0 else "upper"
        lim = lo[i] if side == "lower" else hi[i]
        raise ConfigurationError(
            f"the reference leaves joint {names[i]!r}'s range at t = {ts[k]:.4g} s (q_d = {qd[k, i]:.6g}, {side} limit "
            f"{lim:.6g}); with the joint-limit barrier q_d must stay strictly inside [{lo[i]:.6g}, {hi[i]:.6g}]"
        )
    ka0, kb0 = barrier.bounds(qd[0])
    e10 = q0 - qd[0]
    outside = np.flatnonzero((e10 >= kb0) | (-e10 >= ka0))
    if outside.size:  # only with intersect: the tracking bound is tighter than the range
        i = int(outside[0])
        raise ConfigurationError(
            f"initial error e1 = {e10[i]:.4g} on joint {names[i]!r} is not inside (-k_a, k_b) = "
            f"({-ka0[i]:.4g}, {kb0[i]:.4g}); start on the reference or raise the intersected bound"
        )


#: The shortest step a run takes [s] (a double resolves 2e-16 relative: below this, t + dt == t).
MIN_DT = 1e-15
#: The most fixed steps a run may take (RK4 at 10 us a step: under 20 minutes).
MAX_FIXED_STEPS = 100_000_000
#: The most memory the recorded samples of a run may take [bytes].
MAX_RECORD_BYTES = 4 << 30


def _check_budget(n: int, duration: float, dt: float, record_every: int, integrator: str) -> None:
    """Refuse, before it starts, a run whose fixed steps or whose records exceed the budgets
    :data:`MAX_FIXED_STEPS` and :data:`MAX_RECORD_BYTES` (a duration of 1e308 s asked for 7 TiB of
    records; RK4 at dt = 1e-12 s for 5e10 steps)."""
    steps = duration / dt
    if integrator == "rk4" and steps > MAX_FIXED_STEPS:
        raise ConfigurationError(
            f"RK4 over {duration:g} s at dt = {dt:g} s is {steps:.3g} steps, beyond the budget of "
            f"{MAX_FIXED_STEPS:g}; raise dt, shorten the run, or use the adaptive integrator"
        )
    rows = steps / record_every
    size = rows * (11 * n + 4) * 8
    if size > MAX_RECORD_BYTES:
        raise ConfigurationError(
            f"recording {duration:g} s every {record_every * dt:g} s is {rows:.3g} samples ({size / 2**30:.3g} GiB), "
            f"beyond the budget of {MAX_RECORD_BYTES / 2**30:g} GiB; record less often (record_every) or shorten the run"
        )


def _check_feasible(plant: Plant, reference: Reference, q0: np.ndarray, duration: float) -> None:
    """Refuse a run whose start pose and reference need more torque than a joint's effort limit.

    Needed: |G_i(q0)| + sum_j |M_ij(q0)| max_t |q_d,j''(t)| (gravity to hold the start, plus the
    reference's peak acceleration demand), against the limit with saturation on.
    """
    lim = plant.received_limits()
    if not np.any(np.isfinite(lim)):
        return
    robot = plant.robot
    n = robot.n
    t = np.linspace(0.0, duration, 201)
    try:
        ddqd = np.abs(reference.sample(t, n)[2]).max(axis=0)
    except Exception:  # a user callable that cannot be sampled ahead: gravity alone is checked
        ddqd = np.zeros(n)
    grav = np.abs(robot.gravity(q0))
    acc = np.abs(robot.mass_matrix(q0)) @ ddqd
    need = grav + acc
    over = need / lim
    i = int(np.argmax(over))
    if over[i] > 1.0:
        unit = "N" if robot.joints[i].kind == "prismatic" else "N m"
        said = (
            f"joint {robot.joint_names[i]!r} needs {need[i]:.4g} {unit} (gravity {grav[i]:.4g} at q0 + reference "
            f"acceleration {acc[i]:.4g}) but its effort limit is {lim[i]:.4g} {unit}"
        )
        passive = passive_looking(robot, grav, lim)
        if passive:
            raise ConfigurationError(
                f"{said}; {_listed(passive)} look{'s' * (len(passive) == 1)} passive (gravity alone is over the "
                f"effort limit on a range of at most {PASSIVE_RANGE:g} m or rad: a suspension or a spring, not a "
                f"motor): lock {'it' if len(passive) == 1 else 'them'} (--lock {','.join(passive)})"
            )
        raise ConfigurationError(
            f"{said}; start elsewhere (q0), slow or shrink the reference, lock it (--lock {robot.joint_names[i]}), "
            "or turn saturation off (--no-saturation)"
        )


#: A joint whose gravity load alone is over its effort limit and whose range spans at most this
#: [m or rad] looks passive (tiago's suspension: +-5 mm, 100 N for 116 N of gravity).
PASSIVE_RANGE = 0.05
#: Words in a joint's name that mark it passive.
PASSIVE_WORDS = ("suspension", "spring", "passive", "damper", "shock")


def passive_looking(robot: Any, grav: np.ndarray, lim: np.ndarray) -> list[str]:
    """The joints whose gravity load ``grav`` alone is over their effort limit ``lim`` and whose
    range spans at most :data:`PASSIVE_RANGE` or whose name says passive (:data:`PASSIVE_WORDS`)."""
    span = robot.upper_limits_urdf() - robot.lower_limits_urdf()
    return [
        j.name
        for k, j in enumerate(robot.joints)
        if grav[k] > lim[k] and (span[k] <= PASSIVE_RANGE or any(w in j.name.lower() for w in PASSIVE_WORDS))
    ]


def _listed(names: list[str]) -> str:
    return f"joint {names[0]!r}" if len(names) == 1 else "joints " + ", ".join(repr(n) for n in names)


def evaluate(
    plant: Plant,
    controller: Controller,
    reference: Reference | None = None,
    *,
    t: float,
    q: Any,
    dq: Any,
    z: Any = None,
    tau_prev: Any = None,
) -> dict[str, np.ndarray]:
    """The controller's output and the plant's response at one state, by the simulator's kernel.

    Args:
        plant, controller, reference: As for :func:`simulate`.
        t: Time [s].
        q, dq: Joint state (n,).
        z: Controller state (default: its initial state at q, dq).
        tau_prev: The held torque X_tau reads with ``tau_feedback="previous-step"`` (default 0).

    Returns:
        A dict with ``tau``, ``dtau`` (D(tau)), ``e1``, ``e2``, ``barrier`` (the term
        e1/(b^2 - e1^2) or e1), ``qd``, ``dqd``, ``fdis``, ``ddq`` (the plant's q''), ``zdot``,
        ``alpha`` and ``dalpha`` (alpha, alpha'), and ``ka``, ``kb`` (the bounds -k_a < e1 < k_b).
    """
    reference = Sinusoid.paper() if reference is None else reference
    controller = _for_run(plant, controller, reference, max(float(t), 1.0))
    if isinstance(controller, Controller):
        controller = _for_start(controller, plant.robot, reference, None)
    n = plant.n
    q = per_joint("q", q, n)
    dq = per_joint("dq", dq, n)
    system = build_system(plant, controller, reference, duration=max(float(t), 1.0))
    work = system.work
    nz = system.nz
    work.y0[:n], work.y0[n : 2 * n] = q, dq
    work.y0[2 * n :] = controller.initial_state(n, q, dq) if z is None else np.asarray(z, dtype=float)
    if tau_prev is not None:
        work.tau_hold[:] = per_joint("tau_prev", tau_prev, n)
    if reference.kind == REF_EXTERNAL:
        system.external[:] = np.array(reference(float(t), n))
    robot = plant.robot
    controller.check_interface()
    law, _ = bind_law(controller, robot, system, 1e-4)
    flag = law(0, float(t), 1e-4, np.zeros(n))
    if flag & K.OUTSIDE_BARRIER:
        e1 = q - reference(float(t), n)[0]
        ka, kb = work.row("ka"), work.row("kb")
        raise ConfigurationError(
            f"e1 = {e1.tolist()} is outside the barrier's domain -k_a < e1 < k_b, k_a = {ka.tolist()}, k_b = {kb.tolist()}"
            if getattr(controller.barrier, "time_varying", False)
            else f"e1 = {e1.tolist()} is outside the barrier's domain |e1| < b = {controller.bound(n).tolist()}"
        )
    out = {name: work.row(name).copy() for name in ("tau", "dtau", "e1", "e2", "qd", "dqd", "fdis", "ka", "kb")}
    out["alpha"], out["dalpha"] = work.alpha.copy(), work.dalpha.copy()
    out["barrier"] = work.row("bar").copy()
    truth = plant.true_robot
    out["ddq"] = np.array(truth.aba(truth.model, truth.data, work.qp, dq, work.u))
    out["zdot"] = work.k[0, 2 * n : 2 * n + nz].copy()
    return out


def simulate(
    plant: Plant,
    controller: Controller,
    reference: Reference | None = None,
    *,
    duration: float,
    integrator: str = "adaptive",
    dt: float = 1e-4,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    min_step: float = MIN_STEP,
    max_steps: int = MAX_STEPS,
    q0: Any = None,
    dq0: Any = None,
    record_every: int | None = None,
    progress: Callable[[float, float], None] | None = None,
    stop_on_violation: bool | None = None,
    metadata: dict[str, Any] | None = None,
) -> SimulationResult:
    """Simulate the closed loop, with an error-controlled Dormand-Prince 5(4) or fixed-step RK4.

    The state is y = [q, q', z] (z: the controller's weights, observer and torque filter).
    Each stage runs one compiled kernel (reference, controller, deadzone, disturbance) and
    Pinocchio's ABA (plus the model terms a model-based law needs).

    Integrators (``integrator``):

    * ``"adaptive"`` (default): Dormand-Prince 5(4) with its embedded error estimate in the
      max norm, err = max_j |y5_j - y4_j| / (atol + rtol max(|y0_j|, |y5_j|)), and Hairer's
      PI step-size controller (DOPRI5: safety 0.9, beta 0.04, growth per step in [0.2, 10]).
      Records between steps come from Hairer's continuous extension (dense output, 4th order),
      so the record interval does not shorten the steps; steps land on the hold boundaries of
      the disturbance noise and on the duration, and never exceed 0.9 times the method's
      stability limit on the observer's fastest pole; ``dt`` is the first step tried.
    * ``"rk4"``: classic RK4 with the fixed step ``dt``.

    A stage that leaves the barrier's domain (|e1_i| >= b_i) or turns non-finite is a
    numerical event, not a violation: the adaptive integrator rejects the step and retries it
    4 times shorter (status ``"step_too_small"`` below ``min_step``); RK4 ends with
    ``"step_failed"``. Only an accepted state with |e1_i| >= b_i is ``"constraint_violated"``.

    Args:
        plant: The :class:`Plant`.
        controller: Any controller of :mod:`nlinkbln.controllers`.
        reference: Desired trajectory (default: the paper's 0.1 sin(0.5 t) on every joint).
        duration: Simulated time [s], > 0.
        integrator: ``"adaptive"`` or ``"rk4"``.
        dt: RK4's step, or the adaptive integrator's first step [s], > 0.
        rtol, atol: Relative and absolute tolerances of the adaptive integrator.
        min_step: The adaptive integrator's smallest step [s].
        max_steps: The adaptive integrator's largest number of steps, accepted and rejected
            (a run that needs more ends with ``"max_steps_reached"``, naming the state that limits
            the step, instead of running for hours).
        q0: Initial joint positions (default: q_d(0)).
        dq0: Initial joint velocities (default: 0, as in the paper).
        record_every: Keep every k-th RK4 step; adaptive: a sample every k dt seconds
            (default: every 1 ms for both).
        progress: Called as ``progress(t, duration)`` about every 1 % of the run.
        stop_on_violation: None (default): a constrained controller stops when |e1_i| reaches
            b_i (its barrier is undefined beyond), an unconstrained one runs on and records the
            violation. True: unconstrained controllers stop too, at the first recorded sample
            with |e1_i| >= b_i, and a velocity-limited one (``velocity_limits``) at the first
            recorded |q'_i| >= v_max,i (``"velocity_limit_exceeded"``; without it the summary's
            ``velocity_limit_exceeded`` reports it). False is refused for a constrained controller.
        metadata: Extra entries stored in the result's configuration.

    Returns:
        A :class:`SimulationResult`; its ``status`` is one of :data:`~nlinkbln.result.STATUSES`
        (``"completed"``, ``"constraint_violated"``, ``"diverged"``, ``"step_too_small"``,
        ``"step_failed"``, ``"max_steps_reached"``, ``"velocity_limit_exceeded"``, ``"interrupted"``), its ``message`` says why a run ended early and
        names the joint, and the data computed up to then is kept.

    Raises:
        ConfigurationError: Bad duration, dt, tolerances, initial state, or a start outside the bound.
    """
    controller = _for_run(plant, controller, reference, duration)
    reference, duration, dt, q0, dq0, record_every = validate_run(
        plant, controller, reference, duration=duration, dt=dt, q0=q0, dq0=dq0, record_every=record_every,
        integrator=integrator,
    )  # fmt: skip
    controller = _for_start(controller, plant.robot, reference, q0)
    rtol, atol, min_step = _solver_settings(controller, rtol, atol, min_step, max_steps, stop_on_violation)
    system = _initial_system(plant, controller, reference, duration, integrator, q0, dq0)
    loop = Loop(plant, controller, reference, system, dt, progress, duration)
    loop.stop_unconstrained = bool(stop_on_violation) and not controller.constrained
    if integrator == "adaptive":
        warn_slow_run(plant, controller, q0, duration, native=loop.native)
    t_start, compiled_before = time.perf_counter(), compile_seconds()
    rec, (status, t_stop, message) = _integrate(
        loop, plant, reference, integrator, duration, dt, record_every, rtol, atol, min_step, int(max_steps)
    )
    compiling = compile_seconds() - compiled_before
    wall = time.perf_counter() - t_start - compiling
    config = _run_config(
        plant, controller, reference, duration=duration, integrator=integrator, dt=dt, q0=q0, dq0=dq0,
        record_every=record_every, stop_on_violation=stop_on_violation, rtol=rtol, atol=atol, min_step=min_step,
        max_steps=int(max_steps), metadata=metadata,
    )  # fmt: skip
    result = _result(rec, loop, status, t_stop, message, config, wall, compiling)
    return result.stopped_at_velocity_limit() if stop_on_violation else result


def _result(
    rec: Recorder, loop: Loop, status: str, t_stop: float, message: str, config: dict[str, Any], wall: float,
    compiling: float,
) -> SimulationResult:  # fmt: skip
    """The run's :class:`SimulationResult`: the records, how it ended, its configuration and its costs
    (``wall``: the seconds the loop ran, numba's compilation left out; ``compiling``: that compilation)."""
    robot, controller, n = loop.robot, loop.controller, loop.n
    return rec.result(
        status=status,
        t_end=t_stop,
        message=message,
        config=config,
        bound=controller.bound(n),
        constrained=controller.constrained,
        joint_names=list(robot.joint_names),
        wall_seconds=wall,
        compile_seconds=compiling,
        steps=loop.accepted,
        rejected_steps=loop.rejected,
        versions={
            **package_versions(),
            "stages": "native" if loop.native else "python",
            "tableau": _TABLEAUS[loop.work.integrator],
        },
        z_final=loop.work.y0[2 * n :].copy(),
    )


def _solver_settings(
    controller: Controller, rtol: Any, atol: Any, min_step: Any, max_steps: Any, stop_on_violation: bool | None
) -> tuple[float, float, float]:
    """Check the integrator's settings and ``stop_on_violation`` (one line each); (rtol, atol, min_step)."""
    rtol, atol, min_step = (positive_scalar(k, v) for k, v in (("rtol", rtol), ("atol", atol), ("min_step", min_step)))
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ConfigurationError(f"max_steps must be a whole number >= 1, got {max_steps!r}")
    if stop_on_violation is False and controller.constrained:
        raise ConfigurationError(
            "stop_on_violation=False needs an unconstrained controller: the log barrier is undefined at "
            "|e1| >= b; use controller.unconstrained() to run past the bound"
        )
    return rtol, atol, min_step


def _initial_system(
    plant: Plant, controller: Controller, reference: Reference, duration: float, integrator: str,
    q0: np.ndarray, dq0: np.ndarray,
) -> Any:  # fmt: skip
    """The run's compiled system (:func:`build_system`) with its state y = [q0, dq0, z0]."""
    n = plant.robot.n
    system = build_system(
        plant, controller, reference, duration=duration,
        integrator=_integrator_code(plant, integrator, q0),
    )  # fmt: skip
    y0 = system.work.y0
    y0[:n] = q0
    y0[n : 2 * n] = dq0
    y0[2 * n :] = controller.initial_state(n, q0, dq0)
    return system


#: the tableau a result's versions name (``versions["tableau"]``), by the workspace's integrator code
_TABLEAUS = {K.INTEG_RK4: "rk4", K.INTEG_DOPRI5: "dopri5", K.INTEG_ARK: "ark4(3)6l[2]sa"}


def _integrator_code(plant: Plant, integrator: str, q0: np.ndarray) -> int:
    """The workspace's tableau: RK4, Dormand-Prince, or for an adaptive run whose URDF damping is
    stiff (:func:`~nlinkbln._cost.stiff_damping`) the additive pair with the velocity implicit (which
    the loop turns back to Dormand-Prince when the closed loop's own velocity Jacobian is not stiff:
    :meth:`~nlinkbln._loop.Loop._velocity_stiff`)."""
    if integrator != "adaptive":
        return K.INTEG_RK4
    return K.INTEG_ARK if stiff_damping(plant, q0) else K.INTEG_DOPRI5


def _integrate(
    loop: Loop, plant: Plant, reference: Reference, integrator: str, duration: float, dt: float,
    record_every: int, rtol: float, atol: float, min_step: float, max_steps: int,
) -> tuple[Recorder, tuple[str, float, str]]:  # fmt: skip
    """Run the loop of ``integrator`` into a recorder sized for the run: (recorder, (status, t, message))."""
    n, nz, controller = loop.n, loop.system.nz, loop.controller
    if integrator == "rk4":
        nsteps = int(math.ceil(duration / dt - 1e-9))
        rec = Recorder(nsteps // record_every + 2, n, nz, controller)
        return rec, loop.run_rk4(nsteps, record_every, rec)
    record_dt = record_every * dt
    rec = Recorder(int(math.ceil(duration / record_dt - 1e-9)) + 2, n, nz, controller)
    hmax = max_step(plant, controller, reference, record_dt)
    return rec, loop.run_adaptive(record_dt, hmax, rtol, atol, min_step, max_steps, rec)


def _run_config(
    plant: Plant, controller: Controller, reference: Reference, *, metadata: dict[str, Any] | None, **settings: Any
) -> dict[str, Any]:
    """The configuration a result stores (plant, controller, reference, the run's settings, ``metadata``)."""
    plain_ref = (
        to_plain(reference)
        if not isinstance(reference, FunctionReference)
        else {"type": "FunctionReference", "fn": repr(reference.fn)}
    )
    s = settings
    return {
        "plant": plant.config(),
        "controller": to_plain(controller),
        "reference": plain_ref,
        "duration": s["duration"],
        "integrator": s["integrator"],
        "dt": s["dt"],
        "q0": s["q0"].tolist(),
        "dq0": s["dq0"].tolist(),
        "record_every": s["record_every"],
        "joint_kinds": [j.kind for j in plant.robot.joints],
        "stop_on_violation": s["stop_on_violation"],
        "rtol": s["rtol"],
        "atol": s["atol"],
        "min_step": s["min_step"],
        "max_steps": s["max_steps"],
        **_velocity_limit_config(plant.robot, controller),
        **(metadata or {}),
    }


def _velocity_limit_config(robot: Any, controller: Controller) -> dict[str, Any]:
    """A velocity-limited run's v_max per joint (None where none), for its result to judge |q'| by."""
    if not getattr(controller, "velocity_limits", False):
        return {}
    v = [j.velocity_limit for j in robot.joints]
    return {"velocity_limit": [float(x) if x is not None and math.isfinite(x) and x > 0 else None for x in v]}


def max_step(plant: Plant, controller: Controller, reference: Reference, record_dt: float) -> float:
    """The adaptive integrator's largest step [s].

    The smallest of: the hold time of the disturbance noise (when there is noise: it is
    piecewise constant, and steps land on its boundaries); a tenth of the reference's shortest
    period; and 0.9 times Dormand-Prince's stability limit (3.3 on the negative real axis) over
    the controller's fastest internal mode (the observer's fastest pole), so that the error
    controller does not hunt at the edge of stability. The record interval does not limit it:
    records between steps come from the continuous extension (``record_dt`` is kept for the
    callers' signature).
    """
    h = math.inf
    dist = plant.disturbance
    if dist.noise_std > 0:
        h = min(h, dist.noise_dt)
    h = min(h, 0.1 * _shortest_period(reference))
    rate, _ = controller.fastest_mode()
    if rate > 0:
        h = min(h, 0.9 * DOPRI5_STABILITY / rate)
    return h


def _shortest_period(reference: Reference) -> float:
    """The shortest period of a sinusoidal reference, the shortest segment of a quintic [s]; else inf."""
    if isinstance(reference, Sinusoid):
        om = np.abs(np.asarray(reference.frequency, dtype=float))
        return 2 * math.pi / float(om.max()) if np.any(om > 0) else math.inf
    if isinstance(reference, Quintic):
        return float(np.min(np.diff(np.asarray(reference.times, dtype=float))))
    return math.inf
