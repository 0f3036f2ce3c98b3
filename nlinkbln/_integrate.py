"""The integrators' compiled bookkeeping: the workspace record and the RK4 / Dormand-Prince steps.

The state is y = [q, q', z]. A step evaluates stages: stage s forms its state y_s from y0 and the
slopes k_0..k_(s-1) (:func:`stage_state`), the controller's kernel fills the slope k_s (all of it
but q'', which Pinocchio's ABA supplies next) and the generalized force u for ABA. RK4 completes
with :func:`rk4_finish`; Dormand-Prince with :func:`dp_error` and :func:`dp_accept`.

The workspace (:class:`WorkRecord`) also holds the stage's named outputs (``tau``, ``dtau``,
``e1``, ``e2``, ``qd``, ``dqd``, ``x2``, ``fdis``, ``bar``, ``ka``, ``kb``: rows of ``out``, in the order of
:data:`OUTPUTS`) and ``rec``, their copy at the accepted state that a record keeps.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.experimental import structref

from ._records import FP, INT, Record, RecordProxy, address, keep

__all__ = ["OUTPUTS", "Workspace"]

#: The named stage outputs, in the row order of ``out`` and ``rec``.
OUTPUTS = ("tau", "dtau", "e1", "e2", "qd", "dqd", "x2", "fdis", "bar", "ka", "kb")
N_OUT = len(OUTPUTS)

#: integrators (WorkRecord.integrator): RK4, Dormand-Prince, and Kennedy and Carpenter's additive pair
#: ARK4(3)6L[2]SA with the velocity equation implicit (stiff URDF damping: :data:`ARK_AE`)
INTEG_RK4, INTEG_DOPRI5, INTEG_ARK = 0, 1, 2
RK_A = (0.0, 0.5, 0.5, 1.0)
#: The stage code "complete the previous RK4 step, then stage 0" (saves a call per step).
RK4_FINISH = 7
#: Dormand-Prince 5(4) (Hairer, Norsett, Wanner, Solving ODEs I, Table 5.2): nodes c, the
#: lower triangle of A row by row (row s has s entries, from offset s (s - 1) / 2), and
#: E = b - b_hat, the error estimate's weights. Row 6 of A is b, so stage 6 is evaluated at
#: the step's new state (first same as last: it is the next step's stage 0).
DP_C = (0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0)
DP_A = (
    0.2,
    3.0 / 40.0, 9.0 / 40.0,
    44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0,
    19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0,
    9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0,
    35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0,
)  # fmt: skip
DP_E = (
    71.0 / 57600.0, 0.0, -71.0 / 16695.0, 71.0 / 1920.0, -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0,
)  # fmt: skip

#: Hairer's dense output of DOPRI5 (Shampine's continuous extension, 4th order): the weights of
#: stages 1, 3, 4, 5, 6, 7 (our k[0], k[2..6]) in its fifth coefficient.
DP_DENSE = (
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
)

#: ARK4(3)6L[2]SA (Kennedy and Carpenter, Appl. Numer. Math. 44 (2003) 139-181): an explicit RK on
#: q and z (:data:`ARK_AE`, the lower triangle row by row, as DP_A) and an L-stable, stiffly accurate
#: ESDIRK on the velocity (:data:`ARK_AI`, the lower triangle with its diagonal GAMMA: row s has
#: s + 1 entries from offset s (s + 1) / 2 - 1), sharing b (:data:`ARK_B`), the embedded 3rd-order
#: weights' difference :data:`ARK_E` and the nodes :data:`ARK_C`. Stages 0-5 are the pair's, stage
#: 6 is the new state y0 + h sum b_m k_m (first same as last, as Dormand-Prince's stage 6). The
#: implicit stages' velocity v_s = v0 + h sum_(m<s) ai_sm k_m + h GAMMA q''(t_s, q_s, v_s, z_s) is
#: solved by the loop (:func:`nlinkbln._native_stage.ark_stages`); the stage kernel reads it from
#: the workspace's ``vs``.
ARK_GAMMA = 0.25
ARK_C = (0.0, 0.5, 83.0 / 250.0, 31.0 / 50.0, 17.0 / 20.0, 1.0, 1.0)
ARK_AE = (
    0.5,
    13861.0 / 62500.0, 6889.0 / 62500.0,
    -116923316275.0 / 2393684061468.0, -2731218467317.0 / 15368042101831.0, 9408046702089.0 / 11113171139209.0,
    -451086348788.0 / 2902428689909.0, -2682348792572.0 / 7519795681897.0, 12662868775082.0 / 11960479115383.0,
    3355817975965.0 / 11060851509271.0,
    647845179188.0 / 3216320057751.0, 73281519250.0 / 8382639484533.0, 552539513391.0 / 3454668386233.0,
    3354512671639.0 / 8306763924573.0, 4040.0 / 17871.0,
)  # fmt: skip
ARK_AI = (
    0.25, 0.25,
    8611.0 / 62500.0, -1743.0 / 31250.0, 0.25,
    5012029.0 / 34652500.0, -654441.0 / 2922500.0, 174375.0 / 388108.0, 0.25,
    15267082809.0 / 155376265600.0, -71443401.0 / 120774400.0, 730878875.0 / 902184768.0, 2285395.0 / 8070912.0, 0.25,
    82889.0 / 524892.0, 0.0, 15625.0 / 83664.0, 69875.0 / 102672.0, -2260.0 / 8211.0, 0.25,
)  # fmt: skip
ARK_B = (82889.0 / 524892.0, 0.0, 15625.0 / 83664.0, 69875.0 / 102672.0, -2260.0 / 8211.0, 0.25, 0.0)
ARK_E = (
    82889.0 / 524892.0 - 4586570599.0 / 29645900160.0, 0.0, 15625.0 / 83664.0 - 178811875.0 / 945068544.0,
    69875.0 / 102672.0 - 814220225.0 / 1159782912.0, -2260.0 / 8211.0 + 3700637.0 / 11593932.0,
    0.25 - 61727.0 / 225920.0, 0.0,
)  # fmt: skip

# status flags returned by the kernels
OK, OUTSIDE_BARRIER, NONFINITE = 0, 1, 2
#: a stage written in Python raised (Ctrl-C, a user's reference failing): the compiled loops stop
#: and :class:`nlinkbln._loop.StageCallback` raises it again in Python
ABORT = 8
#: |q| or |q'| beyond these counts as divergence (before floating-point overflow).
DIVERGENCE_Q = 1e4
DIVERGENCE_DQ = 1e6


@structref.register
class WorkType(Record):
    """Numba type of :class:`WorkRecord`."""


class WorkRecord(RecordProxy):
    """The integrator's state, slopes and the stage's outputs (see the module docstring)."""


structref.define_boxing(WorkType, WorkRecord)
WORK_T = WorkType(
    [
        ("integrator", INT),
        ("n", INT),
        ("ny", INT),  # 2 n + nz
        ("y0", FP),  # the accepted state [q, q', z]
        ("ys", FP),  # the stage's state
        ("k", FP),  # slopes (7, ny): 4 used by RK4, 7 by Dormand-Prince; slope s at s ny
        ("qp", FP),  # the stage's Pinocchio configuration (nq,)
        ("u", FP),  # the generalized force for ABA
        ("tau_hold", FP),  # the torque at the start of the step (X_tau's "previous-step")
        ("out", FP),  # (len(OUTPUTS), n): the stage's outputs
        ("rec", FP),  # their copy at the accepted state
        ("tau", FP), ("dtau", FP), ("e1", FP), ("e2", FP), ("qd", FP), ("dqd", FP),
        ("x2", FP), ("fdis", FP), ("bar", FP), ("ka", FP), ("kb", FP),  # rows of out (ka, kb: -ka < e1 < kb)
        ("ddqd", FP), ("alpha", FP), ("dalpha", FP),  # q_d'', alpha (17), alpha'
        ("ex_lo", INT), ("ex_hi", INT),  # y[ex_lo:ex_hi]: computed exactly by the stage, out of the error estimate
        ("acc", FP),  # the acceleration the law's RNEA is evaluated at (alpha', or alpha' + v: velocity limits)
        ("vs", FP),  # ARK: the implicit stage's velocity (n,), set by the loop
    ]
)  # fmt: skip


@njit(cache=True)
def _new_work(integrator, y0, ys, k, qp, u, tau_hold, out, rec, ddqd, alpha, dalpha, acc, vs):
    r = structref.new(WORK_T)
    r.integrator, r.n, r.ny = integrator, u.size, y0.size
    r.ex_lo, r.ex_hi = 0, 0
    r.y0, r.ys, r.k, r.qp = address(y0), address(ys), address(k), address(qp)
    r.u, r.tau_hold, r.out, r.rec = address(u), address(tau_hold), address(out), address(rec)
    r.tau, r.dtau, r.e1, r.e2, r.qd = (
        address(out[0]),
        address(out[1]),
        address(out[2]),
        address(out[3]),
        address(out[4]),
    )
    r.dqd, r.x2, r.fdis, r.bar = address(out[5]), address(out[6]), address(out[7]), address(out[8])
    r.ka, r.kb = address(out[9]), address(out[10])
    r.ddqd, r.alpha, r.dalpha, r.acc = address(ddqd), address(alpha), address(dalpha), address(acc)
    r.vs = address(vs)
    return r


class Workspace:
    """The workspace's numpy arrays (shared with its record) for n joints, nq coordinates, nz states."""

    def __init__(self, n: int, nq: int, nz: int, integrator: int = INTEG_RK4) -> None:
        ny = 2 * n + nz
        self.n, self.nz, self.ny, self.integrator = n, nz, ny, integrator
        self.y0, self.ys, self.k = np.zeros(ny), np.zeros(ny), np.zeros((7, ny))
        self.qp, self.u, self.tau_hold = np.zeros(nq), np.zeros(n), np.zeros(n)
        self.out, self.rec = np.zeros((len(OUTPUTS), n)), np.zeros((len(OUTPUTS), n))
        self.ddqd, self.alpha, self.dalpha, self.acc = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self.vs = np.zeros(n)
        arrays = (self.y0, self.ys, self.k, self.qp, self.u, self.tau_hold, self.out, self.rec)
        arrays += (self.ddqd, self.alpha, self.dalpha, self.acc, self.vs)
        self.record = keep(_new_work(integrator, *arrays), arrays)

    def set_exact(self, block: slice | None) -> None:
        """The slice of z (None: none) its stage kernel computes exactly: left out of Dormand-Prince's error."""
        lo, hi = (0, 0) if block is None else (2 * self.n + block.start, 2 * self.n + block.stop)
        _set_exact(self.record, lo, hi)

    def set_integrator(self, integrator: int) -> None:
        """Switch the stage tableau (RK4, Dormand-Prince or the additive pair)."""
        self.integrator = integrator
        _set_integrator(self.record, integrator)

    def row(self, name: str, *, recorded: bool = True) -> np.ndarray:
        """A named output (a view): at the accepted state (``recorded``) or at the last stage."""
        return (self.rec if recorded else self.out)[OUTPUTS.index(name)]

    def z(self) -> np.ndarray:
        """The controller's state in y0 (a view)."""
        return self.y0[2 * self.n :]

    def zdot(self) -> np.ndarray:
        """The controller's state slope at stage 0 (a view)."""
        return self.k[0, 2 * self.n :]


