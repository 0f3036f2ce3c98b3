"""Compiled (numba) kernels: the whole per-stage math of the plant and the controllers.

One implementation of each equation lives here; the public classes (deadzones, disturbances,
references, controllers) pack their parameters into flat arrays and call these kernels, so
there is no second numpy copy of the math to keep in sync.

Packing: the simulator calls one kernel per RK4 stage with only seven arguments, because a
numba call costs about 70 ns per argument. Everything else lives in three flat arrays:

* ``ix`` (int64): sizes, flags and offsets; its slots are the ``I_*`` constants.
* ``fp`` (float64): parameters; offsets into it are stored in ``ix`` at the ``F_*`` slots.
* ``w``  (float64): workspace (state, stage state, RK slopes, outputs); offsets at ``W_*``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---- integer slots of ix (numbered in order; each name is used, never its number) ---------
(
    I_N,
    I_NQ,
    I_NZ,
    I_N1,
    I_N2,
    I_D1,
    I_D2,
    I_U1,
    I_U2,
    I_PERJOINT,
    I_OUTFB,
    I_CONSTR,
    I_DZKIND,
    I_REFKIND,
    I_OBSR,
    I_NREF,
    I_NNOISE,
    I_NHUMP,
    I_MODE,
    I_FFDIS,
    I_TAUF,
    I_INTEG,
    I_SAT,
) = range(23)
# offsets into fp
(
    F_K1,
    F_K2,
    F_B,
    F_C1,
    F_ETA1,
    F_SC1,
    F_G1,
    F_SIG1,
    F_FV1,
    F_FD1,
    F_FI1,
    F_C2,
    F_ETA2,
    F_SC2,
    F_G2,
    F_SIG2,
    F_FV2,
    F_FD2,
    F_FI2,
    F_EPS,
    F_LAM,
    F_DZ,
    F_DIS,
    F_NOISEDT,
    F_NOISE,
    F_REF,
    F_DAMP,
    F_HUMP,
    F_TAUF,
    F_EFF,
    F_CMD,
    F_KAPPA,
    F_VMAX,
    F_E2G,
    F_KP,
) = range(23, 58)
# offsets into w
W_Y0, W_YS, W_K, W_QP, W_U, W_TAUH, W_AUX, W_REF, W_S, W_X, W_T = range(58, 69)
I_QMAP = 69  # 2n ints from here: idx_q of each joint, then 1 if continuous
IX_SIZE = 69

# AUX rows (each n long): what a record holds besides the state
A_TAU, A_DTAU, A_E1, A_E2, A_QD, A_DQD, A_X2, A_FDIS, A_BAR = range(9)
N_AUX = 9
# scratch rows (each n long) in w[W_T]: the AUX rows first, then the other temporaries
T_DDQD, T_AL, T_DAL, T_NN1, T_NN2 = 9, 10, 11, 12, 13
N_T = 14

# controller modes (I_MODE)
MODE_RBF, MODE_MODEL, MODE_PD = 0, 1, 2
# deadzone kinds
DZ_NONE, DZ_LINEAR, DZ_PAPER = 0, 1, 2
# reference kinds
REF_SINE, REF_QUINTIC, REF_EXTERNAL = 0, 1, 2

# integrators (I_INTEG)
INTEG_RK4, INTEG_DOPRI5 = 0, 1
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

# status flags returned by the kernels
OK, OUTSIDE_BARRIER, NONFINITE = 0, 1, 2
#: |q| or |q'| beyond these counts as divergence (before floating-point overflow).
DIVERGENCE_Q = 1e4
DIVERGENCE_DQ = 1e6


# ---- deadzone, eq. (2), (85)-(86) -------------------------------------------------------
@njit(cache=True, inline="always")
def dz_eval(kind, br, bl, mr, ml, tau):
    """D(tau) for one joint."""
    if kind == DZ_NONE:
        return tau
    if tau >= br:
        if kind == DZ_LINEAR:
            return mr * (tau - br)
        return 2.0 * (tau - br) * (math.sin(tau) + 1.0)  # eq. (85)
    if tau <= bl:
        if kind == DZ_LINEAR:
            return ml * (tau - bl)
        d = tau - bl
        return d * d * d  # eq. (86)
    return 0.0


@njit(cache=True, inline="always")
def _paper_right(br, tau):
    return 2.0 * (tau - br) * (math.sin(tau) + 1.0)


@njit(cache=True)
def hump_table(br, tau_max):
    """Rows (start, argmax, max) of the humps of 2 (tau - br)(sin tau + 1) on [br, tau_max].

    Between consecutive zeros of sin(tau) + 1 the branch is unimodal (a positive increasing
    line times a log-concave hump), so a golden-section search finds each maximum.
    """
    k0 = math.ceil((br - 1.5 * math.pi) / (2.0 * math.pi))
    zeros = []
    z = 1.5 * math.pi + 2.0 * math.pi * k0
    if z <= br:
        z += 2.0 * math.pi
    while z < tau_max:
        zeros.append(z)
        z += 2.0 * math.pi
    m = len(zeros)
    out = np.empty((m, 3))
    a = br
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    for j in range(m):
        lo, hi = a, zeros[j]
        x1 = hi - g * (hi - lo)
        x2 = lo + g * (hi - lo)
        f1 = _paper_right(br, x1)
        f2 = _paper_right(br, x2)
        for _ in range(90):
            if f1 < f2:
                lo = x1
                x1 = x2
                f1 = f2
                x2 = lo + g * (hi - lo)
                f2 = _paper_right(br, x2)
            else:
                hi = x2
                x2 = x1
                f2 = f1
                x1 = hi - g * (hi - lo)
                f1 = _paper_right(br, x1)
        xm = 0.5 * (lo + hi)
        out[j, 0] = a
        out[j, 1] = xm
        out[j, 2] = _paper_right(br, xm)
        a = zeros[j]
    return out


@njit(cache=True)
def dz_inverse(kind, br, bl, mr, ml, humps, u):
    """The smallest-magnitude tau with D(tau) = u (see READING.md on the paper's branch).

    For the paper's right branch the first hump whose maximum reaches u is found in the
    table, then its rising side is bisected. A u beyond the table's last hump returns that
    hump's peak (the largest reachable output). u = 0 returns 0.
    """
    if kind == DZ_NONE:
        return u
    if u == 0.0:
        return 0.0
    if kind == DZ_LINEAR:
        return br + u / mr if u > 0.0 else bl + u / ml
    if u < 0.0:
        return bl - (-u) ** (1.0 / 3.0)
    m = humps.shape[0]
    if m == 0:
        return br  # no hump tabulated (b_r beyond the table's range): nothing above 0 is reachable
    for j in range(m):
        if humps[j, 2] >= u:
            # safeguarded Newton on the rising side [start, argmax], where D is increasing
            lo, hi = humps[j, 0], humps[j, 1]
            x = 0.5 * (lo + hi)
            for _ in range(100):
                f = _paper_right(br, x) - u
                if f < 0.0:
                    lo = x
                else:
                    hi = x
                df = 2.0 * (math.sin(x) + 1.0) + 2.0 * (x - br) * math.cos(x)
                xn = x - f / df if df > 0.0 else 0.5 * (lo + hi)
                if not (lo < xn < hi):
                    xn = 0.5 * (lo + hi)
                if abs(xn - x) < 1e-14 * (1.0 + abs(x)) or hi - lo < 1e-14 * (1.0 + abs(hi)):
                    return xn
                x = xn
            return x
    return humps[m - 1, 1]


# ---- disturbance ------------------------------------------------------------------------
@njit(cache=True, inline="always")
def disturbance_known(fp, ix, t, i, n):
    """The deterministic part A (1 - exp(-r t)) sin(w t) of f_dis_i(t) (what a model may know)."""
    o = ix[F_DIS]
    A, r, om = fp[o + i], fp[o + n + i], fp[o + 2 * n + i]
    return A * (1.0 - math.exp(-r * t)) * math.sin(om * t)


@njit(cache=True, inline="always")
def disturbance(fp, ix, t, tn, i, n):
    """f_dis_i(t) = A (1 - exp(-r t)) sin(w t) + the Gaussian noise sample held at time tn.

    The simulator passes the midpoint of the integration step as tn, so every stage of a step
    that ends on a hold boundary reads the interval's own sample.
    """
    f = disturbance_known(fp, ix, t, i, n)
    rows = ix[I_NNOISE]
    if rows > 0:
        k = int(tn / fp[ix[F_NOISEDT]])
        if k >= rows:
            k = rows - 1
        f += fp[ix[F_NOISE] + k * n + i]
    return f


# ---- references ---------------------------------------------------------------------------
@njit(cache=True, inline="always")
def reference(fp, ix, w, t, oqd, odqd, oddqd):
    """q_d, q_d', q_d'' at time t into w at offsets oqd, odqd, oddqd (n entries each)."""
    n = ix[I_N]
    kind = ix[I_REFKIND]
    o = ix[F_REF]
    if kind == REF_SINE:
        for i in range(n):
            off, amp, om, ph = fp[o + i], fp[o + n + i], fp[o + 2 * n + i], fp[o + 3 * n + i]
            s, c = math.sin(om * t + ph), math.cos(om * t + ph)
            w[oqd + i] = off + amp * s
            w[odqd + i] = amp * om * c
            w[oddqd + i] = -amp * om * om * s
    elif kind == REF_QUINTIC:
        m = ix[I_NREF]
        cols = n + 1
        j = 0
        if t <= fp[o]:
            s = 0.0
        elif t >= fp[o + (m - 1) * cols]:
            j, s = m - 2, 1.0
        else:
            while fp[o + (j + 1) * cols] < t:
                j += 1
            s = (t - fp[o + j * cols]) / (fp[o + (j + 1) * cols] - fp[o + j * cols])
        h = fp[o + (j + 1) * cols] - fp[o + j * cols]
        p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        dp = 30.0 * s * s * (1.0 - 2.0 * s + s * s) / h
        ddp = (60.0 * s - 180.0 * s * s + 120.0 * s * s * s) / (h * h)
        for i in range(n):
            a = fp[o + j * cols + 1 + i]
            d = fp[o + (j + 1) * cols + 1 + i] - a
            w[oqd + i] = a + d * p
            w[odqd + i] = d * dp
            w[oddqd + i] = d * ddp
    else:
        r = ix[W_REF]
        for i in range(n):
            w[oqd + i] = w[r + i]
            w[odqd + i] = w[r + n + i]
            w[oddqd + i] = w[r + 2 * n + i]


# ---- RK4 bookkeeping ---------------------------------------------------------------------
@njit(cache=True, inline="always")
def stage_c(ix, s):
    """The node c_s of stage s: the stage's time is t + c_s h."""
    if ix[I_INTEG] == INTEG_DOPRI5:
        return DP_C[s]
    return RK_A[s]


@njit(cache=True, inline="always")
def stage_state(s, dt, w, ix, ddq_prev):
    """Store the previous stage's q'' and form stage s's state and Pinocchio configuration.

    RK4 (stages 0-3): y_s = y0 + c_s h k_(s-1). Dormand-Prince (stages 0-6):
    y_s = y0 + h sum_m a_sm k_m. ``dt`` is the step h.
    """
    n = ix[I_N]
    ny = 2 * n + ix[I_NZ]
    y0, ys, k = ix[W_Y0], ix[W_YS], ix[W_K]
    if s == 0:
        for j in range(ny):
            w[ys + j] = w[y0 + j]
    else:
        kp = k + (s - 1) * ny
        for i in range(n):
            w[kp + n + i] = ddq_prev[i]
        if ix[I_INTEG] == INTEG_DOPRI5:
            o = s * (s - 1) // 2
            for j in range(ny):
                acc = 0.0
                for m in range(s):
                    acc += DP_A[o + m] * w[k + m * ny + j]
                w[ys + j] = w[y0 + j] + dt * acc
        else:
            a = RK_A[s] * dt
            for j in range(ny):
                w[ys + j] = w[y0 + j] + a * w[kp + j]
    qp = ix[W_QP]
    for i in range(n):
        iq = ix[I_QMAP + i]
        if ix[I_QMAP + n + i] == 1:
            w[qp + iq] = math.cos(w[ys + i])
            w[qp + iq + 1] = math.sin(w[ys + i])
        else:
            w[qp + iq] = w[ys + i]
    # dq is the first slope block
    ks = k + s * ny
    for i in range(n):
        w[ks + i] = w[ys + n + i]


@njit(cache=True, inline="always")
def rk4_finish(dt, w, ix, ddq_last):
    """Complete the step: y0 += dt/6 (k1 + 2 k2 + 2 k3 + k4); hold the stage-0 torque."""
    n = ix[I_N]
    ny = 2 * n + ix[I_NZ]
    y0, k = ix[W_Y0], ix[W_K]
    k3 = k + 3 * ny
    for i in range(n):
        w[k3 + n + i] = ddq_last[i]
    h = dt / 6.0
    bad = False
    for j in range(ny):
        v = w[y0 + j] + h * (w[k + j] + 2.0 * w[k + ny + j] + 2.0 * w[k + 2 * ny + j] + w[k3 + j])
        w[y0 + j] = v
        if not math.isfinite(v):
            bad = True
    for i in range(n):
        if not (abs(w[y0 + i]) < DIVERGENCE_Q and abs(w[y0 + n + i]) < DIVERGENCE_DQ):
            bad = True
    th, aux = ix[W_TAUH], ix[W_AUX]
    for i in range(n):
        w[th + i] = w[aux + A_TAU * n + i]
    return NONFINITE if bad else OK


@njit(cache=True, inline="always")
def _finish_then(s, dt, w, ix, ddq_prev):
    """s == RK4_FINISH: complete the previous RK4 step with its last q'' and start the next at stage 0."""
    if s == RK4_FINISH:
        return rk4_finish(dt, w, ix, ddq_prev), 0
    return OK, s


@njit(cache=True)
def dp_error(h, w, ix, ddq_last, rtol, atol):
    """Store stage 6's q'' and return (err, j): the Dormand-Prince error estimate's max norm.

    err = max_j |h sum_m E_m k_mj| / (atol + rtol max(|y0_j|, |y5_j|)), where y5 is the
    candidate new state (stage 6's), and j is the component that attains it. err <= 1
    accepts the step.
    """
    n = ix[I_N]
    ny = 2 * n + ix[I_NZ]
    y0, ys, k = ix[W_Y0], ix[W_YS], ix[W_K]
    k6 = k + 6 * ny
    for i in range(n):
        w[k6 + n + i] = ddq_last[i]
    err = 0.0
    jmax = 0
    for j in range(ny):
        acc = 0.0
        for m in range(7):
            acc += DP_E[m] * w[k + m * ny + j]
        sc = atol + rtol * max(abs(w[y0 + j]), abs(w[ys + j]))
        e = abs(h * acc) / sc
        if not (e <= err):  # NaN counts as the largest
            err = e
            jmax = j
            if not math.isfinite(e):
                return math.inf, j
    return err, jmax


@njit(cache=True)
def dp_accept(w, ix):
    """Take the step: y0 = y5 (stage 6's state), k0 = k6 (first same as last), hold the torque
    of the step's start, and keep stage 6's outputs as the record of the new state."""
    n = ix[I_N]
    ny = 2 * n + ix[I_NZ]
    y0, ys, k = ix[W_Y0], ix[W_YS], ix[W_K]
    k6 = k + 6 * ny
    bad = False
    for j in range(ny):
        v = w[ys + j]
        w[y0 + j] = v
        w[k + j] = w[k6 + j]
        if not math.isfinite(v):
            bad = True
    for i in range(n):
        if not (abs(w[y0 + i]) < DIVERGENCE_Q and abs(w[y0 + n + i]) < DIVERGENCE_DQ):
            bad = True
    th, aux, o = ix[W_TAUH], ix[W_AUX], ix[W_T]
    for i in range(n):
        w[th + i] = w[aux + A_TAU * n + i]
    for j in range(N_AUX * n):
        w[aux + j] = w[o + j]
    return NONFINITE if bad else OK


# ---- shared controller pieces -------------------------------------------------------------
@njit(cache=True, inline="always")
def _row(ix, row):
    """Offset of scratch row ``row`` (n entries) in w."""
    return ix[W_T] + row * ix[I_N]


@njit(cache=True, inline="always")
def _errors(fp, ix, w, t, oq, ox2):
    """eq. (12), (13), (17), alpha' (READING.md) and the barrier term into the scratch rows.

    ``oq``, ``ox2``: offsets of q and of the velocity the controller uses. Returns a flag.
    """
    n = ix[I_N]
    oqd, odqd, oddqd = _row(ix, A_QD), _row(ix, A_DQD), _row(ix, T_DDQD)
    oe1, oe2, obar, oal, odal = _row(ix, A_E1), _row(ix, A_E2), _row(ix, A_BAR), _row(ix, T_AL), _row(ix, T_DAL)
    reference(fp, ix, w, t, oqd, odqd, oddqd)
    k1, b, kap = ix[F_K1], ix[F_B], ix[F_KAPPA]
    constr = ix[I_CONSTR]
    flag = OK
    for i in range(n):
        e1 = w[oq + i] - w[oqd + i]
        al = -(fp[k1 + i] * e1 - w[odqd + i])
        w[oe1 + i] = e1
        w[oal + i] = al
        w[odal + i] = -fp[k1 + i] * (w[ox2 + i] - w[odqd + i]) + w[oddqd + i]
        w[oe2 + i] = w[ox2 + i] - al
        if constr == 1:
            den = fp[b + i] * fp[b + i] - e1 * e1
            if den <= 0.0:
                flag = OUTSIDE_BARRIER
                den = 1e-300
            w[obar + i] = fp[kap + i] * (e1 / den)  # d/de1 of the log barrier, eq. (15), times kappa_i
        else:
            w[obar + i] = fp[kap + i] * e1  # quadratic V1 = kappa e1'e1 / 2
    return flag


@njit(cache=True, inline="always")
def _plant_input(fp, ix, w, t, tn, odq, s):
    """u = sat(D(tau)) - f_dis(t) - damping dq into w[W_U] (tau from its scratch row).

    sat clips the torque the joint receives at its effort limit (I_SAT == 1). At stage 0 the
    scratch rows are copied to AUX, the values a record keeps.
    """
    n = ix[I_N]
    dz, damp, uo = ix[F_DZ], ix[F_DAMP], ix[W_U]
    kind = ix[I_DZKIND]
    sat, eff = ix[I_SAT], ix[F_EFF]
    otau, odt, ofd = _row(ix, A_TAU), _row(ix, A_DTAU), _row(ix, A_FDIS)
    flag = OK
    for i in range(n):
        d = dz_eval(kind, fp[dz + i], fp[dz + n + i], fp[dz + 2 * n + i], fp[dz + 3 * n + i], w[otau + i])
        if sat == 1:
            lim = fp[eff + i]
            d = min(max(d, -lim), lim)
        f = disturbance(fp, ix, t, tn, i, n)
        w[odt + i] = d
        w[ofd + i] = f
        v = d - f - fp[damp + i] * w[odq + i]
        w[uo + i] = v
        if not math.isfinite(v):
            flag = NONFINITE
    if s == 0:
        a, o = ix[W_AUX], ix[W_T]
        for j in range(N_AUX * n):
            w[a + j] = w[o + j]
    return flag


@njit(cache=True, inline="always")
def _network(fp, ix, w, which, ow, odw, perjoint):
    """W^T S(X) per joint into its scratch row and the update law (29)/(30) at w[odw].

    Weights at w[ow]: (N x n) row-major, column i is joint i's W_i. X is at w[W_X]:
    per joint, joint i's four inputs at 4 i; globally, all 4n inputs. The basis S goes to
    w[W_S]. 1/eta^2 and 1/scale are packed (multiplications, not divisions).
    """
    n = ix[I_N]
    if which == 1:
        N, d, U = ix[I_N1], ix[I_D1], ix[I_U1]
        oc, oeta, osc, og, osg, oout = ix[F_C1], ix[F_ETA1], ix[F_SC1], ix[F_G1], ix[F_SIG1], _row(ix, T_NN1)
        ofv, ofd, ofi = ix[F_FV1], ix[F_FD1], ix[F_FI1]
    else:
        N, d, U = ix[I_N2], ix[I_D2], ix[I_U2]
        oc, oeta, osc, og, osg, oout = ix[F_C2], ix[F_ETA2], ix[F_SC2], ix[F_G2], ix[F_SIG2], _row(ix, T_NN2)
        ofv, ofd, ofi = ix[F_FV2], ix[F_FD2], ix[F_FI2]
    oe2 = _row(ix, A_E2)
    ox, oS = ix[W_X], ix[W_S]
    oF = oS + N  # per-input factors of the factorised basis
    if N == 0:
        for i in range(n):
            w[oout + i] = 0.0
        return
    for i in range(n):
        if perjoint == 1 or i == 0:
            xo = ox + 4 * i if perjoint == 1 else ox
            if U > 0:
                # one eta for all nodes: exp(-sum_j a_j) = prod_j exp(-a_j), with one factor per
                # distinct centre coordinate (8 exponentials for the paper's 2^4 grid, not 16)
                ie = fp[oeta]
                for a in range(U):
                    j = int(fp[ofd + a])
                    diff = (w[xo + j] - fp[ofv + a]) * fp[osc + j]
                    w[oF + a] = math.exp(-diff * diff * ie)
                if fp[ofi] < 0.0:
                    # a full grid in lexicographic order: S is the outer product of the
                    # per-input factors, built in place (2 + 4 + 8 + 16 products for 2^4)
                    w[oS] = 1.0
                    size = 1
                    base = 0
                    for j in range(d):
                        m = int(fp[ofi + 1 + j])
                        for a in range(size - 1, -1, -1):
                            sa = w[oS + a]
                            for c in range(m - 1, -1, -1):
                                w[oS + a * m + c] = sa * w[oF + base + c]
                        size *= m
                        base += m
                else:
                    for k in range(N):
                        p = 1.0
                        for j in range(d):
                            p *= w[oF + int(fp[ofi + k * d + j])]
                        w[oS + k] = p
            else:
                for k in range(N):  # eq. (7)
                    acc = 0.0
                    for j in range(d):
                        diff = (w[xo + j] - fp[oc + k * d + j]) * fp[osc + j]
                        acc += diff * diff
                    w[oS + k] = math.exp(-acc * fp[oeta + k])
        gi, si, e2 = fp[og + i], fp[osg + i], w[oe2 + i]
        acc = 0.0
        for k in range(N):
            wk = w[ow + k * n + i]
            sk = w[oS + k]
            acc += wk * sk
            w[odw + k * n + i] = -gi * (sk * e2 + si * wk)  # eq. (29)-(30), (55)-(56)
        w[oout + i] = acc


@njit(cache=True, inline="always")
def _limit_command(fp, ix, w, otau, oz, ozd, N1, N2):
    """Clip tau_i to the command range [tau_lo, tau_hi] whose D(tau) the joint can receive, and
    stop the adaptation of joint i's weights while it is clipped (conditional integration:
    the gradient term of (29)-(30) is dropped and only the sigma leakage acts)."""
    n = ix[I_N]
    cmd = ix[F_CMD]
    g1, s1, g2, s2 = ix[F_G1], ix[F_SIG1], ix[F_G2], ix[F_SIG2]
    for i in range(n):
        tau = w[otau + i]
        lo, hi = fp[cmd + i], fp[cmd + n + i]
        if tau > hi or tau < lo:
            w[otau + i] = hi if tau > hi else lo
            for k in range(N1):
                w[ozd + k * n + i] = -fp[g1 + i] * fp[s1 + i] * w[oz + k * n + i]
            o = N1 * n
            for k in range(N2):
                w[ozd + o + k * n + i] = -fp[g2 + i] * fp[s2 + i] * w[oz + o + k * n + i]


# ---- the RBF-BLF controllers, eq. (28)-(30) and (45)-(56) ---------------------------------
@njit(cache=True)
def rbf_stage(s, t, dt, w, ix, fp, ddq_prev):
    """One RK4 stage of plant + state- or output-feedback RBF controller.

    ``s`` is the stage (RK4: 0-3, Dormand-Prince: 0-6), or RK4_FINISH for "finish the previous RK4
    step with ``ddq_prev``, then stage 0 at t".
    Fills the stage slope (except q'', which Pinocchio's ABA supplies next) and w[W_U], the
    generalized force for ABA. Returns a status flag.
    """
    flag, s = _finish_then(s, dt, w, ix, ddq_prev)
    stage_state(s, dt, w, ix, ddq_prev)
    n = ix[I_N]
    ny = 2 * n + ix[I_NZ]
    oq = ix[W_YS]
    odq = oq + n
    oz = oq + 2 * n
    ozd = ix[W_K] + s * ny + 2 * n
    ts = t + stage_c(ix, s) * dt
    N1, N2 = ix[I_N1], ix[I_N2]
    outfb = ix[I_OUTFB]
    r = ix[I_OBSR]
    po = N1 * n + N2 * n  # observer block in z: pi[i, j] at po + i * r + j
    fo = po + (r * n if outfb == 1 else 0)  # filtered-torque block in z (I_TAUF == 1)
    tauf = ix[I_TAUF]
    ox2 = _row(ix, A_X2)
    if outfb == 1:
        inv_eps = 1.0 / fp[ix[F_EPS]]
        vmax = ix[F_VMAX]
        for i in range(n):
            v = w[oz + po + i * r + 1] * inv_eps  # eq. (50)
            w[ox2 + i] = min(max(v, -fp[vmax + i]), fp[vmax + i])  # Khalil: no peaking past the set
    else:
        for i in range(n):
            w[ox2 + i] = w[odq + i]
    flag |= _errors(fp, ix, w, ts, oq, ox2)

    perjoint = ix[I_PERJOINT]
    ox = ix[W_X]
    oal, odal = _row(ix, T_AL), _row(ix, T_DAL)
    th = ix[W_TAUH]
    # X = [x1, x2, alpha, alpha'] and X_tau = [tau, x1, x2, alpha] (eq. 28): per joint, the four
    # signals of that joint side by side; globally, the four n-blocks one after the other.
    step, blk = (4, 1) if perjoint == 1 else (1, n)
    for i in range(n):
        b0 = ox + step * i
        w[b0] = w[oq + i]
        w[b0 + blk] = w[ox2 + i]
        w[b0 + 2 * blk] = w[oal + i]
        w[b0 + 3 * blk] = w[odal + i]
    _network(fp, ix, w, 1, oz, ozd, perjoint)
    for i in range(n):
        # the tau inside X_tau: the filtered torque (a state) or the held previous sample
        b0 = ox + step * i
        w[b0] = w[oz + fo + i] if tauf == 1 else w[th + i]
        w[b0 + blk] = w[oq + i]
        w[b0 + 2 * blk] = w[ox2 + i]
        w[b0 + 3 * blk] = w[oal + i]
    _network(fp, ix, w, 2, oz + N1 * n, ozd + N1 * n, perjoint)

    otau, oe2, obar = _row(ix, A_TAU), _row(ix, A_E2), _row(ix, A_BAR)
    onn1, onn2 = _row(ix, T_NN1), _row(ix, T_NN2)
    k2, e2g = ix[F_K2], ix[F_E2G]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += fp[k2 + i * n + j] * w[oe2 + j]
        # eq. (28) / (54); the -e2 term weighted per joint (paper: 1)
        w[otau + i] = -acc - fp[e2g + i] * w[oe2 + i] - w[obar + i] + w[onn1 + i] + w[onn2 + i]
    if ix[I_SAT] == 1:
        _limit_command(fp, ix, w, otau, oz, ozd, N1, N2)

    if outfb == 1:
        # high-gain observer, Lemma 2 with (46)-(47) as corrected in READING.md
        inv_eps = 1.0 / fp[ix[F_EPS]]
        lam = ix[F_LAM]
        for i in range(n):
            b0 = po + i * r
            for j in range(r - 1):
                w[ozd + b0 + j] = w[oz + b0 + j + 1] * inv_eps
            acc = -w[oz + b0] + w[oq + i]
            for j in range(r - 1):
                acc -= fp[lam + j] * w[oz + b0 + r - 1 - j]
            w[ozd + b0 + r - 1] = acc * inv_eps
    if tauf == 1:
        inv_tf = 1.0 / fp[ix[F_TAUF]]
        for i in range(n):
            w[ozd + fo + i] = (w[otau + i] - w[oz + fo + i]) * inv_tf

    flag |= _plant_input(fp, ix, w, ts, t + 0.5 * dt, odq, s)
    return flag


# ---- model-based controller eq. (25) and the PD + gravity baseline ------------------------
@njit(cache=True)
def model_prepare(s, t, dt, w, ix, fp, ddq_prev):
    """Stage state, errors and alpha' (in its scratch row) before Pinocchio's model terms.

    ``s`` as for :func:`rbf_stage` (RK4_FINISH: finish the previous step first). Returns a flag.
    """
    flag, s = _finish_then(s, dt, w, ix, ddq_prev)
    stage_state(s, dt, w, ix, ddq_prev)
    n = ix[I_N]
    oq = ix[W_YS]
    ox2 = _row(ix, A_X2)
    for i in range(n):
        w[ox2 + i] = w[oq + n + i]
    flag |= _errors(fp, ix, w, t + stage_c(ix, s) * dt, oq, oq + n)
    return flag


@njit(cache=True)
def model_stage(s, t, dt, w, ix, fp, R, C):
    """Controller + plant input after :func:`model_prepare` (s in 0-3).

    Model-based, eq. (25): ``R`` = RNEA(q, q', alpha') = M alpha' + C q' + G and ``C`` the
    Coriolis matrix, so C alpha + G + M alpha' = R - C e2; the plant's viscous damping d q'
    is part of the known model and is added too. PD + gravity: ``R`` = G.
    """
    n = ix[I_N]
    odq = ix[W_YS] + n
    ts = t + stage_c(ix, s) * dt
    oe1, oe2, obar = _row(ix, A_E1), _row(ix, A_E2), _row(ix, A_BAR)
    odqd, otau = _row(ix, A_DQD), _row(ix, A_TAU)
    k2, kp = ix[F_K2], ix[F_KP]
    dz, damp = ix[F_DZ], ix[F_DAMP]
    kind = ix[I_DZKIND]
    hump = ix[F_HUMP]
    nh = ix[I_NHUMP]
    sat, eff, cmd = ix[I_SAT], ix[F_EFF], ix[F_CMD]
    for i in range(n):
        if ix[I_MODE] == MODE_PD:
            # PD + gravity: tau = G - Kp e1 - Kd (dq - dq_d)
            acc = R[i]
            for j in range(n):
                acc -= fp[kp + i * n + j] * w[oe1 + j] + fp[k2 + i * n + j] * (w[odq + j] - w[odqd + j])
            if sat == 1:
                acc = min(max(acc, fp[cmd + i]), fp[cmd + n + i])
            w[otau + i] = acc
        else:
            # eq. (25) without Delta tau: the wanted D(tau)
            acc = R[i] - w[obar + i]
            for j in range(n):
                acc -= (fp[k2 + i * n + j] + C[i, j]) * w[oe2 + j]
            if ix[I_FFDIS] == 1:
                acc += disturbance_known(fp, ix, ts, i, n)  # the noise is never known
            acc += fp[damp + i] * w[odq + i]  # the model includes the plant's viscous damping
            if sat == 1:  # never ask for more than the joint can receive
                acc = min(max(acc, -fp[eff + i]), fp[eff + i])
            # the model-based law knows D and commands tau = D^-1(u) (READING.md)
            humps = fp[hump + i * nh * 3 : hump + (i + 1) * nh * 3].reshape((nh, 3))
            w[otau + i] = dz_inverse(
                kind, fp[dz + i], fp[dz + n + i], fp[dz + 2 * n + i], fp[dz + 3 * n + i], humps, acc
            )
    return _plant_input(fp, ix, w, ts, t + 0.5 * dt, odq, s)


# ---- array helpers for the public classes ---------------------------------------------------
@njit(cache=True)
def dz_apply(kind, P, tau):
    """D applied to a (m, n) array, joint j's parameters in column j of P (4 x n)."""
    out = np.empty_like(tau)
    m, n = tau.shape
    for a in range(m):
        for j in range(n):
            out[a, j] = dz_eval(kind, P[0, j], P[1, j], P[2, j], P[3, j], tau[a, j])
    return out


@njit(cache=True)
def dz_inverse_apply(kind, P, humps, u):
    """D^-1 applied to a (m, n) array; humps is (n, K, 3)."""
    out = np.empty_like(u)
    m, n = u.shape
    for a in range(m):
        for j in range(n):
            out[a, j] = dz_inverse(kind, P[0, j], P[1, j], P[2, j], P[3, j], humps[j], u[a, j])
    return out
