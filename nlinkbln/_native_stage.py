"""The integration loops, written once (fixed-step RK4 :func:`rk4_run`, Dormand-Prince 5(4)
:func:`dp_run`), and their stage: one compiled call for the law's kernels, Pinocchio's terms and the
plant's ABA through the compiled shim (:mod:`nlinkbln._native`), or a stage written in Python
reached through a C callback.

:func:`native_stage` is what :func:`nlinkbln._loop.bind_law` and the plant's ABA do in Python,
in one kernel: the controller's first kernel, then (``terms`` 2) RNEA at the stage's state and
acceleration and the Coriolis matrix, or (``terms`` 1) gravity, or (``terms`` 3) M(q) acc as RNEA at
zero velocity minus gravity, then its finish kernel, then the
true plant's ABA into ``out``. The same kernels and the same Pinocchio algorithms run in the same
order on the same arrays, so it gives the Python path's numbers (the tests compare them).

The package's laws are dispatched on their record type at compile time (``_first``/``_finish``
below): the kernel is cached once per law record type, never specialised on a type of a user's
module.

Every run goes through the same two loops. A run the shim cannot take (a controller with kernels of
its own, a model with mimic joints, a reference written in Python, no shim built) passes, in place
of the shim's addresses ``fns``, the address of a C function that calls its stage in Python
(:class:`nlinkbln._loop.StageCallback`); :func:`run_stage` picks the call at compile time from the
type of ``fns`` (an array: the shim; an integer: the callback), so the shim's loop pays nothing for
it. A stage that raised in Python returns the ABORT flag and the loop stops where it is.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, types
from numba.extending import overload

from ._callback import call_address
from ._integrate import (
    ABORT,
    ARK_AI,
    ARK_E,
    ARK_GAMMA,
    INTEG_ARK,
    NONFINITE,
    OUTSIDE_BARRIER,
    RK4_FINISH,
    dp_accept,
    dp_error,
)
from ._records import address
from .controllers.common import prepare
from .controllers.law import LawType, law_finish, law_stage
from .controllers.model_based import ModelLawType, PDLawType, model_finish, model_prepare, pd_finish
from .controllers.nn_velocity import NNVLawType, nnv_finish, nnv_prepare
from .controllers.rbf_blf import RBFLawType, rbf_stage

__all__ = [
    "TERMS", "ark_error", "ark_stages", "dense_coefficients", "dp_run", "dp_stages", "interpolate", "native_kernels", "native_stage",
    "record_row", "rk4_run", "run_stage",
]  # fmt: skip

#: a controller's ``terms`` as the kernel's code
TERMS = {"none": 0, "gravity": 1, "rnea+coriolis": 2, "inertia": 3}

#: the package's kernel tuples this module runs (a controller declaring one of these runs natively)
_KERNELS = {
    (rbf_stage,): RBFLawType,
    (law_stage,): LawType,
    (prepare, law_finish): LawType,
    (model_prepare, model_finish): ModelLawType,
    (prepare, pd_finish): PDLawType,
    (nnv_prepare, nnv_finish): NNVLawType,
}


def native_kernels(kernels: tuple[Any, ...]) -> bool:
    """Whether a controller's ``kernels`` are ones :func:`native_stage` runs."""
    return tuple(kernels) in _KERNELS


def _first(s, t, h, sys, law, ddq, terms):  # pragma: no cover - replaced by its overload when compiled
    raise NotImplementedError


def _finish(s, t, h, sys, law, R, C):  # pragma: no cover - replaced by its overload when compiled
    raise NotImplementedError


@overload(_first, inline="always")
def _first_for(s, t, h, sys, law, ddq, terms):
    if isinstance(law, RBFLawType):
        return lambda s, t, h, sys, law, ddq, terms: rbf_stage(s, t, h, sys, law, ddq)
    if isinstance(law, NNVLawType):
        return lambda s, t, h, sys, law, ddq, terms: nnv_prepare(s, t, h, sys, law, ddq)
    if isinstance(law, ModelLawType):
        return lambda s, t, h, sys, law, ddq, terms: model_prepare(s, t, h, sys, law, ddq)
    if isinstance(law, PDLawType):
        return lambda s, t, h, sys, law, ddq, terms: prepare(s, t, h, sys, law, ddq)
    if isinstance(law, LawType):

        def first(s, t, h, sys, law, ddq, terms):
            if terms == 0:
                return law_stage(s, t, h, sys, law, ddq)
            return prepare(s, t, h, sys, law, ddq)

        return first
    return None


