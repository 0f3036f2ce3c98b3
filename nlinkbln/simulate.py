"""Fixed-step RK4 simulation of plant + controller over y = [q, q', z]."""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from . import _kernels as K
from ._checks import per_joint, positive_scalar
from ._numba_cache import announce_compilation
from ._program import Program
from ._serial import to_plain
from .controllers.base import Controller, GainWarning
from .controllers.rbf_blf import OutputFeedback
from .exceptions import ConfigurationError
from .plant import Plant
from .result import SimulationResult, package_versions
from .trajectory import FunctionReference, Reference, Sinusoid

__all__ = ["build_program", "evaluate", "simulate", "validate_run"]

DIVERGENCE_Q = K.DIVERGENCE_Q


def build_program(
    plant: Plant, controller: Controller, reference: Reference, *, duration: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pack plant, controller and reference into the kernels' (w, ix, fp). Validates all."""
    robot = plant.robot
    n = robot.n
    prog = Program(n, robot.model.nq, controller.state_size(n))
    controller.pack(prog, plant)
    prog.ix[K.I_DZKIND] = plant.deadzone.kind
    prog.put(K.F_DZ, plant.deadzone.params(n))
    if controller.mode == K.MODE_MODEL:
        humps = plant.deadzone.humps(n)
        prog.ix[K.I_NHUMP] = humps.shape[1]
        prog.put(K.F_HUMP, humps)
    prog.put(K.F_DIS, plant.disturbance.params(n))
    noise = plant.disturbance.noise_table(n, duration)
    prog.ix[K.I_NNOISE] = noise.shape[0]
    prog.put(K.F_NOISE, noise if noise.size else np.zeros(1))
    prog.put(K.F_NOISEDT, [plant.disturbance.noise_dt])
    prog.put(K.F_DAMP, plant.damping_vector)
    table = reference.table(n)
    prog.ix[K.I_REFKIND] = reference.kind
    prog.ix[K.I_NREF] = table.shape[0]
    prog.put(K.F_REF, table)
    for i in range(n):
        prog.ix[K.I_QMAP + i] = robot._idx_q[i]
        prog.ix[K.I_QMAP + n + i] = 1 if robot._continuous[i] else 0
    return prog.finish()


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
    if isinstance(controller, OutputFeedback) and dt > controller.observer.max_rk4_step():
        raise ConfigurationError(
            f"dt = {dt:g} s is too long for the observer (eps = {controller.observer.eps:g}): RK4 needs "
            f"dt <= {controller.observer.max_rk4_step():.3g} s; lower dt or raise eps"
        )
    if record_every is None:
        record_every = max(1, int(round(1e-3 / dt)))
    if int(record_every) < 1:
        raise ConfigurationError(f"record_every must be >= 1, got {record_every}")
    record_every = int(record_every)

    with warnings.catch_warnings():  # the run itself warns about gains, once
        warnings.simplefilter("ignore", GainWarning)
        build_program(plant, controller, reference, duration=duration)  # gains, networks, lengths
    return reference, duration, dt, q0, dq0, record_every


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
    w, ix, fp = build_program(plant, controller, reference, duration=max(float(t), 1.0))
    nz = controller.state_size(n)
    y0 = ix[K.W_Y0]
    w[y0 : y0 + n], w[y0 + n : y0 + 2 * n] = q, dq
    w[y0 + 2 * n : y0 + 2 * n + nz] = controller.initial_state(n, q, dq) if z is None else np.asarray(z, dtype=float)
    if tau_prev is not None:
        w[ix[K.W_TAUH] : ix[K.W_TAUH] + n] = per_joint("tau_prev", tau_prev, n)
    if reference.kind == K.REF_EXTERNAL:
        w[ix[K.W_REF] : ix[K.W_REF] + 3 * n] = np.concatenate(reference(float(t), n))
    robot = plant.robot
    qp = w[ix[K.W_QP] : ix[K.W_QP] + robot.model.nq]
    if controller.mode == K.MODE_RBF:
        flag = K.rbf_stage(0, float(t), 1e-4, w, ix, fp, np.zeros(n))
    else:
        flag = K.model_prepare(0, float(t), 1e-4, w, ix, fp, np.zeros(n))
        if controller.mode == K.MODE_PD:
            R, C = pin.computeGeneralizedGravity(robot.model, robot.data, qp), np.zeros((n, n))
        else:
            dal = w[ix[K.W_T] + K.T_DAL * n : ix[K.W_T] + (K.T_DAL + 1) * n]
            R = pin.rnea(robot.model, robot.data, qp, dq, dal)
            C = pin.computeCoriolisMatrix(robot.model, robot.data, qp, dq)
        flag |= K.model_stage(0, float(t), 1e-4, w, ix, fp, R, C)
    if flag & K.OUTSIDE_BARRIER:
        e1 = q - reference(float(t), n)[0]
        raise ConfigurationError(
            f"e1 = {e1.tolist()} is outside the barrier's domain |e1| < b = {controller.bound(n).tolist()}"
        )
    u = w[ix[K.W_U] : ix[K.W_U] + n]
    aux = w[ix[K.W_AUX] : ix[K.W_AUX] + K.N_AUX * n].reshape(K.N_AUX, n).copy()
    ks = ix[K.W_K]
    return {
        "tau": aux[K.A_TAU],
        "dtau": aux[K.A_DTAU],
        "e1": aux[K.A_E1],
        "e2": aux[K.A_E2],
        "barrier": aux[K.A_BAR],
        "qd": aux[K.A_QD],
        "dqd": aux[K.A_DQD],
        "fdis": aux[K.A_FDIS],
        "ddq": pin.aba(robot.model, robot.data, qp, dq, u).copy(),
        "zdot": w[ks + 2 * n : ks + 2 * n + nz].copy(),
    }


def simulate(
    plant: Plant,
    controller: Controller,
    reference: Reference | None = None,
    *,
    duration: float,
    dt: float = 1e-4,
    q0: Any = None,
    dq0: Any = None,
    record_every: int | None = None,
    progress: Callable[[float, float], None] | None = None,
    stop_on_violation: bool = True,
    metadata: dict[str, Any] | None = None,
) -> SimulationResult:
    """Simulate the closed loop with classic fixed-step RK4.

    The state is y = [q, q', z] (z: the controller's weights and observer). Each RK stage
    runs one compiled kernel (reference, controller, deadzone, disturbance) and Pinocchio's
    ABA. The torque tau in X_tau is the one computed at the start of the previous step and
    held over the current step (0 before the first step).

    Args:
        plant: The :class:`Plant`.
        controller: Any controller of :mod:`nlinkbln.controllers`.
        reference: Desired trajectory (default: the paper's 0.1 sin(0.5 t) on every joint).
        duration: Simulated time [s], > 0.
        dt: Integration step [s], > 0 (default 1e-4, the converged step of the paper case).
        q0: Initial joint positions (default: q_d(0)).
        dq0: Initial joint velocities (default: 0, as in the paper).
        record_every: Keep every k-th step (default: every 1 ms).
        progress: Called as ``progress(t, duration)`` about every 1 % of the run.
        stop_on_violation: For a constrained controller, stop when |e1_i| reaches b_i
            (the barrier is undefined past it). The status says so.
        metadata: Extra entries stored in the result's configuration.

    Returns:
        A :class:`SimulationResult`; its ``status`` is ``"completed"``,
        ``"constraint_violated"``, ``"diverged"`` or ``"interrupted"`` (Ctrl-C), and the data
        computed up to then is kept.

    Raises:
        ConfigurationError: Bad duration, dt, initial state, or a start outside the bound.
    """
    reference, duration, dt, q0, dq0, record_every = validate_run(
        plant, controller, reference, duration=duration, dt=dt, q0=q0, dq0=dq0, record_every=record_every
    )
    robot = plant.robot
    n = robot.n
    bound = controller.bound(n)
    w, ix, fp = build_program(plant, controller, reference, duration=duration)
    nz = controller.state_size(n)
    ny = 2 * n + nz
    y0 = ix[K.W_Y0]
    w[y0 : y0 + n] = q0
    w[y0 + n : y0 + 2 * n] = dq0
    w[y0 + 2 * n : y0 + ny] = controller.initial_state(n, q0, dq0)

    nsteps = int(math.ceil(duration / dt - 1e-9))
    nrec = nsteps // record_every + 2
    rec = _Recorder(nrec, n, nz, controller)
    t_start = time.perf_counter()
    status, t_stop, message = _run(
        plant, controller, reference, w, ix, fp, dt, nsteps, record_every, rec, progress, stop_on_violation, duration
    )
    wall = time.perf_counter() - t_start

    config = {
        "plant": plant.config(),
        "controller": to_plain(controller),
        "reference": to_plain(reference)
        if not isinstance(reference, FunctionReference)
        else {"type": "FunctionReference", "fn": repr(reference.fn)},
        "duration": duration,
        "dt": dt,
        "q0": q0.tolist(),
        "dq0": dq0.tolist(),
        "record_every": record_every,
        "joint_kinds": [j.kind for j in robot.joints],
        "stop_on_violation": stop_on_violation,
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
        steps=rec.steps,
        versions=package_versions(),
        z_final=w[y0 + 2 * n : y0 + ny].copy(),
    )


class _Recorder:
    """Preallocated arrays for every k-th step."""

    def __init__(self, m: int, n: int, nz: int, controller: Controller) -> None:
        self.n = n
        self.k = 0
        self.steps = 0
        self.t = np.zeros(m)
        self.y = np.zeros((m, 2 * n))
        self.aux = np.zeros((m, K.N_AUX, n))
        self.blocks = controller.weight_blocks(n)
        self.wn = np.zeros((m, len(self.blocks)))

    def add(self, t: float, w: np.ndarray, ix: np.ndarray, *, finite_only: bool = False) -> None:
        k, n = self.k, self.n
        y0 = ix[K.W_Y0]
        if finite_only:
            aux = w[ix[K.W_AUX] : ix[K.W_AUX] + K.N_AUX * n]
            if not (np.all(np.isfinite(w[y0 : y0 + 2 * n])) and np.all(np.isfinite(aux))):
                return  # a diverged run keeps its finite samples only: no NaN in a result
        self.t[k] = t
        self.y[k] = w[y0 : y0 + 2 * n]
        self.aux[k] = w[ix[K.W_AUX] : ix[K.W_AUX] + K.N_AUX * n].reshape(K.N_AUX, n)
        z = w[y0 + 2 * n :]
        for b, (_, sl) in enumerate(self.blocks):
            self.wn[k, b] = np.linalg.norm(z[sl])
        self.k += 1

    def result(self, **kw: Any) -> SimulationResult:
        m, n = self.k, self.n
        a = self.aux[:m]
        return SimulationResult(
            t=self.t[:m].copy(),
            q=self.y[:m, :n].copy(),
            dq=self.y[:m, n:].copy(),
            qd=a[:, K.A_QD].copy(),
            dqd=a[:, K.A_DQD].copy(),
            e1=a[:, K.A_E1].copy(),
            e2=a[:, K.A_E2].copy(),
            tau=a[:, K.A_TAU].copy(),
            dtau=a[:, K.A_DTAU].copy(),
            fdis=a[:, K.A_FDIS].copy(),
            dq_hat=a[:, K.A_X2].copy(),
            weight_norms=self.wn[:m].copy(),
            weight_names=[name for name, _ in self.blocks],
            **kw,
        )


def _entry_point(kernel: Any, args: tuple[Any, ...]) -> Any:
    """The compiled function behind a numba dispatcher, for the types of ``args``.

    Calling it skips numba's per-call type and layout dispatch (about 0.2 us of the 1.4 us a
    stage call costs), so the checks it skips are made here, once: ``args`` must be the very
    arrays (or arrays of the same kind as those) the loop passes, and each array must be
    C-contiguous float64 or int64, since the entry point reads raw memory in that layout.
    Falls back to the dispatcher if numba's internals differ.

    Raises:
        ConfigurationError: An argument is not a C-contiguous float64/int64 array or a scalar.
    """
    from numba import typeof

    for k, a in enumerate(args):
        if isinstance(a, np.ndarray):
            if a.dtype not in (np.float64, np.int64) or not a.flags.c_contiguous:
                raise ConfigurationError(
                    f"argument {k} of kernel {kernel.__name__} is a {a.dtype} array with "
                    f"{'C' if a.flags.c_contiguous else 'non-C'} layout; expected C-contiguous float64 or int64"
                )
        elif not isinstance(a, (int, float)):
            raise ConfigurationError(f"argument {k} of kernel {kernel.__name__} is a {type(a).__name__}, not a number")
    sig = tuple(typeof(a) for a in args)
    done = announce_compilation()
    kernel.compile(sig)
    done()
    try:
        return kernel.overloads[sig].entry_point
    except (AttributeError, KeyError):  # pragma: no cover - depends on numba internals
        return kernel


def _run(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    w: np.ndarray,
    ix: np.ndarray,
    fp: np.ndarray,
    dt: float,
    nsteps: int,
    record_every: int,
    rec: _Recorder,
    progress: Callable[[float, float], None] | None,
    stop_on_violation: bool,
    duration: float,
) -> tuple[str, float, str]:
    """The integration loop: per RK stage one kernel call and one ABA call (hot path)."""
    robot = plant.robot
    model, data = robot.model, robot.data
    n = robot.n
    ys = ix[K.W_YS]
    qp = w[ix[K.W_QP] : ix[K.W_QP] + robot.model.nq]
    dqs = w[ys + n : ys + 2 * n]
    u = w[ix[K.W_U] : ix[K.W_U] + n]
    refbuf = w[ix[K.W_REF] : ix[K.W_REF] + 3 * n]
    external = reference.kind == K.REF_EXTERNAL
    model_mode = controller.mode != K.MODE_RBF
    aba = pin.aba
    rnea, cor, grav = pin.rnea, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
    pd_mode = controller.mode == K.MODE_PD
    no_c = np.zeros((n, n))
    dal = w[ix[K.W_T] + K.T_DAL * n : ix[K.W_T] + (K.T_DAL + 1) * n]
    # the arrays Pinocchio returns in the loop, checked once against the compiled signatures
    q_pin, dq0 = qp.copy(), dqs.copy()
    ddq0 = aba(model, data, q_pin, dq0, u.copy())
    R0 = rnea(model, data, q_pin, dq0, dq0) if not pd_mode else grav(model, data, q_pin)
    C0 = cor(model, data, q_pin, dq0) if not pd_mode else no_c
    if model_mode:
        rbf_stage = None
        prepare = _entry_point(K.model_prepare, (0, 0.0, dt, w, ix, fp, ddq0))
        model_stage = _entry_point(K.model_stage, (0, 0.0, dt, w, ix, fp, R0, C0))
    else:
        rbf_stage = _entry_point(K.rbf_stage, (0, 0.0, dt, w, ix, fp, ddq0))
    stop_on_barrier = stop_on_violation and controller.constrained

    def stage(s: int, t: float, ddq: np.ndarray) -> tuple[int, np.ndarray]:
        """The general stage: external reference and/or model terms from Pinocchio."""
        if external:
            refbuf[:] = np.concatenate(reference(t + K.RK_A[s % 4] * dt, n))
        if model_mode:
            flag = prepare(s, t, dt, w, ix, fp, ddq)
            if pd_mode:
                flag |= model_stage(s % 4, t, dt, w, ix, fp, grav(model, data, qp), no_c)
            else:
                flag |= model_stage(s % 4, t, dt, w, ix, fp, rnea(model, data, qp, dqs, dal), cor(model, data, qp, dqs))
        else:
            flag = rbf_stage(s, t, dt, w, ix, fp, ddq)
        return flag, aba(model, data, qp, dqs, u)

    fast = not external and not model_mode
    status, message = "completed", ""
    t = 0.0
    ddq = np.zeros(n)
    # progress reports land on recorded steps, so the per-step fast path tests one condition
    report = max(record_every, (nsteps // 100) // record_every * record_every)
    OUT, NONF = K.OUTSIDE_BARRIER, K.NONFINITE
    fatal = NONF | (OUT if stop_on_barrier else 0)
    try:
        for j in range(nsteps + 1):
            t = j * dt
            if fast:
                flag = rbf_stage(4 if j else 0, t, dt, w, ix, fp, ddq)
                ddq = aba(model, data, qp, dqs, u)
            else:
                flag, ddq = stage(4 if j else 0, t, ddq)
            recorded = j % record_every == 0 or j == nsteps or bool(flag & fatal)
            if recorded:
                rec.add(t, w, ix, finite_only=bool(flag & NONF))
                rec.steps = j
            if flag & fatal or j == nsteps:
                break
            if progress is not None and j % report == 0:
                progress(t, duration)
            if fast:
                f1 = rbf_stage(1, t, dt, w, ix, fp, ddq)
                ddq = aba(model, data, qp, dqs, u)
                f2 = rbf_stage(2, t, dt, w, ix, fp, ddq)
                ddq = aba(model, data, qp, dqs, u)
                f3 = rbf_stage(3, t, dt, w, ix, fp, ddq)
                ddq = aba(model, data, qp, dqs, u)
            else:
                f1, ddq = stage(1, t, ddq)
                f2, ddq = stage(2, t, ddq)
                f3, ddq = stage(3, t, ddq)
            inner = (f1 | f2 | f3) & fatal
            if inner:
                # a stage of step j left the barrier's domain or overflowed: the step is not
                # taken, and the run ends at its start, whose state and outputs are recorded
                flag = inner
                if not recorded:
                    rec.add(t, w, ix)
                rec.steps = j
                break
        if flag & OUT and stop_on_barrier:
            status = "constraint_violated"
            message = f"|e1| reached the bound b at t = {t:.4f} s (the barrier is undefined beyond it)"
        elif flag & NONF:
            status = "diverged"
            message = f"the state diverged (non-finite, |q| > {DIVERGENCE_Q:g} or |dq| > {K.DIVERGENCE_DQ:g}) at t = {t:.4f} s"
    except KeyboardInterrupt:
        status = "interrupted"
        message = f"interrupted by the user at t = {t:.4f} s"
        if rec.k == 0 or rec.t[rec.k - 1] != t:
            rec.add(t, w, ix)
        return status, t, message
    if progress is not None:
        progress(min(t, duration), duration)
    return status, t, message