@njit(cache=True)
def _set_exact(work, lo, hi):
    work.ex_lo, work.ex_hi = lo, hi


@njit(cache=True)
def _set_integrator(work, integrator):
    work.integrator = integrator


@njit(cache=True, inline="always")
def stage_c(work, s):
    """The node c_s of stage s: the stage's time is t + c_s h."""
    if work.integrator == INTEG_DOPRI5:
        return DP_C[s]
    if work.integrator == INTEG_ARK:
        return ARK_C[s]
    return RK_A[s]


@njit(cache=True, inline="always")
def joint_configuration(idx_q, continuous, q, qp, n):
    """Joint coordinates q (n) -> Pinocchio's configuration qp: a continuous joint's angle is
    stored as (cos, sin) from its index idx_q[i], any other joint's coordinate as is."""
    for i in range(n):
        iq = idx_q[i]
        if continuous[i] == 1:
            qp[iq] = math.cos(q[i])
            qp[iq + 1] = math.sin(q[i])
        else:
            qp[iq] = q[i]


@njit(cache=True)
def to_configuration(idx_q, continuous, q, qp):
    """:func:`joint_configuration` on arrays (for :meth:`~nlinkbln.robot.RobotModel.to_pinocchio`)."""
    joint_configuration(address(idx_q), address(continuous), address(q), address(qp), q.size)