@overload(_finish, inline="always")
def _finish_for(s, t, h, sys, law, R, C):
    if isinstance(law, ModelLawType):
        return lambda s, t, h, sys, law, R, C: model_finish(s, t, h, sys, law, R, C)
    if isinstance(law, PDLawType):
        return lambda s, t, h, sys, law, R, C: pd_finish(s, t, h, sys, law, R, C)
    if isinstance(law, LawType):
        return lambda s, t, h, sys, law, R, C: law_finish(s, t, h, sys, law, R, C)
    if isinstance(law, NNVLawType):
        return lambda s, t, h, sys, law, R, C: nnv_finish(s, t, h, sys, law, R, C)
    if isinstance(law, RBFLawType):  # no terms: never called
        return lambda s, t, h, sys, law, R, C: 0
    return None


@njit(cache=True)
def native_stage(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, out):
    """Stage s of the step [t, t + h]: the law (its kernels and ``terms``: 0 none, 1 gravity,
    2 RNEA and Coriolis of the ``nominal`` model, 3 M(q) acc), then the ``plant``'s ABA at (q, q', u) into
    ``out``. ``fns`` are the shim's addresses (aba, rnea, coriolis, gravity), ``plant`` and
    ``nominal`` its model handles; ``qp``, ``dq``, ``acc``, ``u`` the workspace's Pinocchio
    configuration, stage velocity, RNEA acceleration and plant input. Returns the law's flag
    (NONFINITE if Pinocchio threw)."""
    flag = _first(s, t, h, sys, law, ddq, terms)
    bad = 0
    if terms != 0:
        s2 = 0 if s == RK4_FINISH else s
        if terms == 2:
            bad |= call_address(fns[1], (nominal, address(qp), address(dq), address(acc), address(R)))
            bad |= call_address(fns[2], (nominal, address(qp), address(dq), address(C)))
        elif terms == 3:  # M(q) acc = RNEA(q, 0, acc) - G(q); C's first row as the zero velocity, then G
            n = R.size
            for i in range(n):
                C[0, i] = 0.0
            bad |= call_address(fns[1], (nominal, address(qp), address(C), address(acc), address(R)))
            bad |= call_address(fns[3], (nominal, address(qp), address(C)))
            for i in range(n):
                R[i] -= C[0, i]
                C[0, i] = 0.0
        else:
            bad |= call_address(fns[3], (nominal, address(qp), address(R)))
        flag |= _finish(s2, t, h, sys, law, R, C)
    bad |= call_address(fns[0], (plant, address(qp), address(dq), address(u), address(out)))
    if bad != 0:
        flag |= NONFINITE
    return flag


# ---- the stage every loop calls: the shim's, or a Python stage's callback ----------------------
def run_stage(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, out):  # pragma: no cover
    """Stage s of the step [t, t + h], q'' into ``out``: :func:`native_stage` when ``fns`` holds the
    shim's addresses; else ``fns`` is the address of a stage written in Python
    (:class:`nlinkbln._loop.StageCallback`): the previous q'' ``ddq`` is copied into ``acc``,
    ``flag = fns(s, t, h)`` runs the stage, and its q'' is read from ``R``. Replaced by its
    overload when compiled."""
    raise NotImplementedError


def aborted(fns, flag):  # pragma: no cover - replaced by its overload when compiled
    """Whether a stage's ``flag`` says its Python callback raised (never, through the shim)."""
    raise NotImplementedError


@overload(run_stage, inline="always")
def _run_stage_for(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, out):
    if isinstance(fns, types.Integer):

        def callback(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, out):
            for i in range(acc.shape[0]):
                acc[i] = ddq[i]
            flag = call_address(fns, (np.int64(s), np.float64(t), np.float64(h)))
            for i in range(out.shape[0]):
                out[i] = R[i]
            return flag

        return callback

    def shim(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, out):
        return native_stage(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, out)

    return shim


