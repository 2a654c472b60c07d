"""Virtual model control: a virtual spring-damper on the trunk, distributed over the stance feet.

1. ``wrench()``: virtual forces and moments (world frame, about the CoG) from the desired vs the
   current CoG position, orientation and twist, plus gravity compensation.
2. A foot-force distributor turns the wrench into ground reaction forces ``f`` (4, 3) of the
   stance feet with ``A f = W``, ``A = [I ... ; [r_i]x ...]``:
   - :class:`LstsqDistributor`: the paper's least-squares minimum-norm solution ``f = A^+ W``;
   - :class:`QpDistributor`: ``min |A f - W|_S^2 + a |f|^2`` with friction pyramids,
     normal-force bounds and joint torque limits ``|J_i^T f_i| <= tau_max``, solved exactly by a
     compiled dense active-set method (:mod:`control.vmc_kernel`, a few microseconds); or by
     OSQP (``solver="osqp"``, warm-started, its sparsity fixed so each tick only updates numbers).
3. ``tau_ff = -J^T f`` per stance leg (the feet push on the ground with ``-f``; the paper's
   ``tau_ff = J^T f`` with ``f`` the force the foot applies).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from footfall.hal.spatial import rotation_error

from . import vmc_kernel as K

GRAVITY = 9.81


@dataclass
class VmcGains:
    kp_lin: np.ndarray = field(default_factory=lambda: np.array([300.0, 300.0, 600.0]))  # per kg [1/s^2]
    kd_lin: np.ndarray = field(default_factory=lambda: np.array([40.0, 40.0, 50.0]))  # per kg [1/s]
    kp_ang: np.ndarray = field(default_factory=lambda: np.array([1500.0, 2500.0, 800.0]))  # N m/rad
    kd_ang: np.ndarray = field(default_factory=lambda: np.array([150.0, 250.0, 80.0]))  # N m s/rad


def virtual_wrench(mass: float, gains: VmcGains, p_des, v_des, R_des, w_des, p, v, R, w,
                   out: np.ndarray | None = None) -> np.ndarray:
    """(6,) world wrench [F; M] about the CoG that the stance feet must apply to the trunk."""
    W = out if out is not None else np.empty(6)
    W[0:3] = mass * (gains.kp_lin * (p_des - p) + gains.kd_lin * (v_des - v))
    W[2] += mass * GRAVITY
    W[3:6] = gains.kp_ang * rotation_error(R_des, R) + gains.kd_ang * (w_des - w)
    return W


_SKEW_ROWS = np.repeat(np.array([3, 3, 4, 4, 5, 5]), 1)[None, :].repeat(4, 0).ravel()
_SKEW_COLS = (np.array([1, 2, 0, 2, 0, 1])[None, :] + 3 * np.arange(4)[:, None]).ravel()
_SKEW_SRC = np.array([2, 1, 2, 0, 1, 0])  # which coordinate of r each entry takes
_SKEW_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def grasp_matrix(r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(6, 12) map from the four feet's forces to the wrench about the CoG; r (4, 3) = foot - CoG."""
    if out is None:
        out = np.zeros((6, 12))
    A = out
    A[0:3, :] = _EYE_ROW
    A[_SKEW_ROWS, _SKEW_COLS] = (r[:, _SKEW_SRC] * _SKEW_SIGN).ravel()
    return A


_EYE_ROW = np.tile(np.eye(3), (1, 4))
# a standing problem each distributor solves once when it is built (compiles or loads the kernels)
_WARM_R = np.array([[0.4, 0.3, -0.6], [0.4, -0.3, -0.6], [-0.4, 0.3, -0.6], [-0.4, -0.3, -0.6]])
_WARM_STANCE = np.ones(4, dtype=bool)


