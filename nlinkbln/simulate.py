"""Fixed-step RK4 simulation of plant + controller over y = [q, q', z]."""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from . import _integrate as K
from ._checks import per_joint, positive_scalar
from ._numba_cache import announce_compilation
from ._records import RecordProxy
from ._serial import to_plain
from ._system import System, build_system
from .controllers.base import Controller, GainWarning
from .exceptions import ConfigurationError
from .plant import Plant
from .result import SimulationResult, package_versions
from .trajectory import REF_EXTERNAL, FunctionReference, Quintic, Reference, Sinusoid

__all__ = ["INTEGRATORS", "build_system", "evaluate", "max_step", "model_terms", "simulate", "validate_run"]

DIVERGENCE_Q = K.DIVERGENCE_Q
#: The integrators of :func:`simulate`.
INTEGRATORS = ("adaptive", "rk4")
#: Default tolerances of the adaptive integrator, and its smallest step [s].
DEFAULT_RTOL, DEFAULT_ATOL, MIN_STEP, MAX_STEPS = 1e-6, 1e-8, 1e-9, 4_000_000
#: Dormand-Prince 5(4)'s and classic RK4's stability limits on the negative real axis (|h lambda|).
DOPRI5_STABILITY = 3.3
RK4_STABILITY = 2.78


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

    Returns:
        (reference, duration, dt, q0, dq0, record_every) with the defaults filled in.
    """
    if not isinstance(plant, Plant):
        raise ConfigurationError(f"plant must be a Plant, got {type(plant).__name__}")
    if not isinstance(controller, Controller):
        raise ConfigurationError(
            f"controller must be a Controller (ModelBased, StateFeedback, ...), got {type(controller).__name__}"
        )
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
    robot = plant.robot
    n = robot.n
    qd0, _ = reference.start(n)
    q0 = qd0.copy() if q0 is None else per_joint("q0", q0, n)
    dq0 = np.zeros(n) if dq0 is None else per_joint("dq0", dq0, n)
    bound = controller.bound(n)
    e10 = q0 - qd0
    if controller.constrained and np.any(np.abs(e10) >= bound):
        i = int(np.argmax(np.abs(e10) / bound))
        raise ConfigurationError(
            f"initial error |e1| = {abs(e10[i]):.4g} on joint {robot.joint_names[i]!r} is not below the bound "
            f"b = {bound[i]:.4g}; the barrier needs |q0 - q_d(0)| < b (start on the reference or raise b)"
        )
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
    _check_feasible(plant, reference, q0, duration)
    if record_every is None:
        record_every = max(1, int(round(1e-3 / dt)))
    if int(record_every) < 1:
        raise ConfigurationError(f"record_every must be >= 1, got {record_every}")
    record_every = int(record_every)

    with warnings.catch_warnings():  # the run itself warns about gains, once
        warnings.simplefilter("ignore", GainWarning)
        build_system(plant, controller, reference, duration=duration)  # gains, networks, lengths
    return reference, duration, dt, q0, dq0, record_every


def model_terms(terms: str, model: Any, data: Any, qp: np.ndarray, dq: np.ndarray, dal: np.ndarray) -> tuple:
    """(R, C) that a controller's ``finish`` kernel takes, for its ``terms``: "gravity" gets
    (G(q), 0), "rnea+coriolis" (RNEA(q, q', alpha') = M alpha' + C q' + G, the Coriolis matrix).

    The integration loop binds the same Pinocchio calls inline (it is the hot path).
    """
    if terms == "gravity":
        return pin.computeGeneralizedGravity(model, data, qp), np.zeros((dq.size, dq.size))
    return pin.rnea(model, data, qp, dq, dal), pin.computeCoriolisMatrix(model, data, qp, dq)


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
        raise ConfigurationError(
            f"joint {robot.joint_names[i]!r} needs {need[i]:.4g} N m (gravity {grav[i]:.4g} at q0 + reference "
            f"acceleration {acc[i]:.4g}) but its effort limit is {lim[i]:.4g}; start elsewhere (q0), slow or shrink "
            "the reference, or turn saturation off (--no-saturation)"
        )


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
        e1/(b^2 - e1^2) or e1), ``qd``, ``dqd``, ``fdis``, ``ddq`` (the plant's q'') and ``zdot``.
    """
    reference = Sinusoid.paper() if reference is None else reference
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
    kernels = controller.kernels
    if controller.terms == "none":
        flag = kernels[0](0, float(t), 1e-4, system.record, system.law, np.zeros(n))
    else:
        flag = kernels[0](0, float(t), 1e-4, system.record, system.law, np.zeros(n))
        R, C = model_terms(controller.terms, robot.model, robot.data, work.qp, dq, work.dalpha)
        flag |= kernels[1](0, float(t), 1e-4, system.record, system.law, R, C)
    if flag & K.OUTSIDE_BARRIER:
        e1 = q - reference(float(t), n)[0]
        raise ConfigurationError(
            f"e1 = {e1.tolist()} is outside the barrier's domain |e1| < b = {controller.bound(n).tolist()}"
        )
    out = {name: work.row(name).copy() for name in ("tau", "dtau", "e1", "e2", "qd", "dqd", "fdis")}
    out["barrier"] = work.row("bar").copy()
    out["ddq"] = pin.aba(plant.true_robot.model, plant.true_robot.data, work.qp, dq, work.u).copy()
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
      PI step-size controller (DOPRI5: safety 0.9, beta 0.04, growth per step in [0.2, 10]). Steps
      land exactly on the record times and on the hold boundaries of the disturbance noise,
      and never exceed 0.9 times the method's stability limit on the observer's fastest pole.
      ``dt`` is the first step tried.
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
            (a run that needs more ends with ``"step_too_small"``, naming the state that limits
            the step, instead of running for hours).
        q0: Initial joint positions (default: q_d(0)).
        dq0: Initial joint velocities (default: 0, as in the paper).
        record_every: Keep every k-th RK4 step; adaptive: a sample every k dt seconds
            (default: every 1 ms for both).
        progress: Called as ``progress(t, duration)`` about every 1 % of the run.
        stop_on_violation: None (default): a constrained controller stops when |e1_i| reaches
            b_i (its barrier is undefined beyond), an unconstrained one runs on and records the
            violation. True: unconstrained controllers stop too, at the first recorded sample
            with |e1_i| >= b_i. False is refused for a constrained controller.
        metadata: Extra entries stored in the result's configuration.

    Returns:
        A :class:`SimulationResult`; its ``status`` is one of :data:`~nlinkbln.result.STATUSES`
        (``"completed"``, ``"constraint_violated"``, ``"diverged"``, ``"step_too_small"``,
        ``"step_failed"``, ``"interrupted"``), its ``message`` says why a run ended early and
        names the joint, and the data computed up to then is kept.

    Raises:
        ConfigurationError: Bad duration, dt, tolerances, initial state, or a start outside the bound.
    """
    reference, duration, dt, q0, dq0, record_every = validate_run(
        plant,
        controller,
        reference,
        duration=duration,
        dt=dt,
        q0=q0,
        dq0=dq0,
        record_every=record_every,
        integrator=integrator,
    )
    rtol, atol, min_step = (positive_scalar(k, v) for k, v in (("rtol", rtol), ("atol", atol), ("min_step", min_step)))
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ConfigurationError(f"max_steps must be a whole number >= 1, got {max_steps!r}")
    if stop_on_violation is False and controller.constrained:
        raise ConfigurationError(
            "stop_on_violation=False needs an unconstrained controller: the log barrier is undefined at "
            "|e1| >= b; use controller.unconstrained() to run past the bound"
        )
    robot = plant.robot
    n = robot.n
    bound = controller.bound(n)
    system = build_system(
        plant, controller, reference, duration=duration,
        integrator=K.INTEG_DOPRI5 if integrator == "adaptive" else K.INTEG_RK4,
    )  # fmt: skip
    nz = system.nz
    y0 = system.work.y0
    y0[:n] = q0
    y0[n : 2 * n] = dq0
    y0[2 * n :] = controller.initial_state(n, q0, dq0)

    loop = _Loop(plant, controller, reference, system, dt, progress, duration)
    loop.stop_unconstrained = bool(stop_on_violation) and not controller.constrained
    t_start = time.perf_counter()
    if integrator == "rk4":
        nsteps = int(math.ceil(duration / dt - 1e-9))
        rec = _Recorder(nsteps // record_every + 2, n, nz, controller)
        status, t_stop, message = loop.run_rk4(nsteps, record_every, rec)
    else:
        record_dt = record_every * dt
        rec = _Recorder(int(math.ceil(duration / record_dt - 1e-9)) + 2, n, nz, controller)
        hmax = max_step(plant, controller, reference, record_dt)
        status, t_stop, message = loop.run_adaptive(record_dt, hmax, rtol, atol, min_step, int(max_steps), rec)
    wall = time.perf_counter() - t_start

    config = {
        "plant": plant.config(),
        "controller": to_plain(controller),
        "reference": to_plain(reference)
        if not isinstance(reference, FunctionReference)
        else {"type": "FunctionReference", "fn": repr(reference.fn)},
        "duration": duration,
        "integrator": integrator,
        "dt": dt,
        "q0": q0.tolist(),
        "dq0": dq0.tolist(),
        "record_every": record_every,
        "joint_kinds": [j.kind for j in robot.joints],
        "stop_on_violation": stop_on_violation,
        **({"rtol": rtol, "atol": atol, "min_step": min_step} if integrator == "adaptive" else {}),
        **(metadata or {}),
    }
    return rec.result(
        status=status,
        t_end=t_stop,
        message=message,
        config=config,
        bound=bound,
        constrained=controller.constrained,
        joint_names=list(robot.joint_names),
        wall_seconds=wall,
        steps=loop.accepted,
        rejected_steps=loop.rejected,
        versions=package_versions(),
        z_final=y0[2 * n :].copy(),
    )


def max_step(plant: Plant, controller: Controller, reference: Reference, record_dt: float) -> float:
    """The adaptive integrator's largest step [s].

    The smallest of: the record interval; the hold time of the disturbance noise (when there
    is noise: it is piecewise constant, and steps land on its boundaries); a tenth of the
    reference's shortest period; and 0.9 times Dormand-Prince's stability limit (3.3 on the
    negative real axis) over the controller's fastest internal mode (the observer's fastest
    pole), so that the error controller does not hunt at the edge of stability.
    """
    h = record_dt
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


class _Recorder:
    """Preallocated arrays for every k-th step."""

    def __init__(self, m: int, n: int, nz: int, controller: Controller) -> None:
        self.n = n
        self.k = 0
        self.t = np.zeros(m)
        self.y = np.zeros((m, 2 * n))
        self.out = np.zeros((m, len(K.OUTPUTS), n))
        self.blocks = controller.weight_blocks(n)
        self.wn = np.zeros((m, len(self.blocks)))

    def add(self, t: float, work: K.Workspace, *, finite_only: bool = False) -> None:
        k, n = self.k, self.n
        y0 = work.y0
        if finite_only and not (np.all(np.isfinite(y0[: 2 * n])) and np.all(np.isfinite(work.rec))):
            return  # a diverged run keeps its finite samples only: no NaN in a result
        self.t[k] = t
        self.y[k] = y0[: 2 * n]
        self.out[k] = work.rec
        z = y0[2 * n :]
        for b, (_, sl) in enumerate(self.blocks):
            self.wn[k, b] = np.linalg.norm(z[sl])
        self.k += 1

    def result(self, **kw: Any) -> SimulationResult:
        m, n = self.k, self.n
        a = {name: self.out[:m, j].copy() for j, name in enumerate(K.OUTPUTS)}
        return SimulationResult(
            t=self.t[:m].copy(),
            q=self.y[:m, :n].copy(),
            dq=self.y[:m, n:].copy(),
            qd=a["qd"],
            dqd=a["dqd"],
            e1=a["e1"],
            e2=a["e2"],
            tau=a["tau"],
            dtau=a["dtau"],
            fdis=a["fdis"],
            dq_hat=a["x2"],
            weight_norms=self.wn[:m].copy(),
            weight_names=[name for name, _ in self.blocks],
            **kw,
        )


def _entry_point(kernel: Any, args: tuple[Any, ...]) -> Any:
    """The compiled function behind a numba dispatcher, for the types of ``args``.

    Calling it skips numba's per-call type and layout dispatch (about 0.2 us of the 1.4 us a
    stage call costs), so the checks it skips are made here, once: ``args`` must be the very
    records and arrays (or ones of the same kind as those) the loop passes, and each array must
    be C-contiguous float64 or int64, since the entry point reads raw memory in that layout.
    Falls back to the dispatcher if numba's internals differ.

    Raises:
        ConfigurationError: An argument is not a record, a C-contiguous float64/int64 array or a scalar.
    """
    from numba import typeof

    for k, a in enumerate(args):
        if isinstance(a, RecordProxy):
            continue
        if isinstance(a, np.ndarray):
            if a.dtype not in (np.float64, np.int64) or not a.flags.c_contiguous:
                raise ConfigurationError(
                    f"argument {k} of kernel {kernel.__name__} is a {a.dtype} array with "
                    f"{'C' if a.flags.c_contiguous else 'non-C'} layout; expected C-contiguous float64 or int64"
                )
        elif not isinstance(a, (int, float)):
            raise ConfigurationError(
                f"argument {k} of kernel {kernel.__name__} is a {type(a).__name__}, not a record, array or number"
            )
    sig = tuple(typeof(a) for a in args)
    done = announce_compilation()
    kernel.compile(sig)
    done()
    try:
        return kernel.overloads[sig].entry_point
    except (AttributeError, KeyError):  # pragma: no cover - depends on numba internals
        return kernel


class _Loop:
    """The integration loops, written once for every controller.

    Holds the pre-bound kernel entry points and Pinocchio calls of one run; ``stage(s, t, h,
    ddq)`` runs stage s of a step of length h from t (kernel, model terms, ABA) and returns
    (flag, q''). The RK4 loop inlines the RBF stages (its hot path); the adaptive loop calls
    ``stage``.
    """

    def __init__(
        self,
        plant: Plant,
        controller: Controller,
        reference: Reference,
        system: System,
        dt: float,
        progress: Callable[[float, float], None] | None,
        duration: float,
    ) -> None:
        robot = plant.robot
        self.robot, self.controller, self.reference = robot, controller, reference
        self.system = system
        self.work = work = system.work
        sysrec, law = system.record, system.law
        self.dt, self.duration, self.progress = dt, duration, progress
        self.n = n = robot.n
        self.accepted = 0
        self.rejected = 0
        self.stop_unconstrained = False
        model, data = robot.model, robot.data  # the nominal model: the law's M, C, G
        truth = plant.true_robot  # the plant's (its inertias off by the model error, if any)
        pmodel, pdata = truth.model, truth.data
        self.qp = qp = work.qp
        self.dqs = dqs = work.ys[n : 2 * n]
        self.u = u = work.u
        self.e1_row = work.row("e1", recorded=False)
        self.aux_e1 = work.row("e1")
        self.bound = controller.bound(n)
        self.noise_dt = plant.disturbance.noise_dt if plant.disturbance.noise_std > 0 else 0.0
        refbuf = system.external
        external = reference.kind == REF_EXTERNAL
        terms = controller.terms
        aba = pin.aba
        rnea, cor, grav = pin.rnea, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
        no_c = np.zeros((n, n))
        dal = work.dalpha
        # the arrays Pinocchio returns in the loop, checked once against the compiled signatures
        q_pin, dq0 = qp.copy(), dqs.copy()
        ddq0 = aba(pmodel, pdata, q_pin, dq0, u.copy())
        R0 = rnea(model, data, q_pin, dq0, dq0)
        C0 = cor(model, data, q_pin, dq0)
        first = _entry_point(controller.kernels[0], (0, 0.0, dt, sysrec, law, ddq0))
        if terms != "none":
            finish = _entry_point(controller.kernels[1], (0, 0.0, dt, sysrec, law, R0, C0))
        self.first = first
        self.sysrec, self.law = sysrec, law
        self.fast = not external and terms == "none"
        FINISH = K.RK4_FINISH

        def stage(s: int, t: float, h: float, ddq: np.ndarray) -> tuple[int, np.ndarray]:
            """Stage s of the step [t, t + h]: kernel(s), the terms, ABA; (flag, q'')."""
            if external:
                refbuf[:] = np.array(reference(t + K.stage_c(work.record, 0 if s == FINISH else s) * h, n))
            flag = first(s, t, h, sysrec, law, ddq)
            if terms != "none":
                s = 0 if s == FINISH else s
                if terms == "gravity":
                    flag |= finish(s, t, h, sysrec, law, grav(model, data, qp), no_c)
                else:
                    flag |= finish(s, t, h, sysrec, law, rnea(model, data, qp, dqs, dal), cor(model, data, qp, dqs))
            return flag, aba(pmodel, pdata, qp, dqs, u)

        self.stage = stage
        self.aba = aba
        self.model, self.data = pmodel, pdata  # the loops' own ABA calls integrate the true plant

    # ------------------------------------------------------------ diagnostics
    def _worst_joint(self, e1: np.ndarray) -> tuple[str, float]:
        """(joint name, |e1|/b) of the joint closest to (or past) its bound."""
        r = np.abs(e1) / self.bound
        i = int(np.nanargmax(np.where(np.isfinite(r), r, np.inf)))
        return self.robot.joint_names[i], float(r[i])

    def _component_joint(self, j: int) -> str:
        """The joint (and what) state component j belongs to."""
        n = self.n
        names = self.robot.joint_names
        if j < n:
            return f"q of joint {names[j]!r}"
        if j < 2 * n:
            return f"q' of joint {names[j - n]!r}"
        i = int(self.controller.state_joints(n)[j - 2 * n])
        return f"the controller state of joint {names[i]!r}"

    def _violated_unconstrained(self) -> bool:
        return self.stop_unconstrained and bool(np.any(np.abs(self.aux_e1) >= self.bound))

    # ------------------------------------------------------------------- RK4
    def run_rk4(self, nsteps: int, record_every: int, rec: _Recorder) -> tuple[str, float, str]:
        """Fixed-step RK4 (the hot path: one kernel and one ABA call per stage)."""
        work, sysrec, law, dt = self.work, self.sysrec, self.law, self.dt
        model, data, qp, dqs, u, aba = self.model, self.data, self.qp, self.dqs, self.u, self.aba
        stage, fast, progress, duration = self.stage, self.fast, self.progress, self.duration
        kernel: Any = self.first if fast else None
        n = self.n
        status, message = "completed", ""
        t = 0.0
        ddq = np.zeros(n)
        # progress reports land on recorded steps, so the per-step fast path tests one condition
        report = max(record_every, (nsteps // 100) // record_every * record_every)
        OUT, NONF, FINISH = K.OUTSIDE_BARRIER, K.NONFINITE, K.RK4_FINISH
        fatal = NONF | (OUT if self.controller.constrained else 0)
        failed_stage = 0
        try:
            for j in range(nsteps + 1):
                t = j * dt
                if fast:
                    flag = kernel(FINISH if j else 0, t, dt, sysrec, law, ddq)
                    ddq = aba(model, data, qp, dqs, u)
                else:
                    flag, ddq = stage(FINISH if j else 0, t, dt, ddq)
                recorded = j % record_every == 0 or j == nsteps or bool(flag & fatal)
                if recorded:
                    rec.add(t, work, finite_only=bool(flag & NONF))
                    self.accepted = j
                    if self._violated_unconstrained():
                        flag |= OUT
                        break
                if flag & fatal or j == nsteps:
                    break
                if progress is not None and j % report == 0:
                    progress(t, duration)
                ddq_s0 = ddq
                if fast:
                    f1 = kernel(1, t, dt, sysrec, law, ddq)
                    ddq = aba(model, data, qp, dqs, u)
                    f2 = kernel(2, t, dt, sysrec, law, ddq)
                    ddq = aba(model, data, qp, dqs, u)
                    f3 = kernel(3, t, dt, sysrec, law, ddq)
                    ddq = aba(model, data, qp, dqs, u)
                else:
                    f1, ddq = stage(1, t, dt, ddq)
                    f2, ddq = stage(2, t, dt, ddq)
                    f3, ddq = stage(3, t, dt, ddq)
                inner = (f1 | f2 | f3) & fatal
                if inner:
                    # a stage of step j left the barrier's domain or overflowed: a numerical
                    # failure of the step, not of the system; the run ends at the step's start
                    failed_stage = 1 if f1 & fatal else (2 if f2 & fatal else 3)
                    flag = inner
                    ddq = ddq_s0
                    for st in range(1, failed_stage + 1):  # again, to read the failing stage's e1
                        _, ddq = stage(st, t, dt, ddq)
                    if not recorded:
                        rec.add(t, work)
                    self.accepted = j
                    break
            if failed_stage:
                status = "step_failed"
                if flag & OUT:
                    joint, ratio = self._worst_joint(self.e1_row)
                    why = f"RK4 stage {failed_stage} put joint {joint!r} outside the barrier (|e1| = {ratio:.3g} b)"
                else:
                    why = f"RK4 stage {failed_stage} overflowed (non-finite or beyond the divergence limits)"
                message = (
                    f"the step from t = {t:.6g} s failed: {why} while the accepted state is inside; "
                    f"use a smaller dt than {dt:g} s or the adaptive integrator"
                )
            elif flag & OUT:
                joint, ratio = self._worst_joint(self.aux_e1)
                status = "constraint_violated"
                message = f"|e1| reached the bound on joint {joint!r} ({ratio:.4g} b) at t = {t:.6g} s"
            elif flag & NONF:
                status = "diverged"
                message = (
                    f"the state diverged (non-finite, |q| > {DIVERGENCE_Q:g} or |dq| > {K.DIVERGENCE_DQ:g}) "
                    f"at t = {t:.6g} s"
                )
        except KeyboardInterrupt:
            return self._interrupted(t, rec)
        if progress is not None:
            progress(min(t, duration), duration)
        return status, t, message

    def _interrupted(self, t: float, rec: _Recorder) -> tuple[str, float, str]:
        if rec.k == 0 or rec.t[rec.k - 1] != t:
            rec.add(t, self.work, finite_only=True)
        return "interrupted", t, f"interrupted by the user at t = {t:.6g} s"

    # -------------------------------------------------------------- adaptive
    def run_adaptive(
        self, record_dt: float, hmax: float, rtol: float, atol: float, hmin: float, max_steps: int, rec: _Recorder
    ) -> tuple[str, float, str]:
        """Dormand-Prince 5(4) with rejection at the barrier and steps landing on the record times."""
        work, wrec, stage = self.work, self.work.record, self.stage
        progress, duration = self.progress, self.duration
        OUT, NONF = K.OUTSIDE_BARRIER, K.NONFINITE
        bad_flags = NONF | (OUT if self.controller.constrained else 0)
        noise = self.noise_dt
        error, accept = K.dp_error, K.dp_accept
        t = 0.0
        h = min(self.dt, hmax)
        flag, ddq0 = stage(0, 0.0, h, np.zeros(self.n))
        rec.add(0.0, work, finite_only=bool(flag & NONF))
        if flag & NONF:
            return "diverged", 0.0, "the controller's output at t = 0 is not finite"
        k_rec = 1
        t_rec = record_dt
        next_report = duration / 100.0
        err_old = 1e-4
        last_reject = False
        status, message = "completed", ""
        comp = 0
        try:
            while t < duration * (1 - 1e-12):
                if self.accepted + self.rejected >= max_steps:
                    rec.add(t, work)
                    return (
                        "step_too_small",
                        t,
                        (
                            f"after {max_steps} steps the run reached only t = {t:.6g} s (mean step "
                            f"{t / max(self.accepted, 1):.3g} s); the step is limited by {self._component_joint(comp)}: "
                            "raise rtol/atol or look at that joint's gains, limits and inertia"
                        ),
                    )
                t_break = min(t_rec, duration)
                if noise:
                    t_break = min(t_break, (math.floor(t / noise + 1e-9) + 1) * noise)
                h = h_nat = min(h, hmax)
                landing = t + h >= t_break - 1e-12 * max(1.0, t_break)
                if landing:
                    h = t_break - t
                ddq = ddq0
                fail = 0
                for s in range(1, 7):
                    f, ddq = stage(s, t, h, ddq)
                    if f & bad_flags:
                        fail = s
                        flag = f
                        break
                if fail:
                    at_floor = h <= hmin * 1.000001
                    if fail == 6 and at_floor and not (flag & NONF):
                        e, _ = error(h, wrec, ddq, rtol, atol)
                        if e <= 1.0:  # an accurate step whose new state is outside: a real violation
                            accept(wrec)
                            t = t_break if landing else t + h
                            self.accepted += 1
                            rec.add(t, work)
                            joint, ratio = self._worst_joint(self.aux_e1)
                            return (
                                "constraint_violated",
                                t,
                                f"|e1| reached the bound on joint {joint!r} ({ratio:.4g} b) at t = {t:.6g} s",
                            )
                    self.rejected += 1
                    last_reject = True
                    if at_floor:
                        if flag & OUT:
                            joint, ratio = self._worst_joint(self.e1_row)
                            why = (
                                f"every step down to {hmin:g} s puts joint {joint!r} outside the barrier "
                                f"(|e1| = {ratio:.4g} b at a stage; the accepted state is inside): the error is being "
                                "driven into the bound; raise b, the gains or the effort limits, or slow the reference"
                            )
                        else:
                            why = f"every step down to {hmin:g} s overflows (non-finite): the closed loop is unstable"
                        return "step_too_small", t, f"at t = {t:.6g} s {why}"
                    h = max(0.25 * h, hmin)
                    continue
                err, comp = error(h, wrec, ddq, rtol, atol)
                if err <= 1.0:
                    flag = accept(wrec)
                    t = t_break if landing else t + h
                    ddq0 = ddq
                    self.accepted += 1
                    if flag & NONF:
                        rec.add(t, work, finite_only=True)
                        return (
                            "diverged",
                            t,
                            (
                                f"the state diverged (non-finite, |q| > {DIVERGENCE_Q:g} or |dq| > {K.DIVERGENCE_DQ:g}) "
                                f"at t = {t:.6g} s"
                            ),
                        )
                    if noise and landing and abs(t / noise - round(t / noise)) < 1e-9:
                        # a new noise sample starts here: stage 0 again (first-same-as-last would
                        # carry the last sample's slope into the new interval)
                        _, ddq0 = stage(0, t, h, ddq0)
                    if landing and t_break == t_rec:
                        rec.add(t, work)
                        k_rec += 1
                        t_rec = k_rec * record_dt
                        if self._violated_unconstrained():
                            joint, ratio = self._worst_joint(self.aux_e1)
                            return (
                                "constraint_violated",
                                t,
                                (f"|e1| reached the bound on joint {joint!r} ({ratio:.4g} b) at t = {t:.6g} s"),
                            )
                    # Hairer's DOPRI5 PI controller: growth in [0.2, 10], none right after a rejection
                    q = max(0.1, min(5.0, err**0.17 / err_old**0.04 / 0.9))
                    growth = min(1.0, 1.0 / q) if last_reject else 1.0 / q
                    err_old = max(err, 1e-4)
                    last_reject = False
                    h = h * growth if not landing or growth < 1.0 else max(h * growth, h_nat)
                    if progress is not None and t >= next_report:
                        progress(t, duration)
                        next_report = t + duration / 100.0
                else:
                    self.rejected += 1
                    last_reject = True
                    h_new = h * max(0.2, 0.9 / err**0.17)
                    if h_new < hmin:
                        return (
                            "step_too_small",
                            t,
                            (
                                f"at t = {t:.6g} s the error estimate needs a step below {hmin:g} s; it is largest in "
                                f"{self._component_joint(comp)}: raise rtol/atol ({rtol:g}/{atol:g}) or look at that "
                                "joint's gains and limits"
                            ),
                        )
                    h = h_new
            if rec.t[rec.k - 1] != t:
                rec.add(t, work)
        except KeyboardInterrupt:
            return self._interrupted(t, rec)
        if progress is not None:
            progress(min(t, duration), duration)
        return status, t, message
