"""The EKF's 1 kHz tick as one compiled (numba) call: the same arithmetic as ``Ekf``'s numpy path.

:class:`~footfall.estimation.ekf.Ekf` keeps its state in a handful of preallocated arrays; with
``backend="numba"`` (the default when numba is installed) ``Ekf.update`` hands them to
:func:`tick`, which does the input checks, the IMU prediction, the legs' forward kinematics
(3-joint revolute chains taken from the pinocchio model, :func:`leg_geometry`), touchdown
re-anchoring, the gated kinematic update and the injection in one call. The numpy path
(``backend="numpy"``) is the readable reference it is tested against
(``tests/test_estimation_ekf.py``); ``backend="filterpy"`` the textbook update.

The kinematic update is done on the rows of the legs in use only (an unused leg's rows are
decoupled in the numpy path's fixed 12-row form, so this is the same update), with a Cholesky
solve of S written out for its at most 12 x 12.

Array layouts (all float64 unless said, written by ``Ekf``):
    prm   parameters, indices ``K_*`` below; q_mid (12) at K_QMID, q_half (12) at K_QHALF, the
          divergence tests' from K_DIV
    geo   (4, 48) per leg: three joints x (R 3x3 row-major, t 3, axis 3) of the joint placement in
          its parent and the joint axis in its own frame, then the foot point in the knee frame (3)
    inp   last good inputs: w 0:3, a 3:6, q 6:18, dq 18:30
    kin   fb 0:12, fm 12:24, roll_w 24:36, J 36:72, JJt 72:108, Rm4 108:144 (legs x 3 [x 3])
    ist   int64: gated_run 0:4, j_age 4, n_sym 5, use_key 6 (-1: none), rm_fresh 7, then the
          divergence tests' (``ekf.I_RUN`` ...): rejection run (ns) 8, legs re-anchored 9 and
          touched down 10 during it (bit masks), longest run (ns) 11, fault code 12, where 13
    fst   f_lp 0:3, last NIS 3, output: world angular velocity 4:7, feet 7:19
    cnt   int64 counters, in ``EkfCounters.FIELDS`` order
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.core.registry import CPUDispatcher

from footfall.estimation import ekf as _ekf
from footfall.estimation.ekf import F_REJECTED, I_FAULT, I_MASK, I_WHERE
from footfall.estimation.ekf import _rejection_run_py, _state_check_py
from footfall.estimation.ekf import _exp_quat as _exp_quat_py
from footfall.estimation.ekf import _quat_to_matrix_into as _quat_to_matrix_into_py

NX = 27
# prm indices
K_GR, K_AR, K_AND, K_GND, K_GBRW, K_ABRW, K_FST, K_FSW, K_SK, K_SE = range(10)
K_JEVERY, K_GATE, K_REANCHOR, K_FALPHA, K_RFOOT = range(10, 15)
K_QMID, K_QHALF = 15, 27
# divergence: on, window (ns), min stance legs, position / velocity / attitude variance bounds
K_DIV = 39
K_DIV_ON, K_DIV_WIN, K_DIV_MINST, K_DIV_P2, K_DIV_V2, K_DIV_TH2 = range(K_DIV, K_DIV + 6)
N_PRM = 45
# counter indices (EkfCounters.FIELDS)
C_IMU, C_JOINTS, C_GATED, C_TOUCH, C_REANCHOR, C_NOT_PD = 1, 2, 5, 6, 7, 8
# chi-square 99.99 % quantiles for 3, 6, 9, 12 dof (as in ekf.py)
_GATE = np.array([0.0, 21.108, 27.856, 33.720, 39.134])
WK_SIZE = 3000


def is_compiled() -> bool:
    """Whether :func:`tick` is compiled in this process or cached on disk (best effort)."""
    if _stale:
        return False
    try:
        import os
        return bool(tick.signatures) or os.path.exists(tick._cache._cache_file._index_path)
    except Exception:  # numba internals moved: assume the cache is there
        return True


def leg_geometry(model, foot_ids, iq) -> np.ndarray:
    """(4, 48) chain geometry of each leg from a pinocchio model (neutral free-flyer = base frame).

    Each foot frame must hang from three revolute joints below the root; their configuration
    indices must be ``iq`` (leg order). The joint axis is taken from the joint's own motion
    (Log of its rotation at a test angle), so RX/RY/RZ and unaligned revolute joints all work.
    """
    import pinocchio as pin
    geo = np.zeros((4, 48))
    data = model.createData()
    for leg, fid in enumerate(foot_ids):
        chain = []
        j = model.frames[fid].parentJoint
        while j > 0 and model.joints[j].nq == 1:
            chain.append(j)
            j = model.parents[j]
        chain.reverse()
        if len(chain) != 3:
            raise ValueError(f"foot frame '{model.frames[fid].name}' hangs from {len(chain)} one-dof joints, "
                             "the compiled EKF needs 3 (use backend='numpy')")
        for k, jid in enumerate(chain):
            if model.idx_qs[jid] != int(iq[3 * leg + k]):
                raise ValueError(f"joint '{model.names[jid]}' is not the leg's joint {k} (use backend='numpy')")
            q = pin.neutral(model)
            q[model.idx_qs[jid]] = 0.5
            pin.forwardKinematics(model, data, q)
            plc = model.jointPlacements[jid]
            axis = pin.log3(plc.rotation.T @ data.liMi[jid].rotation) / 0.5
            o = 15 * k
            geo[leg, o:o + 9] = plc.rotation.reshape(-1)
            geo[leg, o + 9:o + 12] = plc.translation
            geo[leg, o + 12:o + 15] = axis / np.linalg.norm(axis)
        geo[leg, 45:48] = model.frames[fid].placement.translation
    return geo


@njit(cache=True)
def _rot_axis(ax, ay, az, th, out):
    c, s = math.cos(th), math.sin(th)
    C = 1.0 - c
    out[0, 0] = c + ax * ax * C
    out[0, 1] = ax * ay * C - az * s
    out[0, 2] = ax * az * C + ay * s
    out[1, 0] = ay * ax * C + az * s
    out[1, 1] = c + ay * ay * C
    out[1, 2] = ay * az * C - ax * s
    out[2, 0] = az * ax * C - ay * s
    out[2, 1] = az * ay * C + ax * s
    out[2, 2] = c + az * az * C


_quat_to_matrix_into = njit(cache=True)(_quat_to_matrix_into_py)


@njit(cache=True)
def _set_R(quat, R):
    _quat_to_matrix_into(R, quat[0], quat[1], quat[2], quat[3])


_exp_quat = njit(cache=True)(_exp_quat_py)
_rejection_run = njit(cache=True)(_rejection_run_py)
_state_check = njit(cache=True)(_state_check_py)


@njit(cache=True)
def divergence(dt, stance, fresh, used, xn, quat, P, ist, prm):
    """The divergence tests at the end of a tick (``Ekf._divergence`` on the numpy path): the
    fault code (``ekf.F_*``) when one fails, else 0."""
    tripped = _rejection_run(dt, stance, fresh, used, ist, prm[K_DIV_WIN], prm[K_DIV_MINST])
    code = _state_check(xn, quat, P, ist, prm[K_DIV_P2], prm[K_DIV_V2], prm[K_DIV_TH2])
    if code == 0 and tripped:
        ist[I_FAULT] = F_REJECTED
        ist[I_WHERE] = 0
        code = F_REJECTED
    return code


@njit(cache=True)
def _quat_mul_into(quat, ax, ay, az, aw, bx, by, bz, bw):
    """quat <- normalised a * b (quaternions x, y, z, w)."""
    nx = aw * bx + ax * bw + ay * bz - az * by
    ny = aw * by - ax * bz + ay * bw + az * bx
    nz = aw * bz + ax * by - ay * bx + az * bw
    nw = aw * bw - ax * bx - ay * by - az * bz
    n = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    quat[0], quat[1], quat[2], quat[3] = nx * n, ny * n, nz * n, nw * n


@njit(cache=True)
def kinematics(geo, q, R, kin, jac, rfoot):
    """Feet (centres fb, measured points fm, rolling offsets) in the base frame; J and JJt if ``jac``."""
    fb = kin[0:12].reshape((4, 3))
    fm = kin[12:24].reshape((4, 3))
    rw = kin[24:36].reshape((4, 3))
    J = kin[36:72].reshape((4, 3, 3))
    JJt = kin[72:108].reshape((4, 3, 3))
    Rc = np.empty((3, 3))
    Rj = np.empty((3, 3))
    Rq = np.empty((3, 3))
    org = np.empty((3, 3))  # joint origins
    axw = np.empty((3, 3))  # joint axes, base frame
    for leg in range(4):
        g = geo[leg]
        pc0, pc1, pc2 = 0.0, 0.0, 0.0
        for i in range(3):
            for j in range(3):
                Rc[i, j] = 1.0 if i == j else 0.0
        for k in range(3):
            o = 15 * k
            t0, t1, t2 = g[o + 9], g[o + 10], g[o + 11]
            pj0 = pc0 + Rc[0, 0] * t0 + Rc[0, 1] * t1 + Rc[0, 2] * t2
            pj1 = pc1 + Rc[1, 0] * t0 + Rc[1, 1] * t1 + Rc[1, 2] * t2
            pj2 = pc2 + Rc[2, 0] * t0 + Rc[2, 1] * t1 + Rc[2, 2] * t2
            for i in range(3):
                for j in range(3):
                    Rj[i, j] = Rc[i, 0] * g[o + j] + Rc[i, 1] * g[o + 3 + j] + Rc[i, 2] * g[o + 6 + j]
            a0, a1, a2 = g[o + 12], g[o + 13], g[o + 14]
            for i in range(3):
                axw[k, i] = Rj[i, 0] * a0 + Rj[i, 1] * a1 + Rj[i, 2] * a2
            org[k, 0], org[k, 1], org[k, 2] = pj0, pj1, pj2
            _rot_axis(a0, a1, a2, q[3 * leg + k], Rq)
            for i in range(3):
                for j in range(3):
                    Rc[i, j] = Rj[i, 0] * Rq[0, j] + Rj[i, 1] * Rq[1, j] + Rj[i, 2] * Rq[2, j]
            pc0, pc1, pc2 = pj0, pj1, pj2
        t0, t1, t2 = g[45], g[46], g[47]
        f0 = pc0 + Rc[0, 0] * t0 + Rc[0, 1] * t1 + Rc[0, 2] * t2
        f1 = pc1 + Rc[1, 0] * t0 + Rc[1, 1] * t1 + Rc[1, 2] * t2
        f2 = pc2 + Rc[2, 0] * t0 + Rc[2, 1] * t1 + Rc[2, 2] * t2
        fb[leg, 0], fb[leg, 1], fb[leg, 2] = f0, f1, f2
        if jac:
            for k in range(3):
                d0, d1, d2 = f0 - org[k, 0], f1 - org[k, 1], f2 - org[k, 2]
                J[leg, 0, k] = axw[k, 1] * d2 - axw[k, 2] * d1
                J[leg, 1, k] = axw[k, 2] * d0 - axw[k, 0] * d2
                J[leg, 2, k] = axw[k, 0] * d1 - axw[k, 1] * d0
            for i in range(3):
                for j in range(3):
                    JJt[leg, i, j] = (J[leg, i, 0] * J[leg, j, 0] + J[leg, i, 1] * J[leg, j, 1]
                                      + J[leg, i, 2] * J[leg, j, 2])
        if rfoot > 0.0:
            # knee (origin of the last joint) -> as in Ekf._kinematics: th, -al of the shank
            k0, k1, k2 = org[2, 0] - f0, org[2, 1] - f1, org[2, 2] - f2
            dw0 = R[0, 0] * k0 + R[0, 1] * k1 + R[0, 2] * k2
            dw1 = R[1, 0] * k0 + R[1, 1] * k1 + R[1, 2] * k2
            dw2 = R[2, 0] * k0 + R[2, 1] * k1 + R[2, 2] * k2
            r0 = rfoot * math.atan2(dw0, dw2)
            r1 = rfoot * math.atan2(dw1, dw2)
            rw[leg, 0], rw[leg, 1], rw[leg, 2] = r0, r1, 0.0
            for i in range(3):  # fm = fb - R^T rw
                fm[leg, i] = fb[leg, i] - (R[0, i] * r0 + R[1, i] * r1)
        else:
            fm[leg, 0], fm[leg, 1], fm[leg, 2] = f0, f1, f2


@njit(cache=True)
def _leg_noise(prm, R, JJt, leg, out):
    """R (sigma_e^2 J J^T) R^T + sigma_k^2 I of one leg into out (3x3)."""
    se2 = prm[K_SE] * prm[K_SE]
    sk2 = prm[K_SK] * prm[K_SK]
    T = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            T[i, j] = (R[i, 0] * JJt[leg, 0, j] + R[i, 1] * JJt[leg, 1, j] + R[i, 2] * JJt[leg, 2, j]) * se2
    for i in range(3):
        for j in range(3):
            out[i, j] = T[i, 0] * R[j, 0] + T[i, 1] * R[j, 1] + T[i, 2] * R[j, 2]
        out[i, i] += sk2


@njit(cache=True)
def anchor(leg, xn, R, P, kin, ist, prm):
    """f_leg = p + R z; covariance and cross-covariances from the pose's (Ekf._anchor)."""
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
    awz = fz - 9.81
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
def _chol_solve(S, B, m, nb):
    """In place: S (m x m, SPD, lower triangle used) -> its Cholesky factor, B (m x nb) -> S^-1 B.
    False if S is not positive definite."""
    for j in range(m):
        s = S[j, j]
        for k in range(j):
            s -= S[j, k] * S[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        S[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    for c in range(nb):  # forward then backward substitution
        for i in range(m):
            s = B[i, c]
            for k in range(i):
                s -= S[i, k] * B[k, c]
            B[i, c] = s / S[i, i]
        for i in range(m - 1, -1, -1):
            s = B[i, c]
            for k in range(i + 1, m):
                s -= S[k, i] * B[k, c]
            B[i, c] = s / S[i, i]
    return True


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
    if key != ist[6]:
        ist[6] = key
        ist[7] = 0
    if ist[7] == 0:  # measurement noise in world axes, refreshed with the Jacobians / leg set
        for leg in range(4):
            _leg_noise(prm, R, JJt, leg, Rm4[leg])
        ist[7] = 1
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
    ist[5] += 1
    if ist[5] >= 20:
        for i in range(NX):
            for j in range(i + 1, NX):
                s = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = s
                P[j, i] = s
        ist[5] = 0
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
def tick(dt, w_in, a_in, q_in, dq_in, contacts, has_contacts, xn, quat, R, P, inp, kin,
         stance, leg_ok, ist, fst, cnt, prm, geo, wk):
    """One filter tick after the stamp checks (``Ekf.update`` does those); fills ``fst[4:19]``.
    Returns the divergence fault code (``ekf.F_*``) on the tick a test fails, else 0."""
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
        leg_ok[leg] = ok
        if ok:
            for k in range(3):
                inp[6 + 3 * leg + k] = q_in[3 * leg + k]
        else:
            cnt[C_JOINTS] += 1
    for j in range(12):
        if math.isfinite(dq_in[j]):
            inp[18 + j] = dq_in[j]
    _predict(dt, xn, quat, R, P, inp, stance, fst, prm, wk)
    ist[4] += 1
    jac = ist[4] >= prm[K_JEVERY]
    if jac:
        ist[4] = 0
        ist[7] = 0
    kinematics(geo, inp[6:18], R, kin, jac, prm[K_RFOOT])
    use = np.zeros(4, np.bool_)
    fresh_bits = 0
    for leg in range(4):
        fresh = False
        if has_contacts:
            if contacts[leg]:
                if not stance[leg] and leg_ok[leg]:  # touchdown (once kinematics are valid)
                    anchor(leg, xn, R, P, kin, ist, prm)
                    cnt[C_TOUCH] += 1
                    stance[leg] = True
                    fresh = True
                    fresh_bits |= 1 << leg
            else:
                stance[leg] = False
        use[leg] = stance[leg] and leg_ok[leg] and not fresh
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


# numba keys a cached function on the stamp of its own file only, and :func:`tick` inlines the
# functions it takes from ekf.py (their constants too): a cache written before ekf.py changed
# would load as it was. The shared code's fingerprint is compiled in; when it differs from
# ekf.py's, every cached kernel of this module is recompiled (``recompile`` drops its cache).
def _fingerprint() -> int:
    import zlib
    h = 0
    for fn in (_rejection_run_py, _state_check_py, _exp_quat_py, _quat_to_matrix_into_py):
        code = fn.__code__
        names = {n: getattr(_ekf, n) for n in code.co_names if isinstance(getattr(_ekf, n, None), int)}
        h = zlib.crc32(code.co_code + repr((code.co_consts, sorted(names.items()))).encode(), h)
    layout = sorted((n, v) for n, v in vars(_ekf).items() if n.startswith(("I_", "F_", "N_IST")))
    return zlib.crc32(repr(layout).encode(), h)


_SHARED = _fingerprint()


@njit(cache=True)
def _compiled_with():
    return _SHARED


_stale = _compiled_with() != _SHARED
if _stale:
    for _obj in list(globals().values()):
        if isinstance(_obj, CPUDispatcher):
            _obj.recompile()