class LstsqDistributor:
    """Minimum-norm foot forces reproducing the wrench (swing feet get zero).

    Three or more stance feet: compiled (``vmc_kernel.lstsq_forces``), into a buffer of its own
    (the returned (4, 3) array is that buffer: copy it to keep it). Fewer: numpy's lstsq."""

    name = "lstsq"

    def __init__(self):
        self._A = np.zeros((6, 12))
        self._f = np.zeros(12)
        self._wk = np.zeros(K.WK_SIZE)
        self.solve(np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0]), _WARM_R, _WARM_STANCE)  # compile / load now

    def solve(self, W: np.ndarray, r: np.ndarray, stance: np.ndarray, J: np.ndarray | None = None) -> np.ndarray:
        if K.lstsq_forces(W, r, stance, self._f, self._wk) == 0:
            return self._f.reshape(4, 3)
        return self._solve_numpy(W, r, stance)

    def _solve_numpy(self, W: np.ndarray, r: np.ndarray, stance: np.ndarray) -> np.ndarray:
        A = grasp_matrix(r, self._A)
        A *= np.repeat(stance, 3)  # swing legs' columns vanish, so their forces come out zero
        if stance.sum() >= 3:  # full row rank: minimum norm f = A^T (A A^T)^-1 W
            f = A.T @ np.linalg.solve(A @ A.T, W)
        else:
            f = np.linalg.lstsq(A, W, rcond=None)[0]
        return f.reshape(4, 3)