@overload(aborted, inline="always")
def _aborted_for(fns, flag):
    if isinstance(fns, types.Integer):
        return lambda fns, flag: (flag & ABORT) != 0
    return lambda fns, flag: False


# ---- records ----------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def record_row(k, t, y0, wrec, n, finite_only, rt, ry, rout, rwn, blocks):
    """Row k of the recorder's arrays (time ``rt``, state ``ry``, outputs ``rout``, weight norms
    ``rwn`` over z's ``blocks``) from the state ``y0`` and the law's outputs ``wrec``; False (and
    nothing written) when ``finite_only`` and those are not finite: a diverged run keeps finite
    rows. :class:`nlinkbln._loop.Recorder` and both loops write their rows with it."""
    if finite_only:
        for i in range(2 * n):
            if not math.isfinite(y0[i]):
                return False
        for a in range(wrec.shape[0]):
            for i in range(n):
                if not math.isfinite(wrec[a, i]):
                    return False
    rt[k] = t
    for i in range(2 * n):
        ry[k, i] = y0[i]
    for a in range(wrec.shape[0]):
        for i in range(n):
            rout[k, a, i] = wrec[a, i]
    block_norms(y0, 2 * n, blocks, rwn[k])
    return True


@njit(cache=True)
def block_norms(y, start, blocks, out):
    """out[b] = the 2-norm of y[start + blocks[b, 0] : start + blocks[b, 1]] (the weight norms a
    record holds)."""
    for b in range(blocks.shape[0]):
        acc = 0.0
        for i in range(start + blocks[b, 0], start + blocks[b, 1]):
            acc += y[i] * y[i]
        out[b] = math.sqrt(acc)


@njit(cache=True, inline="always")
def _outside(e1, ka, kb, n):
    """Some joint's e1 at or past the bound of its side (:func:`nlinkbln.result.bound_ratio` >= 1)."""
    for i in range(n):
        v = e1[i]
        if v > 0.0:
            if v >= kb[i]:
                return True
        elif -v >= ka[i] and not (v == 0.0 and ka[i] == 0.0):
            return True
    return False


# ---- fixed-step RK4 ---------------------------------------------------------------------------
#: rk4_run's return codes: the run ended (its flag says how), a stage of a step failed, a progress
#: report is due, a stage written in Python raised
RK4_DONE, RK4_STAGE_FAILED, RK4_REPORT, RK4_ABORTED = 0, 1, 2, 3
#: rk4_run's ``io`` slots: the step j, resume (1: stage 0 of step j is done), the record count,
#: the flag, the failed stage (1-3), whether step j's start is recorded
IO_J, IO_RESUME, IO_K, IO_FLAG, IO_FAILED, IO_RECORDED = 0, 1, 2, 3, 4, 5


