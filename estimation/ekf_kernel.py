"""The EKF's math, compiled (numba): one call per 1 kHz tick, one at reset.

IMU + leg-kinematics error-state EKF after Bloesch et al., RSS 2012. Nominal state: position
p, velocity v (world), orientation q (base -> world), four foot positions f_i (world), gyro
bias b_g, accelerometer bias b_a; error state (27): dp, dv, dtheta (world frame: R_true =
Exp(dtheta) R), df_LF..df_RH, db_g, db_a (layouts: :mod:`footfall.estimation.ekf_layout`).

Prediction (every IMU sample): w = w_m - b_g, a = R (a_m - b_a) + g,
    p += v dt + a dt^2 / 2;  v += a dt;  R = R Exp(w dt);  feet, biases constant.
Error dynamics: dp' = dp + dv dt; dv' = dv - [R (a_m - b_a)]x dtheta dt - R db_a dt + n_a;
    dtheta' = dtheta - R db_g dt + n_g; df' = df + n_f; db' = db + n_b.
The specific force in dv/dtheta is low-passed: accelerometer noise in the Jacobian would rotate
the (roll/pitch, accel-bias) unobservable direction every tick (overconfident roll/pitch). A
foot in stance gets a small random walk (slip), a foot in swing a large one (released).

Measurement, per stance foot: z_i = FK_i(q) = R^T (f_i - p) + noise (base frame), used
rotated by the current estimate: y_i = R z_i - (f_i - p), H_i: d/dp = -I, d/dtheta =
[f_i - p]x, d/df_i = I; noise R (sigma_kin^2 I + sigma_q^2 J_i J_i^T) R^T. The update runs on
the rows of the legs in use only, with a Cholesky solve of S (at most 12 x 12); a Mahalanobis
gate drops legs failing their own test and updates the others; a stance foot gated for
``reanchor_after`` ticks is re-anchored. At touchdown a foot is re-anchored: f_i = p + R z_i
with its covariance and cross-covariances set from the pose's. A spherical foot rolls: its
measured point is the centre less r times the shank's rotation from the vertical.

Bad input is never propagated: an IMU sample with a NaN / inf or beyond the sensor's range is
replaced by the last good one, a leg whose joint angles are non-finite or outside their band is
not used (both counted). The legs' kinematics are ``footfall.robots.chains``'; the divergence
tests ``ekf_divergence``'s; rotations, the feet's kinematics and the Cholesky solve are
``ekf_math``'s.

Every function here is plain Python numba compiles: ``footfall.robots.jit.python_form`` (or
``Ekf(..., compiled=False)``) runs the same code uncompiled, the readable and debuggable
reference; ``tests/test_estimation_ekf.py`` holds the two equal and checks the update against
filterpy's textbook one.
"""
from __future__ import annotations

import math
import os

import numpy as np
from numba import njit

from footfall.hal.types import GRAVITY
from footfall.robots import chains
from footfall.robots.chains import FK_SCRATCH
from footfall.robots.jit import fingerprint, recompile_if_stale

from . import ekf_divergence, ekf_layout, ekf_math
from .ekf_divergence import divergence
from .ekf_math import _chol_solve, _exp_quat, _leg_noise, _quat_mul_into, _set_R, kinematics
from .ekf_layout import (C_GATED, C_IMU, C_JOINTS, C_NOT_PD, C_REANCHOR, C_TOUCH, CNT, COV, FLT, I_FAULT, I_JAGE,
                         I_MASK, I_NSYM, I_RMFRESH, I_USEKEY, INP, IST, K_ABRW, K_AND, K_AR, K_DIV_ON, K_FALPHA,
                         K_FST, K_FSW, K_GATE, K_GBRW, K_GND, K_GR, K_JEVERY, K_QHALF, K_QMID, K_REANCHOR, K_RFOOT,
                         KIN, LEG_OK, N_IST, NX, QUAT, ROT, STANCE, WK_FK, XN)

# chi-square 99.99 % quantiles for 3, 6, 9, 12 dof (the update's gate, by number of legs)
_GATE = np.array([0.0, 21.108, 27.856, 33.720, 39.134])


