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

# ---- integer slots of ix --------------------------------------------------------------
I_N, I_NQ, I_NZ, I_N1, I_N2, I_D1, I_D2 = 0, 1, 2, 3, 4, 5, 6
I_PERJOINT, I_OUTFB, I_CONSTR, I_DZKIND, I_REFKIND, I_OBSR = 7, 8, 9, 10, 11, 12
I_NREF, I_NNOISE, I_NHUMP, I_MODE, I_FFDIS, I_TAUF = 13, 14, 15, 16, 17, 18
# offsets into fp
F_K1, F_K2, F_B, F_C1, F_ETA1, F_SC1, F_G1, F_SIG1 = 20, 21, 22, 23, 24, 25, 26, 27
F_C2, F_ETA2, F_SC2, F_G2, F_SIG2, F_EPS, F_LAM = 28, 29, 30, 31, 32, 33, 34
F_DZ, F_DIS, F_NOISEDT, F_NOISE, F_REF, F_DAMP, F_HUMP, F_TAUF = 35, 36, 37, 38, 39, 40, 41, 42
# offsets into w
W_Y0, W_YS, W_K, W_QP, W_U, W_TAUH, W_AUX, W_REF, W_S, W_X, W_T = 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 49
I_QMAP = 60  # 2n ints from here: idx_q of each joint, then 1 if continuous
IX_SIZE = 60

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

RK_A = (0.0, 0.5, 0.5, 1.0)

# status flags returned by the kernels
OK, OUTSIDE_BARRIER, NONFINITE = 0, 1, 2
#: |q| or |q'| beyond these counts as divergence (before floating-point overflow).
DIVERGENCE_Q = 1e4
DIVERGENCE_DQ = 1e6


# ---- deadzone, eq. (2), (85)-(86) -------------------------------------------------------
@njit(cache=True)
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


@njit(cache=True)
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
    for j in range(m):
        if humps[j, 2] >= u:
            lo, hi = humps[j, 0], humps[j, 1]
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if _paper_right(br, mid) < u:
                    lo = mid
                else:
                    hi = mid
                if hi - lo < 1e-13 * (1.0 + abs(hi)):
                    break
            return hi
    return humps[m - 1, 1]


# ---- disturbance ------------------------------------------------------------------------
@njit(cache=True)
def disturbance(fp, ix, t, i, n):
    """f_dis_i(t) = A (1 - exp(-r t)) sin(w t) + held Gaussian noise sample."""
    o = ix[F_DIS]
    A, r, om = fp[o + i], fp[o + n + i], fp[o + 2 * n + i]
    f = A * (1.0 - math.exp(-r * t)) * math.sin(om * t)
    rows = ix[I_NNOISE]
    if rows > 0:
        k = int(t / fp[ix[F_NOISEDT]])
        if k >= rows:
            k = rows - 1
        f += fp[ix[F_NOISE] + k * n + i]
    return f


# ---- references ---------------------------------------------------------------------------
@njit(cache=True)
def reference(fp, ix, w, t, qd, dqd, ddqd):
    """q_d, q_d', q_d'' at time t into the three output arrays."""
    n = ix[I_N]
    kind = ix[I_REFKIND]
    o = ix[F_REF]
    if kind == REF_SINE:
        for i in range(n):
            off, amp, om, ph = fp[o + i], fp[o + n + i], fp[o + 2 * n + i], fp[o + 3 * n + i]
            s, c = math.sin(om * t + ph), math.cos(om * t + ph)
            qd[i] = off + amp * s
            dqd[i] = amp * om * c
            ddqd[i] = -amp * om * om * s
    elif kind == REF_QUINTIC:
        m = ix[I_NREF]
        cols = n + 1
        if t <= fp[o]:
            for i in range(n):
                qd[i] = fp[o + 1 + i]
                dqd[i] = 0.0
                ddqd[i] = 0.0
            return
        if t >= fp[o + (m - 1) * cols]:
            for i in range(n):
                qd[i] = fp[o + (m - 1) * cols + 1 + i]
                dqd[i] = 0.0
                ddqd[i] = 0.0
            return
        j = 0
        while fp[o + (j + 1) * cols] < t:
            j += 1
        t0, t1 = fp[o + j * cols], fp[o + (j + 1) * cols]
        h = t1 - t0
        s = (t - t0) / h
        p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        dp = 30.0 * s * s * (1.0 - 2.0 * s + s * s) / h
        ddp = (60.0 * s - 180.0 * s * s + 120.0 * s * s * s) / (h * h)
        for i in range(n):
            a = fp[o + j * cols + 1 + i]
            d = fp[o + (j + 1) * cols + 1 + i] - a
            qd[i] = a + d * p
            dqd[i] = d * dp
            ddqd[i] = d * ddp
    else:
        r = ix[W_REF]
        for i in range(n):
            qd[i] = w[r + i]
            dqd[i] = w[r + n + i]
            ddqd[i] = w[r + 2 * n + i]