class QpDistributor:
    """Foot forces with friction pyramids, normal-force bounds and joint torque limits.

    ``solver="active-set"`` (default): the exact solution by ``vmc_kernel.qp_forces``, compiled,
    nothing allocated per call. ``solver="osqp"``: OSQP warm-started with its factorization
    kept (the stack's solver before; it stops at its 1e-5 tolerance). Either way a problem the
    solver cannot solve (infeasible bounds, iteration limit) is counted in ``failures`` and
    answered by the least-squares split. The returned (4, 3) array is a buffer of the
    distributor's own."""

    name = "qp"

    def __init__(self, mu: float, fz_max: float, tau_max: np.ndarray, fz_min: float = 5.0,
                 weights=(1.0, 1.0, 1.0, 20.0, 20.0, 20.0), regularization: float = 1e-3,
                 solver: str = "active-set"):
        if solver not in ("active-set", "osqp"):
            raise ValueError(f"unknown QP solver '{solver}'; valid: active-set, osqp")
        self.solver_name = solver
        self.mu, self.fz_min, self.fz_max = mu, fz_min, fz_max
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.S = np.asarray(weights, dtype=float)
        self.alpha = regularization
        self.fallback = LstsqDistributor()
        self.failures = 0
        self._f = np.zeros(12)
        if solver == "osqp":
            self._setup_osqp()
            return
        # mu, fz_min, fz_max, alpha, violation tolerance [N], iteration limit
        self._prm = np.array([mu, fz_min, fz_max, regularization, 1e-8, 100.0])
        self._wk = np.zeros(K.WK_SIZE)
        self.solver = None
        J = np.zeros((4, 3, 3))
        J[:, 0, 1] = J[:, 1, 0] = J[:, 2, 2] = 0.3
        K.qp_forces(np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0]), _WARM_R, _WARM_STANCE, J, self.S,
                    self.tau_max, self._prm, self._f, self._wk)  # compile / load now, not in a tick

    def solve(self, W: np.ndarray, r: np.ndarray, stance: np.ndarray, J: np.ndarray) -> np.ndarray:
        if self.solver is not None:
            return self._solve_osqp(W, r, stance, J)
        if K.qp_forces(W, r, stance, J, self.S, self.tau_max, self._prm, self._f, self._wk) != 0:
            self.failures += 1
            return self.fallback.solve(W, r, stance)
        return self._f.reshape(4, 3)

    # ------------------------------------------------------------------ OSQP
    def _setup_osqp(self) -> None:
        import osqp

        mu = self.mu
        self._Aw = np.zeros((6, 12))
        # P pattern: dense upper triangle; index arrays in CSC order
        P = sp.csc_matrix(np.triu(np.ones((12, 12))))
        self._Pr, self._Pc = self._csc_indices(P)
        # constraint rows per leg: 3 bounds (identity), 4 friction, 3 torque = 10
        self.nc = 40
        C = np.zeros((self.nc, 12))
        for i in range(4):
            r0, c0 = 10 * i, 3 * i
            C[r0:r0 + 3, c0:c0 + 3] = np.eye(3)
            C[r0 + 3, c0], C[r0 + 3, c0 + 2] = 1.0, -mu
            C[r0 + 4, c0], C[r0 + 4, c0 + 2] = -1.0, -mu
            C[r0 + 5, c0 + 1], C[r0 + 5, c0 + 2] = 1.0, -mu
            C[r0 + 6, c0 + 1], C[r0 + 6, c0 + 2] = -1.0, -mu
            C[r0 + 7:r0 + 10, c0:c0 + 3] = 1.0  # torque rows: -J_i^T, filled each tick
        self._C = C
        Cs = sp.csc_matrix(C)
        self._Cr, self._Cc = self._csc_indices(Cs)
        self._l = np.full(self.nc, -np.inf)
        self._u = np.full(self.nc, np.inf)
        for i in range(4):
            self._u[10 * i + 3:10 * i + 7] = 0.0
        self.solver = osqp.OSQP()
        self.solver.setup(P=P, q=np.zeros(12), A=Cs, l=self._l, u=self._u, verbose=False,
                          warm_starting=True, polishing=False, eps_abs=1e-5, eps_rel=1e-5,
                          max_iter=200, adaptive_rho=True)

    @staticmethod
    def _csc_indices(M):
        M = M.tocsc()
        rows = M.indices.copy()
        cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
        return rows, cols

    def _solve_osqp(self, W: np.ndarray, r: np.ndarray, stance: np.ndarray, J: np.ndarray) -> np.ndarray:
        A = grasp_matrix(r, self._Aw)
        AS = A.T * self.S
        P = 2.0 * (AS @ A)
        P[np.diag_indices(12)] += 2.0 * self.alpha
        q = -2.0 * (AS @ W)
        C, l, u = self._C, self._l, self._u
        for i in range(4):
            r0, c0 = 10 * i, 3 * i
            C[r0 + 7:r0 + 10, c0:c0 + 3] = -J[i].T
            tm = self.tau_max[c0:c0 + 3]
            l[r0 + 7:r0 + 10] = -tm
            u[r0 + 7:r0 + 10] = tm
            if stance[i]:
                l[r0:r0 + 3] = (-np.inf, -np.inf, self.fz_min)
                u[r0:r0 + 3] = (np.inf, np.inf, self.fz_max)
            else:
                l[r0:r0 + 3] = 0.0
                u[r0:r0 + 3] = 0.0
        self.solver.update(q=q, l=l, u=u, Px=P[self._Pr, self._Pc], Ax=C[self._Cr, self._Cc])
        res = self.solver.solve(raise_error=False)
        if res.info.status_val not in (1, 2) or res.x is None or not np.all(np.isfinite(res.x)):
            self.failures += 1
            return self.fallback.solve(W, r, stance)
        self._f[:] = res.x
        return self._f.reshape(4, 3)


def make_distributor(kind: str, mu: float, fz_max: float, tau_max: np.ndarray):
    if kind == "lstsq":
        return LstsqDistributor()
    if kind == "qp":
        return QpDistributor(mu, fz_max, tau_max)
    raise ValueError(f"unknown VMC mode '{kind}'; valid: lstsq, qp")


def feedforward_torques(f: np.ndarray, J: np.ndarray, stance: np.ndarray, out: np.ndarray) -> np.ndarray:
    """tau_ff (12,) = -J_i^T f_i for stance legs, zero for swing legs."""
    t = np.einsum("lij,li->lj", J, f)
    np.negative(t, out=t)
    t *= stance[:, None]
    out[:] = t.ravel()
    return out