@njit(cache=True, inline="always")
def stage_state(s, h, work, plant, ddq_prev):
    """Store the previous stage's q'' and form stage s's state and Pinocchio configuration.

    RK4 (stages 0-3): y_s = y0 + c_s h k_(s-1). Dormand-Prince (stages 0-6):
    y_s = y0 + h sum_m a_sm k_m. The additive pair (stages 0-6): q and z as Dormand-Prince's with
    its explicit tableau, the velocity the loop's implicit solution ``vs`` (stages 1-5); stage 6
    is y0 + h sum_m b_m k_m.
    """
    y0, ys, k, qp = work.y0, work.ys, work.k, work.qp
    n, ny = work.n, work.ny
    if s == 0:
        for j in range(ny):
            ys[j] = y0[j]
    else:
        kp = (s - 1) * ny
        for i in range(n):
            k[kp + n + i] = ddq_prev[i]
        if work.integrator == INTEG_DOPRI5:
            o = s * (s - 1) // 2
            for j in range(ny):
                acc = 0.0
                for m in range(s):
                    acc += DP_A[o + m] * k[m * ny + j]
                ys[j] = y0[j] + h * acc
        elif work.integrator == INTEG_ARK:
            _ark_state(s, h, work, y0, ys, k, n, ny)
        else:
            a = RK_A[s] * h
            for j in range(ny):
                ys[j] = y0[j] + a * k[kp + j]
    joint_configuration(plant.idx_q, plant.continuous, ys, qp, n)
    ks = s * ny
    for i in range(n):  # q' is the first slope block
        k[ks + i] = ys[n + i]