@njit(cache=True)
def rk4_run(io, nsteps, record_every, report, dt, h_last, duration, fatal, stop_unconstrained, rows,
            sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq, ddq0,
            y0, wrec, rt, ry, rout, rwn, blocks):  # fmt: skip
    """Fixed-step RK4, the one loop of :meth:`nlinkbln._loop.Loop.run_rk4`: from step ``io[IO_J]``
    on, every stage by :func:`run_stage`, every ``record_every``-th step's state into the
    recorder's arrays (``rt``, ``ry``, ``rout``, ``rwn``; weight norms over z's ``blocks``), until
    the run ends, a stage of a step fails (the step's start restored in ``ddq``), a stage written in
    Python raised or a progress report is due (every ``report`` steps). ``rows`` are the e1, ka and
    kb rows of the outputs. Returns one of the RK4_* codes; ``io`` holds where it stopped."""
    n = dq.shape[0]
    j, resume, k = io[IO_J], io[IO_RESUME], io[IO_K]
    e1r, kar, kbr = rows[0], rows[1], rows[2]
    while True:
        if resume == 0:
            t = j * dt if j < nsteps else duration
            hp = h_last if j == nsteps else dt
            flag = run_stage(RK4_FINISH if j else 0, t, hp, sys, law, ddq, terms, fns, plant, nominal,
                             qp, dq, acc, u, R, C, ddq)  # fmt: skip
            if aborted(fns, flag):
                io[IO_J], io[IO_K], io[IO_FLAG] = j, k, flag
                return RK4_ABORTED
            recorded = j % record_every == 0 or j == nsteps or (flag & fatal) != 0
            io[IO_RECORDED] = 1 if recorded else 0
            if recorded:
                if record_row(k, t, y0, wrec, n, (flag & NONFINITE) != 0, rt, ry, rout, rwn, blocks):
                    k += 1
                if stop_unconstrained and k > 0 and _outside(rout[k - 1, e1r], rout[k - 1, kar], rout[k - 1, kbr], n):
                    flag |= OUTSIDE_BARRIER
                    io[IO_J], io[IO_K], io[IO_FLAG] = j, k, flag
                    return RK4_DONE
            if (flag & fatal) != 0 or j == nsteps:
                io[IO_J], io[IO_K], io[IO_FLAG] = j, k, flag
                return RK4_DONE
            if report > 0 and j % report == 0:
                io[IO_J], io[IO_RESUME], io[IO_K], io[IO_FLAG] = j, 1, k, flag
                return RK4_REPORT
        resume = 0
        t = j * dt
        h = h_last if j == nsteps - 1 else dt
        for i in range(n):
            ddq0[i] = ddq[i]
        for st in range(1, 4):
            f = run_stage(st, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq)
            if aborted(fns, f):
                io[IO_J], io[IO_RESUME], io[IO_K], io[IO_FLAG] = j, 0, k, f
                return RK4_ABORTED
            if (f & fatal) != 0:
                for i in range(n):
                    ddq[i] = ddq0[i]
                io[IO_J], io[IO_RESUME], io[IO_K], io[IO_FLAG], io[IO_FAILED] = j, 0, k, f & fatal, st
                return RK4_STAGE_FAILED
        j += 1


# ---- Dormand-Prince 5(4) ----------------------------------------------------------------------
@njit(cache=True)
def dp_stages(t, h, bad, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq):
    """Stages 1-6 of a Dormand-Prince step [t, t + h] by :func:`run_stage`, from ``ddq`` (stage
    0's q'', replaced by each stage's): 0, or 16 s + flag for the first stage s whose flag has a
    ``bad`` bit or says its Python stage raised (the loop rejects the step there, or stops)."""
    for s in range(1, 7):
        f = run_stage(s, t, h, sys, law, ddq, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq)
        if (f & bad) != 0 or aborted(fns, f):
            return 16 * s + f
    return 0


#: the additive pair's simplified Newton iteration: at most this many evaluations per implicit
#: stage, converged when every correction is under NEWTON_TOL of the error's scale; its Jacobian is
#: kept for JACOBIAN_AGE steps unless a stage needed over SLOW_NEWTON evaluations or a step failed
NEWTON_ITERATIONS, NEWTON_TOL, JACOBIAN_AGE, SLOW_NEWTON = 7, 1e-3, 20, 3


@njit(cache=True)
def _ark_jacobian(s, t, h, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, wrec, ddq, av, jw):
    """d q'' / d q' at stage s's state by one forward difference per joint (the law, the plant, its
    damping), into jw[0], when the kept one is too old (``av[3, 0]``: its age in steps, < 0: none);
    jw[1] = (I - h GAMMA J)^-1, the Newton matrix's inverse. Returns a flag."""
    n = ddq.shape[0]
    vs, dprev, scratch = wrec.vs, av[1], av[2]
    jac, winv = jw[0], jw[1]
    if av[3, 0] < 0.0 or av[3, 0] >= JACOBIAN_AGE:
        av[3, 0] = 0.0
        for i in range(n):
            v = vs[i]
            dv = 1e-7 * max(1.0, abs(v))
            vs[i] = v + dv
            f = run_stage(s, t, h, sys, law, dprev, terms, fns, plant, nominal, qp, dq, acc, u, R, C, scratch)
            vs[i] = v
            if (f & NONFINITE) != 0 or aborted(fns, f):
                av[3, 0] = -1.0
                return f
            for r in range(n):
                jac[r, i] = (scratch[r] - ddq[r]) / dv
    g = h * ARK_GAMMA
    for r in range(n):
        for c in range(n):
            winv[r, c] = (1.0 if r == c else 0.0) - g * jac[r, c]
    winv[:, :] = np.linalg.inv(winv)
    return 0