# ---- RK4 bookkeeping ---------------------------------------------------------------------
@njit(cache=True)
def stage_state(s, dt, w, ix, ddq_prev):
    """Store the previous stage's q'' and form stage s's state and Pinocchio configuration."""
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


@njit(cache=True)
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


# ---- shared controller pieces -------------------------------------------------------------
@njit(cache=True)
def _errors(fp, ix, w, t, q, x2, qd, dqd, ddqd, e1, alpha, dalpha, e2, bar):
    """eq. (12), (13), (17), alpha' (READING.md) and the barrier term; returns a status flag."""
    n = ix[I_N]
    reference(fp, ix, w, t, qd, dqd, ddqd)
    k1, b = ix[F_K1], ix[F_B]
    flag = OK
    for i in range(n):
        e1[i] = q[i] - qd[i]
        alpha[i] = -(fp[k1 + i] * e1[i] - dqd[i])
        dalpha[i] = -fp[k1 + i] * (x2[i] - dqd[i]) + ddqd[i]
        e2[i] = x2[i] - alpha[i]
        if ix[I_CONSTR] == 1:
            bb = fp[b + i] * fp[b + i]
            den = bb - e1[i] * e1[i]
            if den <= 0.0:
                flag = OUTSIDE_BARRIER
                den = 1e-300
            bar[i] = e1[i] / den  # d/de1 of the log barrier, eq. (15)
        else:
            bar[i] = e1[i]  # quadratic V1 = e1'e1 / 2
    return flag


@njit(cache=True)
def _plant_input(fp, ix, w, t, tau, dq, s):
    """u = D(tau) - f_dis(t) - damping dq into w[W_U]; at stage 0 copy the scratch to AUX."""
    n = ix[I_N]
    dz, damp, uo = ix[F_DZ], ix[F_DAMP], ix[W_U]
    kind = ix[I_DZKIND]
    dtau, fdis = _scratch(w, ix, A_DTAU), _scratch(w, ix, A_FDIS)
    flag = OK
    for i in range(n):
        dtau[i] = dz_eval(kind, fp[dz + i], fp[dz + n + i], fp[dz + 2 * n + i], fp[dz + 3 * n + i], tau[i])
        fdis[i] = disturbance(fp, ix, t, i, n)
        v = dtau[i] - fdis[i] - fp[damp + i] * dq[i]
        w[uo + i] = v
        if not math.isfinite(v):
            flag = NONFINITE
    if s == 0:
        a, o = ix[W_AUX], ix[W_T]
        for j in range(N_AUX * n):
            w[a + j] = w[o + j]
    return flag


@njit(cache=True)
def _basis(X, xo, d, C, eta2, sc, N, S):
    """Gaussian RBF basis of eq. (7): S_k = exp(-|(X - mu_k) / scale|^2 / eta_k^2)."""
    for k in range(N):
        acc = 0.0
        for j in range(d):
            diff = (X[xo + j] - C[k * d + j]) / sc[j]
            acc += diff * diff
        S[k] = math.exp(-acc / eta2[k])


@njit(cache=True)
def _network(fp, ix, which, X, perjoint, W, dW, e2, out, S, n):
    """W^T S(X) per joint into ``out`` and the update law (29)/(30) into ``dW``.

    ``W`` is (N x n) row-major: column i is joint i's weight vector W_i.
    """
    if which == 1:
        N, d = ix[I_N1], ix[I_D1]
        C, eta2, sc = fp[ix[F_C1]:], fp[ix[F_ETA1]:], fp[ix[F_SC1]:]
        g, sg = ix[F_G1], ix[F_SIG1]
    else:
        N, d = ix[I_N2], ix[I_D2]
        C, eta2, sc = fp[ix[F_C2]:], fp[ix[F_ETA2]:], fp[ix[F_SC2]:]
        g, sg = ix[F_G2], ix[F_SIG2]
    if N == 0:
        for i in range(n):
            out[i] = 0.0
        return
    if perjoint == 0:
        _basis(X, 0, d, C, eta2, sc, N, S)
    for i in range(n):
        if perjoint == 1:
            _basis(X, 4 * i, d, C, eta2, sc, N, S)
        acc = 0.0
        gi, si = fp[g + i], fp[sg + i]
        for k in range(N):
            wk = W[k * n + i]
            acc += wk * S[k]
            dW[k * n + i] = -gi * (S[k] * e2[i] + si * wk)  # eq. (29)-(30), (55)-(56)
        out[i] = acc


