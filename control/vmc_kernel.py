"""Compiled (numba) foot-force distribution: the VMC's least-squares split and its QP.

Both take the virtual wrench ``W`` (6), the feet relative to the CoG ``r`` (4, 3), the stance
flags (4, bool) and write the forces into ``f`` (12). Everything they need lives in the
preallocated work array ``wk`` (``WK_SIZE``), so a call allocates nothing.

:func:`lstsq_forces` is :class:`control.vmc.LstsqDistributor`'s minimum-norm solution
``f = A^T (A A^T)^-1 W`` (three or more stance legs; ``A A^T`` by Cholesky).

:func:`qp_forces` solves the VMC QP exactly (a dense dual active-set method, Goldfarb & Idnani
1983, with the active set's small systems re-solved from scratch at each step):

    min |A f - W|_S^2 + alpha |f|^2
    s.t. fz_min <= f_z <= fz_max, |f_x|, |f_y| <= mu f_z   (stance feet)
         |J_i^T f_i| <= tau_max                             (stance legs' joints)
         f_i = 0                                             (swing feet)

The swing feet's forces are zero, so only the stance feet's 3 n forces are variables (every
constraint of a swing foot holds at zero force). The objective is strictly convex (alpha > 0):
the solution is unique, and this solver finds it to rounding (OSQP, which the QP used before,
stops at its tolerance: the two agree to about 1e-3 N).

Returns 0 when solved; 1 when the constraints cannot all hold (e.g. joint torque limits that
forbid ``fz_min``); 2 when the iteration limit was reached.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from footfall.robots import linalg
from footfall.robots.jit import fingerprint, recompile_if_stale
from footfall.robots.linalg import cholesky

N_PRM = 6  # mu, fz_min, fz_max, alpha, tol, max_iter
P_MU, P_FZMIN, P_FZMAX, P_ALPHA, P_TOL, P_MAXIT = range(N_PRM)
NV = 12  # at most 12 forces
NC = 48  # at most 12 inequalities per stance leg

# work array layout (offsets)
_A = 0  # (6, 12) grasp matrix of the stance feet
_G = _A + 72  # (12, 12) Hessian, then its Cholesky factor L (lower)
_H = _G + 144  # (12, 12) inverse Hessian
_C = _H + 144  # (48, 12) constraint rows c_i (c_i . x >= b_i)
_B = _C + NC * NV  # (48,) b_i
_CN = _B + NC  # (48,) |c_i|
_HN = _CN + NC  # (12, 12) H c_j of the active constraints, one per column slot
_M = _HN + 144  # (12, 12) N^T H N and its Cholesky factor
_X = _M + 144  # (12,) primal
_AV = _X + NV  # (12,) linear term a
_Z = _AV + NV  # (12,) primal step
_HNP = _Z + NV  # (12,) H c_p
_RV = _HNP + NV  # (12,) dual step
_U = _RV + NV  # (12,) multipliers of the active set
_T = _U + NV  # (12,) scratch
_ACT = _T + NV  # (12,) active constraint indices (as floats)
_ISACT = _ACT + NV  # (48,) 1.0 where active
_X0 = _ISACT + NC  # (12,) unconstrained minimum H a
_COLS = _X0 + NV  # (4,) leg of each variable block (as floats)
WK_SIZE = _COLS + 4

OK, INFEASIBLE, MAX_ITER = 0, 1, 2


@njit(cache=True)
def _grasp(r, stance, A, cols):
    """A (6, n) for the stance feet; returns n. cols[k] = leg of variable block k (a float)."""
    n = 0
    for leg in range(4):
        if not stance[leg]:
            continue
        c = 3 * (n // 3)
        for i in range(6):
            for j in range(3):
                A[i, c + j] = 0.0
        A[0, c] = 1.0
        A[1, c + 1] = 1.0
        A[2, c + 2] = 1.0
        rx, ry, rz = r[leg, 0], r[leg, 1], r[leg, 2]
        A[3, c + 1] = -rz
        A[3, c + 2] = ry
        A[4, c] = rz
        A[4, c + 2] = -rx
        A[5, c] = -ry
        A[5, c + 1] = rx
        cols[n // 3] = leg
        n += 3
    return n


@njit(cache=True)
def _chol_solve(L, n, b, out):
    """out = (L L^T)^-1 b for the leading n x n block (out may be b)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True)
