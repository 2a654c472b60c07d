"""Kinematics and gravity of a robot description, through pinocchio (free-flyer base).

Everything is in the stack's canonical joint order (LF, RF, LH, RH x HAA, HFE, KFE); the
mapping to pinocchio's own order is done once here.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from . import RobotConfig

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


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
        self.q_min = m.lowerPositionLimit[self.iq].copy()
        self.q_max = m.upperPositionLimit[self.iq].copy()
        self.dq_max = m.velocityLimit[self.iv].copy()
        self.mass = float(pin.computeTotalMass(m))
        cfg.q_min, cfg.q_max, cfg.dq_max, cfg.mass = self.q_min, self.q_max, self.dq_max, self.mass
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
           damping: float = 1e-4) -> tuple[np.ndarray, float]:
        """Joint angles putting each foot at ``feet_base`` (4, 3, base frame).

        Damped Newton per leg, warm-started from ``q_init``, clipped to the joint limits.
        Returns (q, worst foot error in m).
        """
        m, d, qf = self.model, self._ik_data, self._q_ik
        qf[self.iq] = q_init
        err_max = np.inf
        for _ in range(iters):
            pin.computeJointJacobians(m, d, qf)
            pin.updateFramePlacements(m, d)
            err_max = 0.0
            for leg, fid in enumerate(self.foot_ids):
                e = feet_base[leg] - d.oMf[fid].translation
                en = float(e @ e)
                err_max = max(err_max, en)
                if en < tol * tol:
                    continue
                sl = slice(3 * leg, 3 * leg + 3)
                J = pin.getFrameJacobian(m, d, fid, _LWA)[:3, self._vs[leg]]
                dq = J.T @ np.linalg.solve(J @ J.T + damping * self._eye3, e)
                idx = self._qs[leg]
                qf[idx] = np.clip(qf[idx] + dq, self.q_min[sl], self.q_max[sl])
            err_max = err_max ** 0.5
            if err_max < tol:
                break
        else:
            pin.framesForwardKinematics(m, d, qf)
            err_max = max(float(np.linalg.norm(feet_base[leg] - d.oMf[fid].translation))
                          for leg, fid in enumerate(self.foot_ids))
        return qf[self.iq].copy(), err_max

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
