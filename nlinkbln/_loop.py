"""The integration loops' Python side: fixed-step RK4 and Dormand-Prince 5(4), each written once,
compiled, in :mod:`nlinkbln._native_stage`; here their recorder, the stage they call (the shim's, or
one in Python through a :class:`StageCallback`), how each ending is worded, and the compiled entry
points.

:func:`nlinkbln.simulate.simulate` builds a :class:`Loop` and a :class:`Recorder`; a stage calls
the controller's ``kernels`` with the Pinocchio ``terms`` it declares, then ABA.
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from . import _cost
from . import _integrate as K
from . import _native_stage as N
from ._io import HeldSigint
from ._numba_cache import announce_compilation
from ._records import RecordProxy
from ._system import System
from .controllers.base import Controller
from .exceptions import ConfigurationError
from .plant import Plant
from .result import SimulationResult, bound_ratio
from .trajectory import REF_EXTERNAL, Reference

__all__ = ["Loop", "Recorder", "StageCallback", "bind_law", "bind_native", "entry_point"]

DIVERGENCE_Q = K.DIVERGENCE_Q
#: the compiled RK4 loop returns to Python at least every this many steps (Ctrl-C, progress)
NATIVE_CHUNK = 2000
_E1 = K.OUTPUTS.index("e1")
_KA, _KB = K.OUTPUTS.index("ka"), K.OUTPUTS.index("kb")


class Recorder:
    """Preallocated arrays for every k-th step."""

    def __init__(self, m: int, n: int, nz: int, controller: Controller) -> None:
        self.n = n
        self.k = 0
        self.t = np.zeros(m)
        self.y = np.zeros((m, 2 * n))
        self.out = np.zeros((m, len(K.OUTPUTS), n))
        self.blocks = controller.weight_blocks(n)
        self.labels, self.gains = controller.weight_labels(n), list(getattr(controller, "gains", ()))
        self.time_varying = bool(getattr(controller.barrier, "time_varying", False))
        self.wn = np.zeros((m, len(self.blocks)))
        #: the blocks' (start, stop) in z, for the compiled norms
        self.block_bounds = np.array([[sl.start, sl.stop] for _, sl in self.blocks], dtype=np.int64).reshape(-1, 2)
        rows = (0, 0.0, np.zeros(2 * n + nz), np.zeros((len(K.OUTPUTS), n)), n, False)
        self._row = entry_point(N.record_row, (*rows, self.t, self.y, self.out, self.wn, self.block_bounds))

    def add_final(self, t: float, work: K.Workspace) -> None:
        """Record the state a run ends on, unless its time is recorded already (t stays increasing)."""
        if self.k == 0 or self.t[self.k - 1] < t:
            self.add(t, work, finite_only=True)

    def add(self, t: float, work: K.Workspace, *, finite_only: bool = False) -> None:
        """Record the workspace's state and outputs at t (with ``finite_only``, only if finite: a
        diverged run keeps its finite samples only, no NaN in a result)."""
        if self._row(
            self.k, t, work.y0, work.rec, self.n, finite_only, self.t, self.y, self.out, self.wn, self.block_bounds
        ):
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
            weight_labels=self.labels,
            gain_names=self.gains,
            ka=a["ka"] if self.time_varying else None,
            kb=a["kb"] if self.time_varying else None,
            **kw,
        )


def entry_point(kernel: Any, args: tuple[Any, ...]) -> Any:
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


def bind_law(controller: Controller, robot: Any, system: System, dt: float) -> tuple[Any, Any]:
    """``(law, first)``: ``law(s, t, h, ddq_prev) -> flag`` runs stage s of the controller on the
    system's state (its first kernel; for a controller with ``terms``, Pinocchio's terms of the
    nominal ``robot`` at the stage's state, then its finish kernel), ``first`` the first kernel's
    entry point. The one place a controller's declared terms are evaluated: the integration loops,
    :class:`~nlinkbln.runtime.Runtime` and :func:`~nlinkbln.simulate.evaluate` call it.
    """
    work = system.work
    sysrec, law_rec = system.record, system.law
    n = robot.n
    model, data = robot.model, robot.data
    qp, dqs, dal = work.qp, work.ys[n : 2 * n], work.acc  # RNEA's acceleration: alpha' (or the law's)
    rnea, cor, grav = pin.rnea, robot.coriolis, pin.computeGeneralizedGravity
    # the arrays Pinocchio returns, checked once against the compiled signatures
    q_pin, dq0 = qp.copy(), dqs.copy()
    first = entry_point(controller.kernels[0], (0, 0.0, dt, sysrec, law_rec, robot.aba(model, data, q_pin, dq0, dq0)))
    terms = controller.terms
    if terms == "none":

        def law_alone(s: int, t: float, h: float, ddq: np.ndarray) -> int:
            return first(s, t, h, sysrec, law_rec, ddq)

        return law_alone, first
    finish = entry_point(
        controller.kernels[1],
        (0, 0.0, dt, sysrec, law_rec, rnea(model, data, q_pin, dq0, dq0), cor(model, data, q_pin, dq0)),
    )
    FINISH = K.RK4_FINISH
    if terms == "gravity":
        no_c = np.zeros((n, n))

        def law_gravity(s: int, t: float, h: float, ddq: np.ndarray) -> int:
            flag = first(s, t, h, sysrec, law_rec, ddq)
            return flag | finish(0 if s == FINISH else s, t, h, sysrec, law_rec, grav(model, data, qp), no_c)

        return law_gravity, first
    if terms == "inertia":
        zero, no_c = np.zeros(n), np.zeros((n, n))

        def law_inertia(s: int, t: float, h: float, ddq: np.ndarray) -> int:
            flag = first(s, t, h, sysrec, law_rec, ddq)  # leaves the acceleration a in acc
            R = rnea(model, data, qp, zero, dal) - grav(model, data, qp)  # M(q) a
            return flag | finish(0 if s == FINISH else s, t, h, sysrec, law_rec, R, no_c)

        return law_inertia, first

    def law_model(s: int, t: float, h: float, ddq: np.ndarray) -> int:
        flag = first(s, t, h, sysrec, law_rec, ddq)  # forms the stage's state: the terms are taken there
        R, C = rnea(model, data, qp, dqs, dal), cor(model, data, qp, dqs)
        return flag | finish(0 if s == FINISH else s, t, h, sysrec, law_rec, R, C)

    return law_model, first


def bind_native(controller: Controller, robot: Any, truth: Any, system: System, dt: float) -> tuple[Any, tuple] | None:
    """``(stage, args)``: ``stage(s, t, h, ddq, out) -> flag`` runs stage s in one compiled call
    through the compiled Pinocchio shim (:func:`nlinkbln._native_stage.native_stage`: the law, its
    terms of the nominal ``robot``, the ``truth``'s ABA) and leaves q'' in ``out``; ``args`` are the
    stage's arguments from the system record to the Coriolis matrix (the compiled loops' ``sys``
    ... ``C``). None when the shim is not available (see :mod:`nlinkbln._native`), the
    controller's kernels are not the package's or a model has mimic joints (their ABA and Coriolis
    matrix are the package's, in Python)."""
    from . import _native

    if _native.mode() == "0" or not N.native_kernels(controller.kernels) or robot.mimic_joints or truth.mimic_joints:
        return None
    lib = _native.library()
    if lib is None:
        return None
    plant, nominal = _native.handle(truth.model), _native.handle(robot.model)
    if plant is None or nominal is None:
        return None
    work, sysrec, law = system.work, system.record, system.law
    n = robot.n
    R, C, out = np.zeros(n), np.zeros((n, n)), np.zeros(n)
    qp, dqs, acc, u = work.qp, work.ys[n : 2 * n], work.acc, work.u
    terms, fns = N.TERMS[controller.terms], lib.addresses
    call = entry_point(
        N.native_stage, (0, 0.0, dt, sysrec, law, out, terms, fns, plant, nominal, qp, dqs, acc, u, R, C, out)
    )

    def stage(s: int, t: float, h: float, ddq: np.ndarray, out: np.ndarray) -> int:
        return call(s, t, h, sysrec, law, ddq, terms, fns, plant, nominal, qp, dqs, acc, u, R, C, out)

    return stage, (sysrec, law, terms, fns, plant, nominal, qp, dqs, acc, u, R, C)


class StageCallback:
    """A stage written in Python, ``stage(s, t, h) -> flag``, as the C function the compiled loops
    call in place of the shim (the one way a run the shim cannot take reaches the same loop:
    :func:`nlinkbln._native_stage.run_stage`).

    The stage reads the previous stage's q'' from ``ddq_in`` and leaves its own in ``ddq_out``
    (both copied by the compiled loop, so the call carries numbers only). An exception in the stage
    (Ctrl-C, a user's reference that fails) cannot cross the C frames: it is kept, the stage
    returns :data:`~nlinkbln._integrate.ABORT`, the loop stops, and :meth:`reraise` raises it in
    Python. Ctrl-C is held as a flag while the loop runs (:meth:`holding`), so it cannot land
    between the C frame and the stage's ``try``.
    """

    _PROTO = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_int64, ctypes.c_double, ctypes.c_double)

    def __init__(self, stage: Callable[[int, float, float], int], ddq_in: np.ndarray, ddq_out: np.ndarray) -> None:
        self.error: BaseException | None = None
        self.ddq_in, self.ddq_out = ddq_in, ddq_out
        abort = K.ABORT
        #: Ctrl-C held while the compiled loop runs (:meth:`holding`): polled at each call
        self.held = held = HeldSigint()

        def call(s: int, t: float, h: float) -> int:
            try:
                if held.seen:
                    held.seen = False
                    raise KeyboardInterrupt
                return stage(s, t, h)
            except BaseException as exc:  # noqa: B036 - kept and raised again once the loop has stopped
                self.error = exc
                return abort

        self._c = self._PROTO(call)  # kept alive as long as the loop may call it
        #: the C function's address (the compiled loops' ``fns``)
        self.address = int(ctypes.cast(self._c, ctypes.c_void_p).value or 0)

    def holding(self) -> HeldSigint:
        """The context a compiled loop that calls this stage runs in: Ctrl-C (SIGTERM, SIGHUP) becomes
        a flag the next call sees, so no signal lands before the call's ``try`` (where ctypes would
        swallow it and the run would go on)."""
        return self.held

    def reraise(self) -> None:
        """Raise the stage's exception (the loop returned its ABORT code)."""
        exc, self.error = self.error, None
        if exc is None:  # pragma: no cover - the loops return ABORT only after a stage raised
            raise RuntimeError("a compiled loop stopped on ABORT without an exception from its stage")
        raise exc