def is_compiled() -> bool:
    """Whether :func:`tick` is compiled in this process or cached on disk (best effort)."""
    if STALE:
        return False
    try:
        return bool(tick.signatures) or os.path.exists(tick._cache._cache_file._index_path)
    except AttributeError:  # numba internals moved (or NUMBA_DISABLE_JIT): assume it is there
        return True


@njit(cache=True)
def anchor(leg, xn, R, P, kin, ist, prm):
    """Anchor a foot: f_leg = p + R z; its covariance and cross-covariances from the pose's."""
    fm = kin[12:24].reshape((4, 3))
    JJt = kin[72:108].reshape((4, 3, 3))
    rz = np.empty(3)
    for i in range(3):
        rz[i] = R[i, 0] * fm[leg, 0] + R[i, 1] * fm[leg, 1] + R[i, 2] * fm[leg, 2]
        xn[6 + 3 * leg + i] = xn[i] + rz[i]
    A = np.zeros((3, 3))  # -[R z]x
    A[0, 1] = rz[2]
    A[0, 2] = -rz[1]
    A[1, 0] = -rz[2]
    A[1, 2] = rz[0]
    A[2, 0] = rz[1]
    A[2, 1] = -rz[0]
    row = np.empty((3, NX))
    for i in range(3):
        for c in range(NX):
            row[i, c] = A[i, 0] * P[6, c] + A[i, 1] * P[7, c] + A[i, 2] * P[8, c] + P[i, c]
    nz = np.empty((3, 3))
    _leg_noise(prm, R, JJt, leg, nz)
    blk = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            blk[i, j] = row[i, j] + row[i, 6] * A[j, 0] + row[i, 7] * A[j, 1] + row[i, 8] * A[j, 2] + nz[i, j]
    s = 9 + 3 * leg
    for i in range(3):
        for c in range(NX):
            P[s + i, c] = row[i, c]
            P[c, s + i] = row[i, c]
    for i in range(3):
        for j in range(3):
            P[s + i, s + j] = 0.5 * (blk[i, j] + blk[j, i])
    ist[leg] = 0