@njit(cache=True)
def ark_stages(t, h, bad, rtol, atol, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, wrec, ddq, av, jw):
    """Stages 1-6 of an additive-pair step [t, t + h] (:data:`nlinkbln._integrate.ARK_AI`): each
    implicit stage's velocity v_s = v0 + h sum_(m<s) ai_sm k_m + h GAMMA q''(stage s at v_s) by a
    simplified Newton iteration on v_s (its matrix from :func:`_ark_jacobian` at stage 1), the
    previous stage's v_s its start. ``av`` rows: the right side r, stage s - 1's q'', scratch;
    ``jw``: the Jacobian and the Newton matrix's inverse. Returns 0 or 16 s + flag as
    :func:`dp_stages` (a stage that does not converge: 16 s + 0)."""
    n = ddq.shape[0]
    y0, ys, k, vs = wrec.y0, wrec.ys, wrec.k, wrec.vs
    ny = wrec.ny
    rv, dprev, winv = av[0], av[1], jw[1]
    g = h * ARK_GAMMA
    for s in range(1, 7):
        for i in range(n):
            dprev[i] = ddq[i]  # stage s - 1's q'' (stored into k by stage s's kernel)
        if s == 6:
            f = run_stage(6, t, h, sys, law, dprev, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq)
            if (f & bad) != 0 or aborted(fns, f):
                return 16 * s + f
            if av[3, 0] >= 0.0:
                av[3, 0] += 1.0
            return 0
        o = (s - 1) * (s + 2) // 2
        for i in range(n):
            a = 0.0
            for m in range(s - 1):
                a += ARK_AI[o + m] * k[m * ny + n + i]
            a += ARK_AI[o + s - 1] * dprev[i]
            rv[i] = y0[n + i] + h * a
            vs[i] = y0[n + i] if s == 1 else ys[n + i]
        done = False
        for it in range(NEWTON_ITERATIONS):
            f = run_stage(s, t, h, sys, law, dprev, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq)
            if (f & bad) != 0 or aborted(fns, f):
                return 16 * s + f
            if s == 1 and it == 0:
                f = _ark_jacobian(
                    s, t, h, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, wrec, ddq, av, jw
                )
                if f != 0:
                    return 16 * s + f
            worst = 0.0
            for r in range(n):
                corr = 0.0
                for c in range(n):
                    corr -= winv[r, c] * (vs[c] - rv[c] - g * ddq[c])
                av[2, r] = corr
                worst = max(worst, abs(corr) / (atol + rtol * abs(vs[r])))
            if worst <= NEWTON_TOL:
                done = True
                break
            for r in range(n):
                vs[r] += av[2, r]
        if it >= SLOW_NEWTON:
            av[3, 0] = -1.0  # a new Jacobian for the next step
        if not done:
            av[3, 0] = -1.0
            return 16 * s
    return 0


@njit(cache=True)
def ark_error(h, wrec, ddq_last, rtol, atol, winv, scratch):
    """:func:`nlinkbln._integrate.dp_error` for the additive pair, its velocity block filtered by the
    Newton matrix's inverse (I - h GAMMA J)^-1 (Shampine's estimate for stiff components, as
    RADAU5's: the damped mode's error decays within the step instead of setting it). Returns (err, j)."""
    y0, ys, k = wrec.y0, wrec.ys, wrec.k
    n, ny = wrec.n, wrec.ny
    for i in range(n):
        k[6 * ny + n + i] = ddq_last[i]
    for i in range(n):
        acc = 0.0
        for m in range(6):
            acc += ARK_E[m] * k[m * ny + n + i]
        scratch[i] = h * acc
    err, jmax = 0.0, 0
    lo, hi = wrec.ex_lo, wrec.ex_hi
    for j in range(ny):
        if lo <= j < hi:  # computed exactly by the stage kernel
            continue
        if n <= j < 2 * n:
            e = 0.0
            for c in range(n):
                e += winv[j - n, c] * scratch[c]
        else:
            acc = 0.0
            for m in range(6):
                acc += ARK_E[m] * k[m * ny + j]
            e = h * acc
        e = abs(e) / (atol + rtol * max(abs(y0[j]), abs(ys[j])))
        if not (e <= err):  # NaN counts as the largest
            err, jmax = e, j
            if not math.isfinite(e):
                return math.inf, j
    return err, jmax