@njit(cache=True)
def _ark_state(s, h, work, y0, ys, k, n, ny):
    """The additive pair's stage s >= 1 (see :func:`stage_state`)."""
    vs = work.vs
    if s == 6:
        for j in range(ny):
            acc = 0.0
            for m in range(6):
                acc += ARK_B[m] * k[m * ny + j]
            ys[j] = y0[j] + h * acc
        return
    o = s * (s - 1) // 2
    for j in range(ny):
        if n <= j < 2 * n:
            ys[j] = vs[j - n]
        else:
            acc = 0.0
            for m in range(s):
                acc += ARK_AE[o + m] * k[m * ny + j]
            ys[j] = y0[j] + h * acc


@njit(cache=True, inline="always")
def _check(y0, ny, n):
    bad = False
    for j in range(ny):
        if not math.isfinite(y0[j]):
            bad = True
    for i in range(n):
        if not (abs(y0[i]) < DIVERGENCE_Q and abs(y0[n + i]) < DIVERGENCE_DQ):
            bad = True
    return NONFINITE if bad else OK


@njit(cache=True, inline="always")
def rk4_finish(h, work, ddq_last):
    """Complete the step: y0 += h/6 (k1 + 2 k2 + 2 k3 + k4); hold the stage-0 torque."""
    y0, k = work.y0, work.k
    n, ny = work.n, work.ny
    for i in range(n):
        k[3 * ny + n + i] = ddq_last[i]
    h6 = h / 6.0
    for j in range(ny):
        y0[j] = y0[j] + h6 * (k[j] + 2.0 * k[ny + j] + 2.0 * k[2 * ny + j] + k[3 * ny + j])
    th, tau = work.tau_hold, work.rec  # rec's first row is tau
    for i in range(n):
        th[i] = tau[i]
    return _check(y0, ny, n)


@njit(cache=True, inline="always")
def begin_stage(s, h, work, plant, ddq_prev):
    """Finish the previous RK4 step first when s == RK4_FINISH, then form stage s's state.

    Returns (flag, s), s being 0 after a finish.
    """
    flag = OK
    if s == RK4_FINISH:
        flag = rk4_finish(h, work, ddq_prev)
        s = 0
    stage_state(s, h, work, plant, ddq_prev)
    return flag, s


@njit(cache=True)
def dp_error(h, work, ddq_last, rtol, atol):
    """Store stage 6's q'' and return (err, j): the Dormand-Prince (or additive pair's) error estimate's max norm.

    err = max_j |h sum_m E_m k_mj| / (atol + rtol max(|y0_j|, |y5_j|)), where y5 is the
    candidate new state (stage 6's), and j is the component that attains it. err <= 1
    accepts the step.
    """
    y0, ys, k = work.y0, work.ys, work.k
    n, ny = work.n, work.ny
    for i in range(n):
        k[6 * ny + n + i] = ddq_last[i]
    err = 0.0
    jmax = 0
    lo, hi = work.ex_lo, work.ex_hi
    ark = work.integrator == INTEG_ARK
    for j in range(ny):
        if lo <= j < hi:  # computed exactly by the stage kernel
            continue
        acc = 0.0
        for m in range(7):
            acc += (ARK_E[m] if ark else DP_E[m]) * k[m * ny + j]
        sc = atol + rtol * max(abs(y0[j]), abs(ys[j]))
        e = abs(h * acc) / sc
        if not (e <= err):  # NaN counts as the largest
            err = e
            jmax = j
            if not math.isfinite(e):
                return math.inf, j
    return err, jmax


@njit(cache=True)
def dp_accept(work):
    """Take the step: y0 = y5 (stage 6's state), k0 = k6 (first same as last), hold the torque
    of the step's start, and keep stage 6's outputs as the record of the new state."""
    y0, ys, k = work.y0, work.ys, work.k
    n, ny = work.n, work.ny
    for j in range(ny):
        y0[j] = ys[j]
        k[j] = k[6 * ny + j]
    th, rec, out = work.tau_hold, work.rec, work.out
    for i in range(n):
        th[i] = rec[i]
    for j in range(N_OUT * n):
        rec[j] = out[j]
    return _check(y0, ny, n)
