"""The EKF's small compiled pieces (numba): rotations of quaternions, the feet's kinematics and
Jacobians in the base frame (a spherical foot's rolling included), a leg's measurement noise,
and the Cholesky solve of the update. Called by ``ekf_kernel``; plain Python uncompiled."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from footfall.robots import chains
from footfall.robots.chains import KNEE, leg_fk
from footfall.robots.jit import fingerprint, recompile_if_stale

from . import ekf_layout
from .ekf_layout import K_SE, K_SK


@njit(cache=True)
def _quat_to_matrix_into(R, x, y, z, w):
    """R (3x3) <- the rotation of the unit quaternion (x, y, z, w)."""
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - z * w)
    R[0, 2] = 2 * (x * z + y * w)
    R[1, 0] = 2 * (x * y + z * w)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - x * w)
    R[2, 0] = 2 * (x * z - y * w)
    R[2, 1] = 2 * (y * z + x * w)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True)
def _exp_quat(wx, wy, wz):
    """Quaternion (x, y, z, w) of the rotation vector (wx, wy, wz)."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-12:
        return 0.5 * wx, 0.5 * wy, 0.5 * wz, 1.0 - th2 / 8.0
    th = math.sqrt(th2)
    s = math.sin(0.5 * th) / th
    return s * wx, s * wy, s * wz, math.cos(0.5 * th)


@njit(cache=True)
def _set_R(quat, R):
    _quat_to_matrix_into(R, quat[0], quat[1], quat[2], quat[3])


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
def kinematics(geo, q, R, kin, jac, rfoot, sc):
    """Feet (centres fb, measured points fm, rolling offsets) in the base frame; J and JJt if ``jac``.
    sc: the chains' scratch (FK_SCRATCH)."""
    fb = kin[0:12].reshape((4, 3))
    fm = kin[12:24].reshape((4, 3))
    rw = kin[24:36].reshape((4, 3))
    J = kin[36:72].reshape((4, 3, 3))
    JJt = kin[72:108].reshape((4, 3, 3))
    for leg in range(4):
        leg_fk(geo, q, leg, fb, J, jac, sc)
        f0, f1, f2 = fb[leg, 0], fb[leg, 1], fb[leg, 2]
        if jac:
            for i in range(3):
                for j in range(3):
                    JJt[leg, i, j] = (J[leg, i, 0] * J[leg, j, 0] + J[leg, i, 1] * J[leg, j, 1]
                                      + J[leg, i, 2] * J[leg, j, 2])
        if rfoot > 0.0:
            # shank direction (foot -> knee) in world axes; its pitch th (about y) and roll al
            # (about x) from the vertical: a ball turned by (al, th, 0) has its centre moved by
            # r * (th, -al, 0) relative to the ground point it rolls on
            k0, k1, k2 = sc[KNEE] - f0, sc[KNEE + 1] - f1, sc[KNEE + 2] - f2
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


# what the kernels above compile in from other files (numba's cache sees only this one)
_DEPS = fingerprint(chains, ekf_layout)


@njit(cache=True)
def _compiled_with():
    return _DEPS


STALE = recompile_if_stale(globals(), _compiled_with, _DEPS)