@njit(cache=True)
def dense_coefficients(h, y0, ys, k, w, r):
    """Hairer's continuous extension of the step [t, t + h] just taken (before it is accepted):
    the rows of ``r`` (5, ny) with y(t + theta h) = r0 + theta (r1 + (1 - theta) (r2 + theta (r3 +
    (1 - theta) r4))); ``w`` the weights of the fifth (:data:`nlinkbln._integrate.DP_DENSE`)."""
    for j in range(y0.shape[0]):
        dy = ys[j] - y0[j]
        b = h * k[0, j] - dy
        acc = 0.0
        for m in range(7):
            acc += w[m] * k[m, j]
        r[0, j], r[1, j], r[2, j] = y0[j], dy, b
        r[3, j] = dy - h * k[6, j] - b
        r[4, j] = h * acc


@njit(cache=True)
def interpolate(th, r, y):
    """y = the continuous extension (rows ``r`` of :func:`dense_coefficients`) at theta = ``th``."""
    for j in range(y.shape[0]):
        y[j] = r[0, j] + th * (r[1, j] + (1.0 - th) * (r[2, j] + th * (r[3, j] + (1.0 - th) * r[4, j])))


#: dp_run's return codes (what ended the call; the Python side turns each into a status and message)
DP_COMPLETED, DP_MAX_STEPS, DP_VIOLATED_STEP, DP_FLOOR, DP_DIVERGED, DP_VIOLATED_RECORD, DP_TOO_SMALL, DP_REPORT = (
    range(8)
)
#: a stage written in Python raised
DP_ABORTED = 8
#: dp_run's ``fs`` slots (floats) and ``io`` slots (ints)
FS_T, FS_H, FS_ERR_OLD, FS_T_REC, FS_NEXT_REPORT = range(5)
DIO_K, DIO_K_REC, DIO_LAST_REJECT, DIO_COMP, DIO_ACCEPTED, DIO_REJECTED, DIO_FLAG = range(7)


@njit(cache=True)
def _record_between(t_rec, t_old, t, coeffs, kk, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C,
                    y0, k, wout, scratch, keep_y, keep_k, keep_rec, rt, ry, rout, rwn, blocks):  # fmt: skip
    """Record the law at the continuous extension's state at t_rec in (t_old, t): stage 0 there,
    the workspace's accepted state, first slope and outputs restored after. Returns (the record
    count, the stage's flag)."""
    n = dq.shape[0]
    th = (t_rec - t_old) / (t - t_old)
    for j in range(y0.shape[0]):
        keep_y[j] = y0[j]
        keep_k[j] = k[0, j]
    for a in range(wout.shape[0]):
        for i in range(n):
            keep_rec[a, i] = wout[a, i]
    interpolate(th, coeffs, y0)
    for i in range(n):
        scratch[i] = 0.0
    f_rec = run_stage(0, t_rec, 0.0, sys, law, scratch, terms, fns, plant, nominal, qp, dq, acc, u, R, C, scratch)
    if not aborted(fns, f_rec) and record_row(kk, t_rec, y0, wout, n, True, rt, ry, rout, rwn, blocks):
        kk += 1
    for j in range(y0.shape[0]):
        y0[j] = keep_y[j]
        k[0, j] = keep_k[j]
    for a in range(wout.shape[0]):
        for i in range(n):
            wout[a, i] = keep_rec[a, i]
    return kk, f_rec