# ---- the RBF-BLF controllers, eq. (28)-(30) and (45)-(56) ---------------------------------
@njit(cache=True)
def _scratch(w, ix, row):
    n = ix[I_N]
    o = ix[W_T] + row * n
    return w[o:o + n]


@njit(cache=True)
def _finish_then(s, dt, w, ix, ddq_prev):
    """s == 4: complete the previous step with its last q'' and start the next at stage 0."""
    if s == 4:
        return rk4_finish(dt, w, ix, ddq_prev), 0
    return OK, s


@njit(cache=True)
def rbf_stage(s, t, dt, w, ix, fp, ddq_prev):
    """One RK4 stage of plant + state- or output-feedback RBF controller.

    ``s`` is 0-3, or 4 for "finish the previous step with ``ddq_prev``, then stage 0 at t".
    Fills the stage slope (except q'', which Pinocchio's ABA supplies next) and w[W_U], the
    generalized force for ABA. Returns a status flag.
    """
    flag, s = _finish_then(s, dt, w, ix, ddq_prev)
    stage_state(s, dt, w, ix, ddq_prev)
    n = ix[I_N]
    ny = 2 * n + ix[I_NZ]
    ys = ix[W_YS]
    ks = ix[W_K] + s * ny
    ts = t + RK_A[s] * dt
    N1, N2 = ix[I_N1], ix[I_N2]
    q = w[ys:ys + n]
    dq = w[ys + n:ys + 2 * n]
    z = w[ys + 2 * n:ys + ny]
    zd = w[ks + 2 * n:ks + ny]
    outfb = ix[I_OUTFB]
    r = ix[I_OBSR]
    po = N1 * n + N2 * n  # observer block in z: pi[i, j] at po + i * r + j
    fo = po + (r * n if outfb == 1 else 0)  # filtered-torque block in z (I_TAUF == 1)
    tauf = ix[I_TAUF]
    x2 = _scratch(w, ix, A_X2)
    if outfb == 1:
        eps = fp[ix[F_EPS]]
        for i in range(n):
            x2[i] = z[po + i * r + 1] / eps  # eq. (50)
    else:
        for i in range(n):
            x2[i] = dq[i]
    e1, e2, bar = _scratch(w, ix, A_E1), _scratch(w, ix, A_E2), _scratch(w, ix, A_BAR)
    alpha, dalpha = _scratch(w, ix, T_AL), _scratch(w, ix, T_DAL)
    qd, dqd, ddqd = _scratch(w, ix, A_QD), _scratch(w, ix, A_DQD), _scratch(w, ix, T_DDQD)
    flag |= _errors(fp, ix, w, ts, q, x2, qd, dqd, ddqd, e1, alpha, dalpha, e2, bar)

    perjoint = ix[I_PERJOINT]
    S = w[ix[W_S]:]
    X = w[ix[W_X]:]
    th = ix[W_TAUH]
    # X = [x1, x2, alpha, alpha'] and X_tau = [tau, x1, x2, alpha] (eq. 28): per joint, the four
    # signals of that joint side by side; globally, the four n-blocks one after the other.
    for i in range(n):
        if perjoint == 1:
            X[4 * i], X[4 * i + 1], X[4 * i + 2], X[4 * i + 3] = q[i], x2[i], alpha[i], dalpha[i]
        else:
            X[i], X[n + i], X[2 * n + i], X[3 * n + i] = q[i], x2[i], alpha[i], dalpha[i]
    nn1, nn2 = _scratch(w, ix, T_NN1), _scratch(w, ix, T_NN2)
    _network(fp, ix, 1, X, perjoint, z[0:N1 * n], zd[0:N1 * n], e2, nn1, S, n)
    for i in range(n):
        # the tau inside X_tau: the filtered torque (a state) or the held previous sample
        ti = z[fo + i] if tauf == 1 else w[th + i]
        if perjoint == 1:
            X[4 * i], X[4 * i + 1], X[4 * i + 2], X[4 * i + 3] = ti, q[i], x2[i], alpha[i]
        else:
            X[i], X[n + i], X[2 * n + i], X[3 * n + i] = ti, q[i], x2[i], alpha[i]
    _network(fp, ix, 2, X, perjoint, z[N1 * n:po], zd[N1 * n:po], e2, nn2, S, n)

    tau = _scratch(w, ix, A_TAU)
    k2 = ix[F_K2]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += fp[k2 + i * n + j] * e2[j]
        tau[i] = -acc - e2[i] - bar[i] + nn1[i] + nn2[i]  # eq. (28) / (54)

    if outfb == 1:
        # high-gain observer, Lemma 2 with (46)-(47) as corrected in READING.md
        eps = fp[ix[F_EPS]]
        lam = ix[F_LAM]
        for i in range(n):
            b0 = po + i * r
            for j in range(r - 1):
                zd[b0 + j] = z[b0 + j + 1] / eps
            acc = -z[b0] + q[i]
            for j in range(r - 1):
                acc -= fp[lam + j] * z[b0 + r - 1 - j]
            zd[b0 + r - 1] = acc / eps
    if tauf == 1:
        Tf = fp[ix[F_TAUF]]
        for i in range(n):
            zd[fo + i] = (tau[i] - z[fo + i]) / Tf

    flag |= _plant_input(fp, ix, w, ts, tau, dq, s)
    return flag


