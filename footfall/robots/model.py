"""Kinematics and gravity of a robot description, through pinocchio (free-flyer base).

Everything is in the stack's canonical joint order (LF, RF, LH, RH x HAA, HFE, KFE); the
mapping to pinocchio's own order is done once here.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from . import RobotConfig

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _solve3(A: np.ndarray, b: np.ndarray, det_min: float = 1e-6):
    """Solve four 3x3 systems A x = b by the adjugate, in Python floats: (4, 3, 3), (4, 3) -> (4, 3).

    For systems this small numpy's per-call overhead dominates (~14 us batched, ~50 us one by
    one here); scalar arithmetic takes ~10 us. Returns None when a system is near singular.
    """
    out = []
    for (row_a, row_b, row_c), (x, y, z) in zip(A.tolist(), b.tolist()):
        a0, a1, a2 = row_a
        b0, b1, b2 = row_b
        c0, c1, c2 = row_c
        i00, i01, i02 = b1 * c2 - b2 * c1, a2 * c1 - a1 * c2, a1 * b2 - a2 * b1
        i10, i11, i12 = b2 * c0 - b0 * c2, a0 * c2 - a2 * c0, a2 * b0 - a0 * b2
        i20, i21, i22 = b0 * c1 - b1 * c0, a1 * c0 - a0 * c1, a0 * b1 - a1 * b0
        det = a0 * i00 + a1 * i10 + a2 * i20
        if abs(det) < det_min:
            return None
        out.append(((i00 * x + i01 * y + i02 * z) / det, (i10 * x + i11 * y + i12 * z) / det,
                    (i20 * x + i21 * y + i22 * z) / det))
    return np.array(out)


class RobotModel:
    def __init__(self, cfg: RobotConfig):
        self.cfg = cfg
        self.model = pin.buildModelFromUrdf(str(cfg.urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self._ik_data = self.model.createData()
        m = self.model
        jids = [m.getJointId(n) for n in cfg.joint_names]
        if any(j >= m.njoints for j in jids):
            missing = [n for n, j in zip(cfg.joint_names, jids) if j >= m.njoints]
            raise ValueError(f"{cfg.name}: joints {missing} not in {cfg.urdf_path}")
        self.iq = np.array([m.joints[j].idx_q for j in jids])
        self.iv = np.array([m.joints[j].idx_v for j in jids])
        self.foot_ids = [m.getFrameId(f) for f in cfg.foot_frames]
        # each leg's three joints are consecutive in pinocchio's order too: keep plain slices
        for leg in range(4):
            v, qi = self.iv[3 * leg:3 * leg + 3], self.iq[3 * leg:3 * leg + 3]
            if not (np.all(np.diff(v) == 1) and np.all(np.diff(qi) == 1)):
                raise ValueError(f"{cfg.name}: leg {leg} joints are not consecutive in the URDF tree")
        self._vs = [slice(int(self.iv[3 * k]), int(self.iv[3 * k]) + 3) for k in range(4)]
        self._qs = [slice(int(self.iq[3 * k]), int(self.iq[3 * k]) + 3) for k in range(4)]
        self._eye3 = np.eye(3)
        self._Jik = np.zeros((4, 3, 3))
        self._pik = np.zeros((4, 3))
        self._iq_all = self.iq.copy()
        self._qlo_all = m.lowerPositionLimit[self.iq].copy()
        self._qhi_all = m.upperPositionLimit[self.iq].copy()
        self.q_min = m.lowerPositionLimit[self.iq].copy()
        self.q_max = m.upperPositionLimit[self.iq].copy()
        self.dq_max = m.velocityLimit[self.iv].copy()
        self.mass = float(pin.computeTotalMass(m))
        ik_cfg = getattr(cfg, "ik", None) or {}
        self._ik_max_step = float(ik_cfg["max_step"]) if ik_cfg.get("max_step") is not None else None
        self._ik_active_set = bool(ik_cfg.get("active_set", False))
        self.q = pin.neutral(m)
        self._q_ik = pin.neutral(m)
        self._feet = np.zeros((4, 3))
        self._J = np.zeros((4, 3, 3))

    # ----------------------------------------------------------------- state
    def update(self, position, orientation, q_joints) -> None:
        """Forward kinematics and Jacobians at a base pose (world) and joint angles."""
        q = self.q
        q[0:3] = position
        q[3:7] = orientation
        q[self.iq] = q_joints
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        for leg, fid in enumerate(self.foot_ids):
            self._feet[leg] = self.data.oMf[fid].translation
            self._J[leg] = pin.getFrameJacobian(self.model, self.data, fid, _LWA)[:3, self._vs[leg]]

    @property
    def feet(self) -> np.ndarray:
        """(4, 3) world foot positions at the last ``update``."""
        return self._feet

    @property
    def foot_jacobians(self) -> np.ndarray:
        """(4, 3, 3): d(foot position, world axes)/d(leg joints) at the last ``update``."""
        return self._J

    def com(self) -> np.ndarray:
        return pin.centerOfMass(self.model, self.data, self.q, False).copy()

    def gravity_torques(self) -> np.ndarray:
        """Joint torques that hold each leg's own weight, at the last ``update``."""
        g = pin.computeGeneralizedGravity(self.model, self.data, self.q)
        return g[self.iv]

    def feet_in_base(self, q_joints) -> np.ndarray:
        """(4, 3) foot positions in the base frame for joint angles."""
        self.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), q_joints)
        return self._feet.copy()

    # ----------------------------------------------------------------- inverse kinematics
    def ik(self, feet_base: np.ndarray, q_init: np.ndarray, iters: int = 8, tol: float = 1e-4,
           damping: float = 1e-4, trust_step: float = 0.0) -> tuple[np.ndarray, float]:
        """Joint angles putting each foot at ``feet_base`` (4, 3, base frame).

        Damped Newton per leg (batched over the four legs), warm-started from ``q_init``,
        clipped to the joint limits. Returns (q, worst foot error in m, measured after the last
        step). With ``trust_step > 0``, a residual below it is corrected by one Newton step and
        returned without re-measuring (tracking at 250 Hz, where the target moved by
        millimetres since the last exact solution; the returned error is then NaN).
        """
        m, d, qf = self.model, self._ik_data, self._q_ik
        qf[self._iq_all] = q_init
        J, pos, eye = self._Jik, self._pik, self._eye3
        err_max = np.inf
        for it in range(iters + 1):
            pin.computeJointJacobians(m, d, qf)
            pin.updateFramePlacements(m, d)
            for leg, fid in enumerate(self.foot_ids):
                pos[leg] = d.oMf[fid].translation
            e = feet_base - pos
            err_max = float(np.sqrt((e * e).sum(axis=1).max()))
            if err_max < tol or it == iters:
                break
            trusted = err_max < trust_step
            for leg, fid in enumerate(self.foot_ids):
                J[leg] = pin.getFrameJacobian(m, d, fid, _LWA)[:3, self._vs[leg]]
            dq = _solve3(J, e)  # Newton step
            if dq is None:  # near a singularity: damped least squares, J^T (J J^T + l I)^-1 e
                JJt = J @ J.transpose(0, 2, 1)
                JJt += damping * eye
                dq = np.einsum("lji,lj->li", J, np.linalg.solve(JJt, e[..., None])[..., 0])
            if self._ik_max_step is not None or self._ik_active_set:
                dq = self._limit_step(J, e, dq, qf[self._iq_all])
            qn = qf[self._iq_all] + dq.ravel()
            np.maximum(qn, self._qlo_all, out=qn)
            np.minimum(qn, self._qhi_all, out=qn)
            qf[self._iq_all] = qn
            if trusted:
                err_max = float("nan")
                break
        return qf[self._iq_all], err_max

    def _limit_step(self, J: np.ndarray, e: np.ndarray, dq: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The configured ``[ik]`` safeguards on one Newton step ``dq`` (4, 3) from ``q`` (12,).

        Active set: a leg whose step would carry a joint past its limit is re-solved by least
        squares over its other joints, that joint moved just to its limit. Then each leg's step
        is scaled to at most ``max_step``. Only legs that need it are touched: a reachable target
        away from the limits gets the plain Newton step."""
        lo, hi = self._qlo_all, self._qhi_all
        out = dq
        if self._ik_active_set:
            qn = q + dq.ravel()
            bad = ((qn < lo) | (qn > hi)).reshape(4, 3)
            if bad.any():
                out = dq.copy()
                for leg in np.flatnonzero(bad.any(axis=1)):
                    sl = slice(3 * leg, 3 * leg + 3)
                    d = out[leg]
                    fixed = bad[leg].copy()
                    for _ in range(3):
                        d = np.where(fixed, np.clip(q[sl] + d, lo[sl], hi[sl]) - q[sl], d)
                        free = ~fixed
                        if not free.any():
                            break
                        r = e[leg] - J[leg][:, fixed] @ d[fixed]
                        d_free = np.linalg.lstsq(J[leg][:, free], r, rcond=None)[0]
                        d = d.copy()
                        d[free] = d_free
                        qn_leg = q[sl] + d
                        newly = free & ((qn_leg < lo[sl]) | (qn_leg > hi[sl]))
                        if not newly.any():
                            break
                        fixed |= newly
                    out[leg] = d
        if self._ik_max_step is not None:
            big = np.abs(out).max(axis=1)
            over = big > self._ik_max_step
            if over.any():
                out = out.copy() if out is dq else out
                out[over] *= (self._ik_max_step / big[over])[:, None]
        return out

    def nominal_feet_base(self) -> np.ndarray:
        """(4, 3) nominal footholds in the base frame (stance x, y at -body_height)."""
        f = np.zeros((4, 3))
        f[:, :2] = self.cfg.stance
        f[:, 2] = -self.cfg.body_height
        return f

    def nominal_q(self) -> np.ndarray:
        """Joint angles of the nominal stance (knees bent the robot's way)."""
        q0 = np.zeros(12)
        for leg in range(4):
            q0[3 * leg + 1] = -0.6 * self.cfg.knee_sign[leg]
            q0[3 * leg + 2] = 1.2 * self.cfg.knee_sign[leg]
        q, err = self.ik(self.nominal_feet_base(), np.clip(q0, self.q_min, self.q_max), iters=50)
        if err > 1e-3:
            raise ValueError(f"{self.cfg.name}: nominal stance unreachable (IK error {err:.3f} m)")
        return q