def _ark_scratch(n: int) -> np.ndarray:
    """The additive pair's rows (:func:`nlinkbln._native_stage.ark_stages`): its Jacobian's age -1 (none yet)."""
    av = np.zeros((4, n))
    av[3, 0] = -1.0
    return av


class Loop:
    """The integration loops of one run: fixed-step RK4 and Dormand-Prince 5(4), each written
    once, compiled (:func:`~nlinkbln._native_stage.rk4_run`, :func:`~nlinkbln._native_stage.dp_run`).

    Every stage is either one compiled call through the shim or, for a run the shim cannot take
    (no shim, a controller with kernels of its own, a model with mimic joints, a reference written
    in Python), the stage in Python reached through a :class:`StageCallback`: the same loop, the
    same numbers. ``stage(s, t, h, ddq)`` runs stage s of a step of length h from t in Python and
    returns (flag, q''): the loops' first stage and the re-run of a failed RK4 stage use it.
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
        self.dt, self.duration, self.progress = dt, duration, progress
        self.n = n = robot.n
        self.accepted = 0
        self.rejected = 0
        self.stop_unconstrained = False
        self.t_reached = 0.0  # where a compiled loop has got to (for an interrupted run)
        self.e1_row = work.row("e1", recorded=False)
        self.aux_e1 = work.row("e1")
        self.stage_bounds = (work.row("ka", recorded=False), work.row("kb", recorded=False))
        self.rec_bounds = (work.row("ka"), work.row("kb"))
        self.bound = controller.bound(n)
        self.noise_dt = plant.disturbance.noise_dt if plant.disturbance.noise_std > 0 else 0.0
        native = bind_native(controller, robot, plant.true_robot, system, dt)
        self.native = native is not None
        ddq_in = np.zeros(n)
        stage3, ddq_out = self._bind_stage(plant, native, ddq_in)

        def stage(s: int, t: float, h: float, ddq: np.ndarray) -> tuple[int, np.ndarray]:
            """Stage s of the step [t, t + h]: (flag, q'')."""
            ddq_in[:] = ddq
            flag = stage3(s, t, h)
            return flag, ddq_out.copy()

        self.stage = stage
        #: the compiled loops' stage arguments (``sys`` ... ``C``): the shim's, or the callback's
        #: (its address as ``fns``, its q'' in and out as ``acc`` and ``R``)
        self.callback: StageCallback | None = None
        if native is not None and reference.kind != REF_EXTERNAL:
            self.stage_args: tuple[Any, ...] = native[1]
        else:
            self.callback = StageCallback(stage3, ddq_in, ddq_out)
            dqs = work.ys[n : 2 * n]
            self.stage_args = (0, 0, 0, self.callback.address, 0, 0, work.qp, dqs, ddq_in, work.u, ddq_out,
                               np.zeros((n, n)))  # fmt: skip

    def _bind_stage(self, plant: Plant, native: tuple[Any, tuple] | None, ddq_in: np.ndarray) -> tuple[Any, np.ndarray]:
        """``(stage, ddq_out)``: ``stage(s, t, h) -> flag`` runs stage s of the step [t, t + h] (a
        reference written in Python sampled at the stage's time, then the shim's compiled stage, or
        the law's kernels, its terms and the plant's ABA) from the previous q'' in ``ddq_in`` and
        leaves its q'' in ``ddq_out`` (Pinocchio's own ``data.ddq`` where the plant's ABA is
        Pinocchio's: no copy)."""
        work, system, reference, n = self.work, self.system, self.reference, self.n
        refbuf, FINISH = system.external, K.RK4_FINISH
        if native is not None:
            native_into = native[0]
            ddq_out = np.zeros(n)

            def law3(s: int, t: float, h: float) -> int:
                return native_into(s, t, h, ddq_in, ddq_out)

        else:
            truth = plant.true_robot  # the plant's (its inertias off by the model error, if any)
            pmodel, pdata, aba = truth.model, truth.data, truth.aba  # ABA, or CRBA and RNEA with mimic joints
            qp, dqs, u = work.qp, work.ys[n : 2 * n], work.u
            law_call, first = bind_law(self.controller, plant.robot, system, self.dt)
            sysrec, law = system.record, system.law
            alone = self.controller.terms == "none"
            if aba is pin.aba:  # ABA leaves q'' in data.ddq, a view of Pinocchio's own vector
                ddq_out = pdata.ddq

                if alone:  # a law without terms is its kernel: one frame less

                    def law3(s: int, t: float, h: float) -> int:
                        flag = first(s, t, h, sysrec, law, ddq_in)
                        aba(pmodel, pdata, qp, dqs, u)
                        return flag

                else:

                    def law3(s: int, t: float, h: float) -> int:
                        flag = law_call(s, t, h, ddq_in)
                        aba(pmodel, pdata, qp, dqs, u)
                        return flag

            else:
                ddq_out = np.zeros(n)

                def law3(s: int, t: float, h: float) -> int:
                    flag = law_call(s, t, h, ddq_in)
                    ddq_out[:] = aba(pmodel, pdata, qp, dqs, u)
                    return flag

        if reference.kind != REF_EXTERNAL:
            return law3, ddq_out

        def with_reference(s: int, t: float, h: float) -> int:
            refbuf[:] = np.array(reference(t + K.stage_c(work.record, 0 if s == FINISH else s) * h, n))
            return law3(s, t, h)

        return with_reference, ddq_out

    def _holding(self) -> Any:
        """The context a compiled loop's call runs in: Ctrl-C held as a flag the Python stage polls
        (:meth:`StageCallback.holding`) when the stages are Python's; none with the shim (the signal
        is raised when the call returns)."""
        return self.callback.holding() if self.callback is not None else contextlib.nullcontext()

    def _stopped(self, aborted: bool) -> None:
        """After a compiled loop returned: raise a Python stage's exception if it stopped on one."""
        if aborted and self.callback is not None:
            self.callback.reraise()

    # ------------------------------------------------------------ diagnostics
    def _worst_joint(self, e1: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[str, float]:
        """(joint name, e1 over its bound) of the joint closest to (or past) its bound: |e1|/b, or
        e1/k_b and -e1/k_a for a time-varying barrier (``bounds`` = (ka, kb), the rows of e1's sample)."""
        r = bound_ratio(e1, *bounds) if bounds is not None else np.abs(e1) / self.bound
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

    @staticmethod
    def _last_e1_bounds(rec: Recorder) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = rec.out[rec.k - 1]
        return o[_E1], o[_KA], o[_KB]

    # ------------------------------------------------------------------- RK4
    def run_rk4(self, nsteps: int, record_every: int, rec: Recorder) -> tuple[str, float, str]:
        """Fixed-step RK4 over ``nsteps`` steps (the last one ends on the duration), every
        ``record_every``-th step recorded; (status, t reached, message)."""
        dt, duration, progress = self.dt, self.duration, self.progress
        # the last step ends on the duration: shortened when nsteps dt would pass it
        h_last = duration - (nsteps - 1) * dt
        if abs(h_last - dt) <= 1e-9 * dt:
            h_last = dt
        # progress reports land on recorded steps
        report = max(record_every, (nsteps // 100) // record_every * record_every)
        OUT, NONF = K.OUTSIDE_BARRIER, K.NONFINITE
        fatal = NONF | (OUT if self.controller.constrained else 0)
        try:
            flag, failed_stage, t = self._rk4_compiled(nsteps, record_every, report, h_last, fatal, rec)
        except KeyboardInterrupt:
            return self._interrupted(self.t_reached, rec)
        status, message = self._rk4_ending(flag, failed_stage, t)
        if progress is not None:
            progress(min(t, duration), duration)
        return status, t, message

    def _rk4_ending(self, flag: int, failed_stage: int, t: float) -> tuple[str, str]:
        """(status, message) of an RK4 run that ended at t with ``flag`` (a stage of the step from t
        failed when ``failed_stage`` > 0)."""
        OUT, NONF = K.OUTSIDE_BARRIER, K.NONFINITE
        if failed_stage:
            if flag & OUT:
                joint, ratio = self._worst_joint(self.e1_row, self.stage_bounds)
                why = f"RK4 stage {failed_stage} put joint {joint!r} outside the barrier (|e1| = {ratio:.3g} b)"
            else:
                why = f"RK4 stage {failed_stage} overflowed (non-finite or beyond the divergence limits)"
            return "step_failed", (
                f"the step from t = {t:.6g} s failed: {why} while the accepted state is inside; "
                f"use a smaller dt than {self.dt:g} s or the adaptive integrator"
            )
        if flag & OUT:
            return "constraint_violated", self._violation_message(t)
        if flag & NONF:
            return "diverged", self._diverged_message(t)
        return "completed", ""

    def _rk4_compiled(
        self, nsteps: int, record_every: int, report: int, h_last: float, fatal: int, rec: Recorder
    ) -> tuple[int, int, float]:
        """:meth:`run_rk4`'s loop (:func:`nlinkbln._native_stage.rk4_run`): Python runs between
        progress reports only. Returns (flag, failed stage or 0, t)."""
        n, work = self.n, self.work
        ddq, ddq0 = np.zeros(n), np.zeros(n)  # the loop's q'' (in and out), the step's start
        rows = np.array([_E1, _KA, _KB], dtype=np.int64)
        args = (*self.stage_args, ddq, ddq0, work.y0, work.rec, rec.t, rec.y, rec.out, rec.wn, rec.block_bounds)
        io = np.zeros(6, dtype=np.int64)
        io[N.IO_K] = rec.k
        dt, duration, progress = self.dt, self.duration, self.progress
        stop = 1 if self.stop_unconstrained else 0
        # back in Python every CHUNK steps (tens of ms): Ctrl-C is seen there, and progress reported
        every = min(report, NATIVE_CHUNK)
        next_report = report
        head = (io, nsteps, record_every, every, dt, h_last, duration, fatal, stop, rows)
        run = entry_point(N.rk4_run, head + args)
        while True:
            try:
                with self._holding():
                    code = run(*head, *args)
            finally:  # also on Ctrl-C (seen when the call returns): the records and time reached so far
                j = int(io[N.IO_J])
                rec.k = int(io[N.IO_K])
                self.t_reached = t = j * dt if j < nsteps else duration
                self.accepted = j
            self._stopped(code == N.RK4_ABORTED)
            if code == N.RK4_REPORT:
                if progress is not None and j >= next_report:
                    progress(t, duration)
                    next_report = (j // report + 1) * report
                continue
            break
        flag, failed = int(io[N.IO_FLAG]), 0
        if code == N.RK4_STAGE_FAILED:
            failed = int(io[N.IO_FAILED])
            d = ddq.copy()  # the step's start: again to the failing stage, to read its e1
            for st in range(1, failed + 1):
                _, d = self.stage(st, t, h_last if j == nsteps - 1 else dt, d)
            if not io[N.IO_RECORDED]:
                rec.add(t, self.work)
        return flag, failed, t

    # -------------------------------------------------------------- adaptive
    def run_adaptive(
        self, record_dt: float, hmax: float, rtol: float, atol: float, hmin: float, max_steps: int, rec: Recorder
    ) -> tuple[str, float, str]:
        """Dormand-Prince 5(4) with rejection at the barrier; the records between steps come from
        Hairer's continuous extension (dense output), so the record interval does not cut the steps;
        steps land on the noise's hold boundaries and on the duration. Stage 0 here, the loop
        compiled (:func:`nlinkbln._native_stage.dp_run`); (status, t reached, message)."""
        h = min(self.dt, hmax)
        if self.work.integrator == K.INTEG_ARK and not self._velocity_stiff(h):
            self.work.set_integrator(K.INTEG_DOPRI5)  # the law cancels the damping (model-based): explicit
        flag, ddq0 = self.stage(0, 0.0, h, np.zeros(self.n))
        rec.add(0.0, self.work, finite_only=bool(flag & K.NONFINITE))
        if flag & K.NONFINITE:
            return "diverged", 0.0, "the controller's output at t = 0 is not finite"
        settings = (record_dt, hmax, rtol, atol, hmin, max_steps)
        try:
            code, t, flag, comp = self._adaptive_compiled(*settings, rec, h, ddq0)
        except KeyboardInterrupt:
            return self._interrupted(self.t_reached, rec)
        return self._adaptive_ending(code, t, flag, comp, *settings, rec)

    def _velocity_stiff(self, h: float) -> bool:
        """Whether the closed loop's velocity Jacobian d q'' / d q' at the start state, by one forward
        difference per joint through the run's own stage, has a mode faster than the stiff damping's
        threshold (:data:`nlinkbln._cost.STIFF_DAMPING_RATE`): the plant's damping may be cancelled by
        the law (a model-based law compensates it), and an explicit step is then cheaper."""
        n, y0 = self.n, self.work.y0
        zero = np.zeros(n)
        flag, base = self.stage(0, 0.0, h, zero)
        jac = np.zeros((n, n))
        for i in range(n):
            v = y0[n + i]
            dv = 1e-7 * max(1.0, abs(v))
            y0[n + i] = v + dv
            f, d = self.stage(0, 0.0, h, zero)
            y0[n + i] = v
            flag |= f
            jac[:, i] = (d - base) / dv
        if flag & K.NONFINITE or not np.all(np.isfinite(jac)):
            return True
        return float(np.max(-np.linalg.eigvals(jac).real)) > _cost.STIFF_DAMPING_RATE

    def _adaptive_compiled(
        self,
        record_dt: float,
        hmax: float,
        rtol: float,
        atol: float,
        hmin: float,
        max_steps: int,
        rec: Recorder,
        h: float,
        ddq0: np.ndarray,
    ) -> tuple[int, float, int, int]:
        """:meth:`run_adaptive` after its first stage (:func:`nlinkbln._native_stage.dp_run`): Python
        runs between progress reports (every 1 % of the run or 500 steps). Returns (the DP_* code,
        t, the last flag, the component that limits the step)."""
        work, duration, progress = self.work, self.duration, self.progress
        OUT, NONF = K.OUTSIDE_BARRIER, K.NONFINITE
        constrained = self.controller.constrained
        bad = NONF | (OUT if constrained else 0)
        ny, n = work.y0.shape[0], self.n
        fs = np.array([0.0, h, 1e-4, record_dt, duration / 100.0])
        io = np.zeros(7, dtype=np.int64)
        io[N.DIO_K], io[N.DIO_K_REC] = rec.k, 1
        rows = np.array([_E1, _KA, _KB], dtype=np.int64)
        ark = work.integrator == K.INTEG_ARK  # its records: the cubic Hermite part of the extension
        head = (duration, record_dt, hmax, rtol, atol, hmin, int(max_steps), float(self.noise_dt), bad,
                1 if constrained else 0, 1 if self.stop_unconstrained else 0, duration / 100.0, 500, rows,
                np.zeros(7) if ark else np.array(K.DP_DENSE))  # fmt: skip
        ddq0, ddq, scratch = np.array(ddq0, dtype=np.float64), np.zeros(n), np.zeros(n)
        args = (
            *self.stage_args, ddq0, work.record, work.y0, work.ys, work.k, work.rec, ddq, scratch,
            np.zeros((5, ny)), np.zeros(ny), np.zeros(ny), np.zeros_like(work.rec),
            rec.t, rec.y, rec.out, rec.wn, rec.block_bounds, _ark_scratch(n), np.zeros((2, n, n)),
        )  # fmt: skip
        run = entry_point(N.dp_run, (fs, io, *head, *args))
        t = 0.0
        while True:
            try:
                with self._holding():
                    code = run(fs, io, *head, *args)
            finally:  # also on Ctrl-C (seen when the call returns): what was reached
                self.t_reached = t = float(fs[N.FS_T])
                rec.k = int(io[N.DIO_K])
                self.accepted, self.rejected = int(io[N.DIO_ACCEPTED]), int(io[N.DIO_REJECTED])
            self._stopped(code == N.DP_ABORTED)
            if code != N.DP_REPORT:
                break
            fs[N.FS_NEXT_REPORT] = t + duration / 100.0
            if progress is not None:
                progress(t, duration)
        return code, t, int(io[N.DIO_FLAG]), int(io[N.DIO_COMP])

    def _adaptive_ending(
        self,
        code: int,
        t: float,
        flag: int,
        comp: int,
        record_dt: float,
        hmax: float,
        rtol: float,
        atol: float,
        hmin: float,
        max_steps: int,
        rec: Recorder,
    ) -> tuple[str, float, str]:
        """(status, t, message) of the adaptive loop's DP_* ``code``; the final state recorded once."""
        work, progress, duration = self.work, self.progress, self.duration
        if code == N.DP_COMPLETED:
            rec.add_final(t, work)
            if progress is not None:
                progress(min(t, duration), duration)
            return "completed", t, ""
        if code == N.DP_MAX_STEPS:
            rec.add_final(t, work)
            return self._ending_max_steps(t, max_steps, comp)
        if code == N.DP_VIOLATED_STEP:
            return "constraint_violated", t, self._violation_message(t)
        if code == N.DP_FLOOR:
            rec.add_final(t, work)
            return "step_too_small", t, f"at t = {t:.6g} s {self._floor_reason(flag, hmin)}"
        if code == N.DP_DIVERGED:
            return "diverged", t, self._diverged_message(t)
        if code == N.DP_VIOLATED_RECORD:
            return self._ending_violated_record(rec)
        rec.add_final(t, work)  # DP_TOO_SMALL
        return self._ending_too_small(t, hmin, rtol, atol, comp)

    # ------------------------------------------------------- how a run ended (every loop's words)
    def _violation_message(self, t: float, e1: np.ndarray | None = None, bounds: Any = None) -> str:
        """e1 at or past its bound at t: by default the accepted state's (the record row's)."""
        if e1 is None:
            e1, bounds = self.aux_e1, self.rec_bounds
        joint, ratio = self._worst_joint(e1, bounds)
        return f"|e1| reached the bound on joint {joint!r} ({ratio:.4g} b) at t = {t:.6g} s"

    def _ending_violated_record(self, rec: Recorder) -> tuple[str, float, str]:
        """The last record (a step's or an interpolated one) has e1 at or past its bound."""
        t_hit = float(rec.t[rec.k - 1])
        e1_, ka_, kb_ = self._last_e1_bounds(rec)
        return "constraint_violated", t_hit, self._violation_message(t_hit, e1_, (ka_, kb_))

    @staticmethod
    def _diverged_message(t: float) -> str:
        return f"the state diverged (non-finite, |q| > {DIVERGENCE_Q:g} or |dq| > {K.DIVERGENCE_DQ:g}) at t = {t:.6g} s"

    def _ending_max_steps(self, t: float, max_steps: int, comp: int) -> tuple[str, float, str]:
        return (
            "max_steps_reached",
            t,
            (
                f"after {max_steps} steps the run reached only t = {t:.6g} s (mean step "
                f"{t / max(self.accepted, 1):.3g} s); the step is limited by {self._component_joint(comp)}: "
                "raise rtol/atol or look at that joint's gains, limits and inertia"
            ),
        )

    def _ending_too_small(self, t: float, hmin: float, rtol: float, atol: float, comp: int) -> tuple[str, float, str]:
        return (
            "step_too_small",
            t,
            (
                f"at t = {t:.6g} s the error estimate needs a step below {hmin:g} s; it is largest in "
                f"{self._component_joint(comp)}: raise rtol/atol ({rtol:g}/{atol:g}) or look at that "
                "joint's gains and limits"
            ),
        )

    def _floor_reason(self, flag: int, hmin: float) -> str:
        """Why every step down to hmin failed (the stage's flag): a barrier crossing or an overflow."""
        if flag & K.OUTSIDE_BARRIER:
            joint, ratio = self._worst_joint(self.e1_row, self.stage_bounds)
            return (
                f"every step down to {hmin:g} s puts joint {joint!r} outside the barrier "
                f"(|e1| = {ratio:.4g} b at a stage; the accepted state is inside): the error is being "
                "driven into the bound; raise b, the gains or the effort limits, or slow the reference"
            )
        return f"every step down to {hmin:g} s overflows (non-finite): the closed loop is unstable"

    def _interrupted(self, t: float, rec: Recorder) -> tuple[str, float, str]:
        rec.add_final(t, self.work)
        return "interrupted", t, f"interrupted by the user at t = {t:.6g} s"