@njit(cache=True)
def _predict(dt, xn, quat, R, P, inp, stance, fst, prm, wk):
    w0, w1, w2 = inp[0], inp[1], inp[2]
    a0, a1, a2 = inp[3], inp[4], inp[5]
    px, py, pz, vx, vy, vz = xn[0], xn[1], xn[2], xn[3], xn[4], xn[5]
    wx, wy, wz = w0 - xn[18], w1 - xn[19], w2 - xn[20]
    ax, ay, az = a0 - xn[21], a1 - xn[22], a2 - xn[23]
    fx = R[0, 0] * ax + R[0, 1] * ay + R[0, 2] * az
    fy = R[1, 0] * ax + R[1, 1] * ay + R[1, 2] * az
    fz = R[2, 0] * ax + R[2, 1] * ay + R[2, 2] * az
    awz = fz - GRAVITY
    h = 0.5 * dt * dt
    xn[0] = px + vx * dt + h * fx
    xn[1] = py + vy * dt + h * fy
    xn[2] = pz + vz * dt + h * awz
    xn[3] = vx + fx * dt
    xn[4] = vy + fy * dt
    xn[5] = vz + awz * dt
    dqx, dqy, dqz, dqw = _exp_quat(wx * dt, wy * dt, wz * dt)
    _quat_mul_into(quat, quat[0], quat[1], quat[2], quat[3], dqx, dqy, dqz, dqw)  # q Exp(w dt)
    al = prm[K_FALPHA]
    fst[0] = fst[0] + al * (fx - fst[0])
    fst[1] = fst[1] + al * (fy - fst[1])
    fst[2] = fst[2] + al * (fz - fst[2])
    fx, fy, fz = fst[0], fst[1], fst[2]
    # F = I except: dp/dv = dt I; dv/dth = -[f]x dt (A); dv/dba = -R dt; dth/dbg = -R dt
    A = np.empty((3, 3))
    A[0, 0], A[0, 1], A[0, 2] = 0.0, dt * fz, -dt * fy
    A[1, 0], A[1, 1], A[1, 2] = -dt * fz, 0.0, dt * fx
    A[2, 0], A[2, 1], A[2, 2] = dt * fy, -dt * fx, 0.0
    T = wk[0:9 * NX].reshape((9, NX))  # F P, rows 0:9
    for c in range(NX):
        for i in range(3):
            T[i, c] = P[i, c] + dt * P[3 + i, c]
            T[3 + i, c] = (P[3 + i, c] + A[i, 0] * P[6, c] + A[i, 1] * P[7, c] + A[i, 2] * P[8, c]
                           - dt * (R[i, 0] * P[24, c] + R[i, 1] * P[25, c] + R[i, 2] * P[26, c]))
            T[6 + i, c] = P[6 + i, c] - dt * (R[i, 0] * P[21, c] + R[i, 1] * P[22, c] + R[i, 2] * P[23, c])
    for i in range(9):
        for c in range(NX):
            P[i, c] = T[i, c]
    U = wk[9 * NX:18 * NX].reshape((9, NX))  # (P F^T)^T, columns 0:9 as rows
    for r in range(NX):
        for i in range(3):
            U[i, r] = P[r, i] + dt * P[r, 3 + i]
            U[3 + i, r] = (P[r, 3 + i] + A[i, 0] * P[r, 6] + A[i, 1] * P[r, 7] + A[i, 2] * P[r, 8]
                           - dt * (R[i, 0] * P[r, 24] + R[i, 1] * P[r, 25] + R[i, 2] * P[r, 26]))
            U[6 + i, r] = P[r, 6 + i] - dt * (R[i, 0] * P[r, 21] + R[i, 1] * P[r, 22] + R[i, 2] * P[r, 23])
    for r in range(NX):
        for i in range(9):
            P[r, i] = U[i, r]
    qv = prm[K_AND] ** 2 * dt
    qt = prm[K_GND] ** 2 * dt
    qg = prm[K_GBRW] ** 2 * dt
    qa = prm[K_ABRW] ** 2 * dt
    st, sw = prm[K_FST] ** 2 * dt, prm[K_FSW] ** 2 * dt
    for i in range(3):
        P[3 + i, 3 + i] += qv
        P[6 + i, 6 + i] += qt
        P[21 + i, 21 + i] += qg
        P[24 + i, 24 + i] += qa
    for leg in range(4):
        qf = st if stance[leg] else sw
        for i in range(3):
            P[9 + 3 * leg + i, 9 + 3 * leg + i] += qf
    _set_R(quat, R)


@njit(cache=True)
def _correct(use, xn, quat, R, P, kin, ist, fst, cnt, prm, wk, gate):
    """Kinematic update of the legs in ``use`` (bool (4,), narrowed by the gate): when the whole
    update fails its gate, legs failing their own are dropped and the rest updated ungated."""
    if _update(use, xn, quat, R, P, kin, ist, fst, cnt, prm, wk, gate) == 1:
        _update(use, xn, quat, R, P, kin, ist, fst, cnt, prm, wk, False)