def lstsq_forces(W, r, stance, f, wk):
    """Minimum-norm f with A f = W (3 or more stance legs). Returns 0, or 1 with fewer legs or a
    singular A A^T (the caller then uses numpy's lstsq)."""
    A = wk[_A:_A + 72].reshape((6, 12))
    M = wk[_M:_M + 144].reshape((12, 12))
    y = wk[_T:_T + NV]
    cols = wk[_COLS:_COLS + 4]
    n = _grasp(r, stance, A, cols)
    for i in range(12):
        f[i] = 0.0
    if n < 9:
        return 1
    for i in range(6):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += A[i, k] * A[j, k]
            M[i, j] = s
    if not cholesky(M, 6):
        return 1
    _chol_solve(M, 6, W, y)
    for b in range(n // 3):
        leg = int(cols[b])
        for j in range(3):
            k = 3 * b + j
            s = 0.0
            for i in range(6):
                s += A[i, k] * y[i]
            f[3 * leg + j] = s
    return 0


@njit(cache=True)
def friction_clamp(f, mu):
    """In place on f (12): f_z >= 0 and |f_xy| <= mu f_z per foot (the lstsq split's bounds)."""
    for leg in range(4):
        fx, fy, fz = f[3 * leg], f[3 * leg + 1], f[3 * leg + 2]
        if fz < 0.0:
            fz = 0.0
            f[3 * leg + 2] = 0.0
        t = math.hypot(fx, fy)
        lim = mu * fz
        if t > lim:
            k = lim / t if t > 1e-9 else 0.0
            f[3 * leg] = fx * k
            f[3 * leg + 1] = fy * k


@njit(cache=True)
def qp_forces(W, r, stance, J, S, tau_max, prm, f, wk):
    """The VMC QP (module docstring); forces into f (12, zero for swing feet). Returns a status."""
    mu, fz_min, fz_max, alpha = prm[P_MU], prm[P_FZMIN], prm[P_FZMAX], prm[P_ALPHA]
    tol = prm[P_TOL]
    max_iter = int(prm[P_MAXIT])
    A = wk[_A:_A + 72].reshape((6, 12))
    G = wk[_G:_G + 144].reshape((12, 12))
    H = wk[_H:_H + 144].reshape((12, 12))
    C = wk[_C:_C + NC * NV].reshape((NC, NV))
    b = wk[_B:_B + NC]
    cn = wk[_CN:_CN + NC]
    HN = wk[_HN:_HN + 144].reshape((12, 12))
    M = wk[_M:_M + 144].reshape((12, 12))
    x = wk[_X:_X + NV]
    av = wk[_AV:_AV + NV]
    z = wk[_Z:_Z + NV]
    hnp = wk[_HNP:_HNP + NV]
    rv = wk[_RV:_RV + NV]
    u = wk[_U:_U + NV]
    tmp = wk[_T:_T + NV]
    act_f = wk[_ACT:_ACT + NV]
    isact = wk[_ISACT:_ISACT + NC]
    x0 = wk[_X0:_X0 + NV]
    cols = wk[_COLS:_COLS + 4]
    act = act_f  # active constraint indices, as floats
    for i in range(12):
        f[i] = 0.0
    n = _grasp(r, stance, A, cols)
    if n == 0:
        return OK
    # objective 1/2 x^T G x - a^T x with G = 2 A^T S A + 2 alpha I, a = 2 A^T S W
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(6):
                s += A[k, i] * S[k] * A[k, j]
            G[i, j] = 2.0 * s
        G[i, i] += 2.0 * alpha
        s = 0.0
        for k in range(6):
            s += A[k, i] * S[k] * W[k]
        av[i] = 2.0 * s
    if not cholesky(G, n):
        return INFEASIBLE
    # H = G^-1 = L^-T L^-1, column by column
    for j in range(n):
        for i in range(n):
            tmp[i] = 1.0 if i == j else 0.0
        _chol_solve(G, n, tmp, tmp)
        for i in range(n):
            H[i, j] = tmp[i]
    # constraints, 12 per stance leg
    m = 0
    for blk in range(n // 3):
        leg = int(cols[blk])
        c0 = 3 * blk
        for rr in range(12):
            for j in range(n):
                C[m + rr, j] = 0.0
        C[m, c0 + 2] = 1.0  # f_z >= fz_min
        b[m] = fz_min
        C[m + 1, c0 + 2] = -1.0  # -f_z >= -fz_max
        b[m + 1] = -fz_max
        for k in range(2):  # mu f_z -+ f_x >= 0, mu f_z -+ f_y >= 0
            C[m + 2 + 2 * k, c0 + k] = -1.0
            C[m + 2 + 2 * k, c0 + 2] = mu
            b[m + 2 + 2 * k] = 0.0
            C[m + 3 + 2 * k, c0 + k] = 1.0
            C[m + 3 + 2 * k, c0 + 2] = mu
            b[m + 3 + 2 * k] = 0.0
        for k in range(3):  # -tau_max <= J_k^T f <= tau_max (J_k: column k of the leg's J)
            tm = tau_max[3 * leg + k]
            for j in range(3):
                C[m + 6 + 2 * k, c0 + j] = J[leg, j, k]
                C[m + 7 + 2 * k, c0 + j] = -J[leg, j, k]
            b[m + 6 + 2 * k] = -tm
            b[m + 7 + 2 * k] = -tm
        m += 12
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += C[i, j] * C[i, j]
        cn[i] = math.sqrt(s)
        isact[i] = 0.0
    # unconstrained minimum
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += H[i, j] * av[j]
        x[i] = s
        x0[i] = s
    q = 0
    refined = False
    status = MAX_ITER
    for it in range(max_iter):
        # the most violated constraint (slack scaled by |c_i|)
        p = -1
        smin = -tol
        for i in range(m):
            if isact[i] != 0.0:
                continue
            s = -b[i]
            for j in range(n):
                s += C[i, j] * x[j]
            s /= cn[i]
            if s < smin:
                smin = s
                p = i
        if p < 0:
            if refined:
                status = OK
                break
            # the steps' rounding accumulates in x: solve the equality-constrained problem of
            # the final active set afresh, x = H (a + N u), N^T H N u = b_A - N^T H a; then
            # look for violations once more (refinement is redone after any later change)
            refined = True
            if q > 0:
                for a_ in range(q):
                    ia = int(act[a_])
                    s = b[ia]
                    for j in range(n):
                        s -= C[ia, j] * x0[j]
                    rv[a_] = s
                    for c_ in range(a_ + 1):
                        s = 0.0
                        for j in range(n):
                            s += C[ia, j] * HN[j, c_]
                        M[a_, c_] = s
                if not cholesky(M, q):
                    return MAX_ITER
                _chol_solve(M, q, rv, rv)
                for i in range(n):
                    s = x0[i]
                    for a_ in range(q):
                        s += HN[i, a_] * rv[a_]
                    x[i] = s
                for a_ in range(q):
                    u[a_] = rv[a_] if rv[a_] > 0.0 else 0.0
            continue
        refined = False
        up = 0.0
        added = False
        for inner in range(NV + 1):
            # primal step z = H c_p - H N r, dual step r = (N^T H N)^-1 N^T H c_p
            for i in range(n):
                s = 0.0
                for j in range(n):
                    s += H[i, j] * C[p, j]
                hnp[i] = s
            for i in range(n):
                z[i] = hnp[i]
            if q > 0:
                for a_ in range(q):
                    ia = int(act[a_])
                    s = 0.0
                    for j in range(n):
                        s += C[ia, j] * hnp[j]
                    rv[a_] = s
                    for c_ in range(a_ + 1):
                        s = 0.0
                        for j in range(n):
                            s += C[ia, j] * HN[j, c_]
                        M[a_, c_] = s
                if not cholesky(M, q):
                    return MAX_ITER
                _chol_solve(M, q, rv, rv)
                for a_ in range(q):
                    ra = rv[a_]
                    for i in range(n):
                        z[i] -= HN[i, a_] * ra
            # partial step (an active multiplier reaches zero) and full step (c_p becomes active)
            t1 = np.inf
            k = -1
            for a_ in range(q):
                if rv[a_] > 0.0:
                    tt = u[a_] / rv[a_]
                    if tt < t1:
                        t1 = tt
                        k = a_
            zc = 0.0
            hc = 0.0
            sp = -b[p]
            for j in range(n):
                zc += z[j] * C[p, j]
                hc += hnp[j] * C[p, j]
                sp += C[p, j] * x[j]
            t2 = np.inf
            if zc > 1e-10 * hc:
                t2 = -sp / zc
            t = t1 if t1 < t2 else t2
            if t == np.inf:
                return INFEASIBLE
            if t2 < np.inf:
                for i in range(n):
                    x[i] += t * z[i]
            for a_ in range(q):
                u[a_] -= t * rv[a_]
            up += t
            if t2 <= t1:  # full step: add p
                act[q] = p
                u[q] = up
                for i in range(n):
                    HN[i, q] = hnp[i]
                isact[p] = 1.0
                q += 1
                added = True
                break
            # partial step: drop the k-th active constraint and step again toward p
            isact[int(act[k])] = 0.0
            for a_ in range(k, q - 1):
                act[a_] = act[a_ + 1]
                u[a_] = u[a_ + 1]
                for i in range(n):
                    HN[i, a_] = HN[i, a_ + 1]
            q -= 1
        if not added:
            return MAX_ITER
    for a_ in range(q, NV):
        act_f[a_] = -1.0
    for blk in range(n // 3):
        leg = int(cols[blk])
        for j in range(3):
            f[3 * leg + j] = x[3 * blk + j]
    return status


# --------------------------------------------------------------------------- the rest of a tick
GRAVITY = 9.81


@njit(cache=True)
def wrench(pos, quat, v, w, feet, com_offset, mass, gains, p_des, v_des, R_des, w_des, W, r):
    """The controller's virtual wrench (``vmc.virtual_wrench`` about the CoG) and the feet's
    levers ``r = feet - CoG``, with the same arithmetic as the numpy code it replaces.

    gains (12): kp_lin, kd_lin (per kg), kp_ang, kd_ang."""
    x, y, z, qw = quat[0], quat[1], quat[2], quat[3]
    R00, R01, R02 = 1 - 2 * (y * y + z * z), 2 * (x * y - z * qw), 2 * (x * z + y * qw)
    R10, R11, R12 = 2 * (x * y + z * qw), 1 - 2 * (x * x + z * z), 2 * (y * z - x * qw)
    R20, R21, R22 = 2 * (x * z - y * qw), 2 * (y * z + x * qw), 1 - 2 * (x * x + y * y)
    c0, c1, c2 = com_offset[0], com_offset[1], com_offset[2]
    o0 = R00 * c0 + R01 * c1 + R02 * c2
    o1 = R10 * c0 + R11 * c1 + R12 * c2
    o2 = R20 * c0 + R21 * c1 + R22 * c2
    p0, p1, p2 = pos[0] + o0, pos[1] + o1, pos[2] + o2
    w0, w1, w2 = w[0], w[1], w[2]
    v0 = v[0] + (w1 * o2 - w2 * o1)
    v1 = v[1] + (w2 * o0 - w0 * o2)
    v2 = v[2] + (w0 * o1 - w1 * o0)
    W[0] = mass * (gains[0] * (p_des[0] - p0) + gains[3] * (v_des[0] - v0))
    W[1] = mass * (gains[1] * (p_des[1] - p1) + gains[4] * (v_des[1] - v1))
    W[2] = mass * (gains[2] * (p_des[2] - p2) + gains[5] * (v_des[2] - v2))
    W[2] += mass * GRAVITY
    # rotation error: log map of E = R_des R^T (hal.spatial.rotation_error)
    E00 = R_des[0, 0] * R00 + R_des[0, 1] * R01 + R_des[0, 2] * R02
    E01 = R_des[0, 0] * R10 + R_des[0, 1] * R11 + R_des[0, 2] * R12
    E02 = R_des[0, 0] * R20 + R_des[0, 1] * R21 + R_des[0, 2] * R22
    E10 = R_des[1, 0] * R00 + R_des[1, 1] * R01 + R_des[1, 2] * R02
    E11 = R_des[1, 0] * R10 + R_des[1, 1] * R11 + R_des[1, 2] * R12
    E12 = R_des[1, 0] * R20 + R_des[1, 1] * R21 + R_des[1, 2] * R22
    E20 = R_des[2, 0] * R00 + R_des[2, 1] * R01 + R_des[2, 2] * R02
    E21 = R_des[2, 0] * R10 + R_des[2, 1] * R11 + R_des[2, 2] * R12
    E22 = R_des[2, 0] * R20 + R_des[2, 1] * R21 + R_des[2, 2] * R22
    c = 0.5 * (E00 + E11 + E22 - 1.0)
    c = max(-1.0, min(1.0, c))
    angle = math.acos(c)
    k = 0.5 if angle < 1e-6 else angle / (2.0 * math.sin(angle))
    e0, e1, e2 = k * (E21 - E12), k * (E02 - E20), k * (E10 - E01)
    W[3] = gains[6] * e0 + gains[9] * (w_des[0] - w0)
    W[4] = gains[7] * e1 + gains[10] * (w_des[1] - w1)
    W[5] = gains[8] * e2 + gains[11] * (w_des[2] - w2)
    for leg in range(4):
        r[leg, 0] = feet[leg, 0] - p0
        r[leg, 1] = feet[leg, 1] - p1
        r[leg, 2] = feet[leg, 2] - p2


@njit(cache=True)
def command(f, J, stance, g, clamp_mu, q_ref, dq_ref, dt, q, dq, kp, kd,
            forces, tau_ff, q_des, dq_des, cmd_tau_ff, tau_fb):
    """The rest of the tick from the foot forces ``f`` (12): the friction clamp when
    ``clamp_mu >= 0`` (the lstsq split), ``tau_ff = -J^T f`` for stance legs and ``g`` (the leg's
    own gravity) for swing legs, the hybrid command toward the reference (``q_des`` advanced by
    ``dq_ref dt``) and the drive's PD part ``tau_fb`` for the record. ``forces`` (12) gets f."""
    if clamp_mu >= 0.0:
        friction_clamp(f, clamp_mu)
    for i in range(12):
        forces[i] = f[i]
    for leg in range(4):
        for j in range(3):
            if stance[leg]:
                t = J[leg, 0, j] * f[3 * leg] + J[leg, 1, j] * f[3 * leg + 1] + J[leg, 2, j] * f[3 * leg + 2]
                tau_ff[3 * leg + j] = -t
            else:
                tau_ff[3 * leg + j] = g[3 * leg + j]
    for i in range(12):
        qd = dq_ref[i] * dt
        qd += q_ref[i]
        q_des[i] = qd
        dq_des[i] = dq_ref[i]
        cmd_tau_ff[i] = tau_ff[i]
        tb = qd - q[i]
        tb *= kp[i]
        tau_fb[i] = tb + kd[i] * (dq_ref[i] - dq[i])


# what the kernels above compile in from other files (numba's cache sees only this one)
_DEPS = fingerprint(linalg)


@njit(cache=True)
def _compiled_with():
    return _DEPS


STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)