@njit(cache=True)
def _records_through(t_old, t, t_rec, k_rec, kk, record_dt, duration, constrained, stop_unconstrained, rows, coeffs,
                     sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C,
                     y0, k, wout, scratch, keep_y, keep_k, keep_rec, rt, ry, rout, rwn, blocks):  # fmt: skip
    """Every record time up to the accepted step's end t: on the step its own state, between steps
    the continuous extension. Returns (t_rec, k_rec, kk, code): DP_VIOLATED_RECORD when a record
    is at or past the bound (and the run stops), DP_ABORTED when a Python stage raised, else
    DP_COMPLETED."""
    n = dq.shape[0]
    e1r, kar, kbr = rows[0], rows[1], rows[2]
    while t_rec <= t * (1 + 1e-12) and t_rec <= duration * (1 + 1e-12):
        f_rec = 0
        if abs(t_rec - t) <= 1e-12 * max(1.0, t):  # on the step: its own state
            if record_row(kk, t, y0, wout, n, False, rt, ry, rout, rwn, blocks):
                kk += 1
        else:
            kk, f_rec = _record_between(t_rec, t_old, t, coeffs, kk, sys, law, terms, fns, plant, nominal, qp, dq,
                                        acc, u, R, C, y0, k, wout, scratch, keep_y, keep_k, keep_rec,
                                        rt, ry, rout, rwn, blocks)  # fmt: skip
            if aborted(fns, f_rec):
                return t_rec, k_rec, kk, DP_ABORTED
        k_rec += 1
        t_rec = k_rec * record_dt
        if ((f_rec & OUTSIDE_BARRIER) != 0 and constrained) or (
            stop_unconstrained and kk > 0 and _outside(rout[kk - 1, e1r], rout[kk - 1, kar], rout[kk - 1, kbr], n)
        ):
            return t_rec, k_rec, kk, DP_VIOLATED_RECORD
    return t_rec, k_rec, kk, DP_COMPLETED


@njit(cache=True, inline="always")
def _next_step(h, h_nat, err, err_old, last_reject, landing):
    """Hairer's DOPRI5 PI controller after an accepted step: growth in [0.2, 10], none right after
    a rejection; a step shortened to land (on the duration, a noise boundary) grows from its natural
    length ``h_nat``. Returns (the next step, the error kept for the next)."""
    q = max(0.1, min(5.0, err**0.17 / err_old**0.04 / 0.9))
    growth = min(1.0, 1.0 / q) if last_reject else 1.0 / q
    h_next = h * growth if not landing or growth < 1.0 else max(h * growth, h_nat)
    return h_next, max(err, 1e-4)


@njit(cache=True, inline="always")
def _stages(t, h, bad, rtol, atol, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, wrec, ddq, av, jw):
    """One step's stages by the run's integrator (``wrec.integrator``): the additive pair's
    (:func:`ark_stages`) or Dormand-Prince's (:func:`dp_stages`); their failure code."""
    if wrec.integrator == INTEG_ARK:
        return ark_stages(t, h, bad, rtol, atol, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, wrec,
                          ddq, av, jw)  # fmt: skip
    return dp_stages(t, h, bad, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq)


@njit(cache=True, inline="always")
def _error(h, wrec, ddq, rtol, atol, av, jw):
    """(the step's scaled error, its dominant component) by the run's integrator's embedded pair."""
    if wrec.integrator == INTEG_ARK:
        return ark_error(h, wrec, ddq, rtol, atol, jw[1], av[2])
    return dp_error(h, wrec, ddq, rtol, atol)