@njit(cache=True)
def _update(use, xn, quat, R, P, kin, ist, fst, cnt, prm, wk, gate):
    """One try of the update; 1 when the gate dropped legs and the others are to be retried."""
    fm = kin[12:24].reshape((4, 3))
    JJt = kin[72:108].reshape((4, 3, 3))
    Rm4 = kin[108:144].reshape((4, 3, 3))
    legs = np.empty(4, np.int64)
    nl = 0
    key = 0
    for leg in range(4):
        if use[leg]:
            legs[nl] = leg
            nl += 1
            key |= 1 << leg
    if nl == 0:
        return 0
    m = 3 * nl
    if key != ist[I_USEKEY]:
        ist[I_USEKEY] = key
        ist[I_RMFRESH] = 0
    if ist[I_RMFRESH] == 0:  # measurement noise in world axes, refreshed with the Jacobians / leg set
        for leg in range(4):
            _leg_noise(prm, R, JJt, leg, Rm4[leg])
        ist[I_RMFRESH] = 1
    o = 18 * NX
    Hth = wk[o:o + 36].reshape((12, 3))  # d y / d theta = [f_i - p]x per used leg
    y = wk[o + 36:o + 48]
    PHt = wk[o + 48:o + 48 + 12 * NX].reshape((12, NX))  # (P H^T)^T: row r is column r
    o2 = o + 48 + 12 * NX
    S = wk[o2:o2 + 144].reshape((12, 12))
    X = wk[o2 + 144:o2 + 144 + 12 * (NX + 1)].reshape((12, NX + 1))  # S^-1 [H P | y]
    for li in range(nl):
        leg = legs[li]
        r = 3 * li
        d0 = xn[6 + 3 * leg] - xn[0]
        d1 = xn[7 + 3 * leg] - xn[1]
        d2 = xn[8 + 3 * leg] - xn[2]
        Hth[r, 0], Hth[r, 1], Hth[r, 2] = 0.0, -d2, d1
        Hth[r + 1, 0], Hth[r + 1, 1], Hth[r + 1, 2] = d2, 0.0, -d0
        Hth[r + 2, 0], Hth[r + 2, 1], Hth[r + 2, 2] = -d1, d0, 0.0
        z0, z1, z2 = fm[leg, 0], fm[leg, 1], fm[leg, 2]
        y[r] = R[0, 0] * z0 + R[0, 1] * z1 + R[0, 2] * z2 - d0
        y[r + 1] = R[1, 0] * z0 + R[1, 1] * z1 + R[1, 2] * z2 - d1
        y[r + 2] = R[2, 0] * z0 + R[2, 1] * z1 + R[2, 2] * z2 - d2
        for a in range(3):  # row of H: -1 at p_a, Hth at theta, +1 at f_leg,a
            fa = 9 + 3 * leg + a
            h0, h1, h2 = Hth[r + a, 0], Hth[r + a, 1], Hth[r + a, 2]
            for c in range(NX):
                PHt[r + a, c] = -P[c, a] + h0 * P[c, 6] + h1 * P[c, 7] + h2 * P[c, 8] + P[c, fa]
    for r in range(m):  # S = H P H^T + Rm
        leg_r = legs[r // 3]
        a = r % 3
        for s in range(m):
            S[r, s] = (-PHt[s, a] + Hth[r, 0] * PHt[s, 6] + Hth[r, 1] * PHt[s, 7] + Hth[r, 2] * PHt[s, 8]
                       + PHt[s, 9 + 3 * leg_r + a])
    for li in range(nl):
        leg = legs[li]
        for i in range(3):
            for j in range(3):
                S[3 * li + i, 3 * li + j] += Rm4[leg, i, j]
    # gate test blocks need S before factorisation
    Sb = wk[o2 + 144 + 12 * (NX + 1):o2 + 144 + 12 * (NX + 1) + 144].reshape((12, 12))
    for r in range(m):
        for s in range(m):
            Sb[r, s] = S[r, s]
        for c in range(NX):
            X[r, c] = PHt[r, c]
        X[r, NX] = y[r]
    if not _chol_solve(S, X, m, NX + 1):  # not positive definite (a broken P): no update
        cnt[C_NOT_PD] += 1
        for leg in range(4):
            use[leg] = False
        return 0
    nis = 0.0
    for r in range(m):
        nis += y[r] * X[r, NX]
    fst[3] = nis
    if gate and nis > _GATE[nl]:
        keep = np.zeros(4, np.bool_)
        nk = 0
        for li in range(nl):
            leg = legs[li]
            r = 3 * li
            B = np.empty((3, 3))
            v = np.empty((3, 1))
            for i in range(3):
                for j in range(3):
                    B[i, j] = Sb[r + i, r + j]
                v[i, 0] = y[r + i]
            yi0, yi1, yi2 = v[0, 0], v[1, 0], v[2, 0]
            if _chol_solve(B, v, 3, 1):
                val = yi0 * v[0, 0] + yi1 * v[1, 0] + yi2 * v[2, 0]
            else:
                val = np.inf
            if val <= _GATE[1]:
                keep[leg] = True
                nk += 1
        if nk < nl:
            for li in range(nl):
                leg = legs[li]
                if not keep[leg]:
                    cnt[C_GATED] += 1
                    ist[leg] += 1
                    if ist[leg] >= prm[K_REANCHOR]:
                        anchor(leg, xn, R, P, kin, ist, prm)
                        cnt[C_REANCHOR] += 1
                        ist[I_MASK] |= 1 << leg  # its next updates are no evidence (divergence)
                    use[leg] = False
            return 0 if nk == 0 else 1
    for li in range(nl):
        ist[legs[li]] = 0
    dx = wk[0:NX]
    for c in range(NX):
        s = 0.0
        for r in range(m):
            s += PHt[r, c] * X[r, NX]
        dx[c] = s
    for i in range(NX):  # P -= (P H^T) S^-1 (H P)
        for r in range(m):
            a = PHt[r, i]
            for j in range(NX):
                P[i, j] -= a * X[r, j]
    ist[I_NSYM] += 1
    if ist[I_NSYM] >= 20:
        for i in range(NX):
            for j in range(i + 1, NX):
                s = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = s
                P[j, i] = s
        ist[I_NSYM] = 0
    # inject
    for i in range(6):
        xn[i] += dx[i]
    for i in range(18):
        xn[6 + i] += dx[9 + i]
    dqx, dqy, dqz, dqw = _exp_quat(dx[6], dx[7], dx[8])
    _quat_mul_into(quat, dqx, dqy, dqz, dqw, quat[0], quat[1], quat[2], quat[3])  # Exp(dth) q
    _set_R(quat, R)
    return 0


@njit(cache=True)
def tick(dt, w_in, a_in, q_in, dq_in, contacts, has_contacts, F, N, prm, geo, wk):
    """One filter tick after the stamp checks (``Ekf.update`` does those): input checks, IMU
    prediction over ``dt``, the legs' kinematics, touchdowns (``contacts`` when
    ``has_contacts``), the kinematic update, the output (F's FLT part) and the divergence tests.
    Returns the divergence fault code (``F_*``) on the tick a test fails, else 0."""
    return _step(dt, w_in, a_in, q_in, dq_in, contacts, has_contacts, F[XN:XN + 24], F[QUAT:QUAT + 4],
                 F[ROT:ROT + 9].reshape((3, 3)), F[COV:COV + NX * NX].reshape((NX, NX)), F[INP:INP + 30],
                 F[KIN:KIN + 144], N[STANCE:STANCE + 4], N[LEG_OK:LEG_OK + 4], N[IST:IST + N_IST],
                 F[FLT:FLT + 19], N[CNT:CNT + 10], prm, geo, wk)


@njit(cache=True)
def start(F, N, prm, geo, wk, contacts, anchor_feet):
    """Reset's part after the pose, velocity, biases, joints and P are in F: the legs'
    kinematics and Jacobians at the joints' angles; feet in ``contacts`` anchored when
    ``anchor_feet`` (their covariance from the pose's), the others put at p + R z; the output."""
    xn, quat, inp = F[XN:XN + 24], F[QUAT:QUAT + 4], F[INP:INP + 30]
    R, P = F[ROT:ROT + 9].reshape((3, 3)), F[COV:COV + NX * NX].reshape((NX, NX))
    kin, fst, ist = F[KIN:KIN + 144], F[FLT:FLT + 19], N[IST:IST + N_IST]
    stance, leg_ok = N[STANCE:STANCE + 4], N[LEG_OK:LEG_OK + 4]
    _set_R(quat, R)
    kinematics(geo, inp[6:18], R, kin, True, prm[K_RFOOT], wk[WK_FK:WK_FK + FK_SCRATCH])
    fm = kin[12:24].reshape((4, 3))
    for leg in range(4):
        if anchor_feet and contacts[leg]:
            anchor(leg, xn, R, P, kin, ist, prm)
        else:
            for i in range(3):
                xn[6 + 3 * leg + i] = xn[i] + (R[i, 0] * fm[leg, 0] + R[i, 1] * fm[leg, 1] + R[i, 2] * fm[leg, 2])
        stance[leg] = 1 if contacts[leg] else 0
        leg_ok[leg] = 1
    ist[I_JAGE] = 0  # the Jacobians are fresh
    ist[I_NSYM] = 0
    ist[I_USEKEY] = -1  # no leg set yet: the measurement noise is refreshed on the first update
    ist[I_RMFRESH] = 0
    fst[0], fst[1], fst[2] = 0.0, 0.0, GRAVITY  # world specific force of a robot at rest
    output(xn, R, inp, kin, stance, fst, prm)


@njit(cache=True)
def _step(dt, w_in, a_in, q_in, dq_in, contacts, has_contacts, xn, quat, R, P, inp, kin,
          stance, leg_ok, ist, fst, cnt, prm, geo, wk):
    """:func:`tick` on the state's parts."""
    # IMU: NaN fails every comparison, so "not (|x| <= range)" rejects NaN and inf too
    gr, ar = prm[K_GR], prm[K_AR]
    if (abs(w_in[0]) <= gr and abs(w_in[1]) <= gr and abs(w_in[2]) <= gr
            and abs(a_in[0]) <= ar and abs(a_in[1]) <= ar and abs(a_in[2]) <= ar):
        for i in range(3):
            inp[i] = w_in[i]
            inp[3 + i] = a_in[i]
    else:
        cnt[C_IMU] += 1
    # joints: a leg with a joint beyond its limits (or NaN) is held at its last good reading
    for leg in range(4):
        ok = True
        for k in range(3):
            j = 3 * leg + k
            if not abs(q_in[j] - prm[K_QMID + j]) <= prm[K_QHALF + j]:
                ok = False
        leg_ok[leg] = 1 if ok else 0
        if ok:
            for k in range(3):
                inp[6 + 3 * leg + k] = q_in[3 * leg + k]
        else:
            cnt[C_JOINTS] += 1
    for j in range(12):
        if math.isfinite(dq_in[j]):
            inp[18 + j] = dq_in[j]
    _predict(dt, xn, quat, R, P, inp, stance, fst, prm, wk)
    ist[I_JAGE] += 1
    jac = ist[I_JAGE] >= prm[K_JEVERY]
    if jac:
        ist[I_JAGE] = 0
        ist[I_RMFRESH] = 0
    kinematics(geo, inp[6:18], R, kin, jac, prm[K_RFOOT], wk[WK_FK:WK_FK + FK_SCRATCH])
    use = np.zeros(4, np.bool_)
    fresh_bits = 0
    for leg in range(4):
        fresh = False
        if has_contacts:
            if contacts[leg]:
                if not stance[leg] and leg_ok[leg]:  # touchdown (once kinematics are valid)
                    anchor(leg, xn, R, P, kin, ist, prm)
                    cnt[C_TOUCH] += 1
                    stance[leg] = 1
                    fresh = True
                    fresh_bits |= 1 << leg
            else:
                stance[leg] = 0
        use[leg] = stance[leg] != 0 and leg_ok[leg] != 0 and not fresh
    _correct(use, xn, quat, R, P, kin, ist, fst, cnt, prm, wk, prm[K_GATE] > 0.5)
    output(xn, R, inp, kin, stance, fst, prm)
    if prm[K_DIV_ON] > 0.5 and ist[I_FAULT] == 0:  # use: the legs whose update was applied
        return divergence(dt, stance, fresh_bits, use, xn, quat, P, ist, prm)
    return 0


@njit(cache=True)
def output(xn, R, inp, kin, stance, fst, prm):
    """World angular velocity (fst 4:7) and feet (fst 7:19): a stance foot is the filter's point
    plus its rolling offset, a swing foot comes from the kinematics."""
    wx, wy, wz = inp[0] - xn[18], inp[1] - xn[19], inp[2] - xn[20]
    for i in range(3):
        fst[4 + i] = R[i, 0] * wx + R[i, 1] * wy + R[i, 2] * wz
    fb = kin[0:12].reshape((4, 3))
    rw = kin[24:36].reshape((4, 3))
    roll = prm[K_RFOOT] > 0.0
    for leg in range(4):
        for i in range(3):
            if stance[leg]:
                fst[7 + 3 * leg + i] = xn[6 + 3 * leg + i] + (rw[leg, i] if roll else 0.0)
            else:
                fst[7 + 3 * leg + i] = (xn[i] + R[i, 0] * fb[leg, 0] + R[i, 1] * fb[leg, 1]
                                        + R[i, 2] * fb[leg, 2])


# what the kernels above compile in from other files (numba's cache sees only this one)
_DEPS = fingerprint(chains, ekf_layout, ekf_divergence, ekf_math, GRAVITY)


@njit(cache=True)
def _compiled_with():
    return _DEPS


STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)