# ---- model-based controller eq. (25) and the PD + gravity baseline ------------------------
@njit(cache=True)
def model_prepare(s, t, dt, w, ix, ddq_prev):
    """Stage state (and, for s == 4, the previous step's completion) before M, C, G are read."""
    flag, s = _finish_then(s, dt, w, ix, ddq_prev)
    stage_state(s, dt, w, ix, ddq_prev)
    return flag


@njit(cache=True)
def model_stage(s, t, dt, w, ix, fp, M, C, G):
    """Controller + plant input for a stage that ``model_prepare`` formed (s in 0-3).

    M, C, G are Pinocchio's at the stage state (CRBA gives at least the upper triangle of M).
    """
    n = ix[I_N]
    ys = ix[W_YS]
    ts = t + RK_A[s] * dt
    q = w[ys:ys + n]
    dq = w[ys + n:ys + 2 * n]
    x2 = _scratch(w, ix, A_X2)
    for i in range(n):
        x2[i] = dq[i]
    e1, e2, bar = _scratch(w, ix, A_E1), _scratch(w, ix, A_E2), _scratch(w, ix, A_BAR)
    alpha, dalpha = _scratch(w, ix, T_AL), _scratch(w, ix, T_DAL)
    qd, dqd, ddqd = _scratch(w, ix, A_QD), _scratch(w, ix, A_DQD), _scratch(w, ix, T_DDQD)
    flag = _errors(fp, ix, w, ts, q, dq, qd, dqd, ddqd, e1, alpha, dalpha, e2, bar)
    k1, k2 = ix[F_K1], ix[F_K2]
    dz = ix[F_DZ]
    kind = ix[I_DZKIND]
    hump = ix[F_HUMP]
    nh = ix[I_NHUMP]
    tau = _scratch(w, ix, A_TAU)
    for i in range(n):
        if ix[I_MODE] == MODE_PD:
            # PD + gravity: tau = G - Kp e1 - Kd (dq - dq_d)
            acc = G[i] - fp[k1 + i] * e1[i]
            for j in range(n):
                acc -= fp[k2 + i * n + j] * (dq[j] - dqd[j])
            tau[i] = acc
        else:
            # eq. (25) without Delta tau: the wanted D(tau)
            acc = G[i] - bar[i]
            for j in range(n):
                mij = M[i, j] if j >= i else M[j, i]
                acc += -fp[k2 + i * n + j] * e2[j] + C[i, j] * alpha[j] + mij * dalpha[j]
            if ix[I_FFDIS] == 1:
                acc += disturbance(fp, ix, ts, i, n)
            # the model-based law knows D and commands tau = D^-1(u) (READING.md)
            humps = fp[hump + i * nh * 3:hump + (i + 1) * nh * 3].reshape((nh, 3))
            tau[i] = dz_inverse(kind, fp[dz + i], fp[dz + n + i], fp[dz + 2 * n + i], fp[dz + 3 * n + i], humps, acc)
    flag |= _plant_input(fp, ix, w, ts, tau, dq, s)
    return flag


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