@njit(cache=True)
def dp_run(fs, io, duration, record_dt, hmax, rtol, atol, hmin, max_steps, noise, bad, constrained,
           stop_unconstrained, report_dt, chunk, rows, w,
           sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq0,
           wrec, y0, ys, k, wout, ddq, scratch, coeffs, keep_y, keep_k, keep_rec,
           rt, ry, rout, rwn, blocks, av, jw):  # fmt: skip
    """Dormand-Prince 5(4) (or the additive pair, ``wrec.integrator``: :func:`ark_stages`), the one adaptive loop of :meth:`nlinkbln._loop.Loop.run_adaptive`:
    rejection at the barrier, Hairer's PI controller, steps landing on the noise's hold boundaries,
    records from the continuous extension. Runs from the state in ``fs``/``io`` until the run ends
    or ends early (the DP_* code says how; the record that goes with it is written) or ``chunk``
    steps or ``report_dt`` of time have passed (DP_REPORT: call again to go on)."""
    n = dq.shape[0]
    t, h, err_old, t_rec, next_report = fs[FS_T], fs[FS_H], fs[FS_ERR_OLD], fs[FS_T_REC], fs[FS_NEXT_REPORT]
    kk, k_rec, last_reject, comp = io[DIO_K], io[DIO_K_REC], io[DIO_LAST_REJECT] == 1, io[DIO_COMP]
    accepted, rejected = io[DIO_ACCEPTED], io[DIO_REJECTED]
    flag = 0
    code = DP_COMPLETED
    taken = 0
    while t < duration * (1 - 1e-12):
        if taken >= chunk or t >= next_report:
            code = DP_REPORT
            break
        if accepted + rejected >= max_steps:
            code = DP_MAX_STEPS
            break
        t_break = duration
        if noise > 0.0:
            t_break = min(t_break, (math.floor(t / noise + 1e-9) + 1) * noise)
        h = min(h, hmax)
        h_nat = h
        landing = t + h >= t_break - 1e-12 * max(1.0, t_break)
        if landing:
            h = t_break - t
        ddq[:] = ddq0
        c = _stages(t, h, bad, rtol, atol, sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C, wrec, ddq,
                    av, jw)  # fmt: skip
        taken += 1
        if c != 0:
            fail, flag = c >> 4, c & 15
            if aborted(fns, flag):
                code = DP_ABORTED
                break
            at_floor = h <= hmin * 1.000001
            if fail == 6 and at_floor and (flag & NONFINITE) == 0 and dp_error(h, wrec, ddq, rtol, atol)[0] <= 1.0:
                dp_accept(wrec)  # an accurate step whose new state is outside: a real violation
                t = t_break if landing else t + h
                accepted += 1
                if record_row(kk, t, y0, wout, n, False, rt, ry, rout, rwn, blocks):
                    kk += 1
                code = DP_VIOLATED_STEP
                break
            rejected += 1
            last_reject = True
            if at_floor:
                code = DP_FLOOR
                break
            h = max(0.25 * h, hmin)
            continue
        err, comp = _error(h, wrec, ddq, rtol, atol, av, jw)
        if not (err <= 1.0):
            rejected += 1
            last_reject = True
            h_new = h * max(0.2, 0.9 / err**0.17)
            if h_new < hmin:
                code = DP_TOO_SMALL
                break
            h = h_new
            continue
        t_new = t_break if landing else t + h
        if t_rec < t_new * (1 - 1e-12):
            dense_coefficients(h, y0, ys, k, w, coeffs)
        flag = dp_accept(wrec)
        t_old, t = t, t_new
        ddq0[:] = ddq
        accepted += 1
        if (flag & NONFINITE) != 0:
            if record_row(kk, t, y0, wout, n, True, rt, ry, rout, rwn, blocks):
                kk += 1
            code = DP_DIVERGED
            break
        if noise > 0.0 and landing and abs(t / noise - round(t / noise)) < 1e-9:
            # a new noise sample starts here: stage 0 again (first-same-as-last would carry the
            # last sample's slope into the new interval)
            f0 = run_stage(0, t, h, sys, law, ddq0, terms, fns, plant, nominal, qp, dq, acc, u, R, C, ddq0)
            if aborted(fns, f0):
                code = DP_ABORTED
                break
        t_rec, k_rec, kk, code = _records_through(
            t_old, t, t_rec, k_rec, kk, record_dt, duration, constrained, stop_unconstrained, rows, coeffs,
            sys, law, terms, fns, plant, nominal, qp, dq, acc, u, R, C,
            y0, k, wout, scratch, keep_y, keep_k, keep_rec, rt, ry, rout, rwn, blocks,
        )  # fmt: skip
        if code != DP_COMPLETED:
            break
        h, err_old = _next_step(h, h_nat, err, err_old, last_reject, landing)
        last_reject = False
    fs[FS_T], fs[FS_H], fs[FS_ERR_OLD], fs[FS_T_REC] = t, h, err_old, t_rec
    io[DIO_K], io[DIO_K_REC], io[DIO_LAST_REJECT], io[DIO_COMP] = kk, k_rec, 1 if last_reject else 0, comp
    io[DIO_ACCEPTED], io[DIO_REJECTED], io[DIO_FLAG] = accepted, rejected, flag
    return code
