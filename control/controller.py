"""The locomotion controller: 250 Hz reference update and the 1 kHz VMC + joint PD tick.

``update_reference()`` runs the trajectory generator (250 Hz). ``tick()`` (1 kHz) turns the
robot state and the reference into one :class:`JointCommand`:

- VMC feed-forward for stance legs (``tau_ff = -J^T f``, :mod:`control.vmc`), plus the leg's own
  gravity for swing legs;
- low-gain joint PD on every joint toward the IK solution (swing legs by PD alone), sent as the
  hybrid command ``q_des, dq_des, kp, kd, tau_ff`` the drive applies: ``tau = tau_ff + tau_fb``,
  clamped by the HAL. ``tau_fb`` is also computed here for the record (the paper's Fig. 7).

All arrays are preallocated; a tick allocates only what numpy's small solves do.
"""
from __future__ import annotations

import math

import numpy as np

from footfall.hal.spatial import quat_to_matrix, rpy_to_matrix
from footfall.hal.types import JointCommand, RobotState

from .trajectory import TrajectoryGenerator
from .vmc import VmcGains, feedforward_torques, make_distributor, virtual_wrench


def _friction_clamp(f: np.ndarray, mu: float) -> None:
    """In place: no foot pulls on the ground (f_z >= 0) and none asks more tangential force than
    friction gives (|f_xy| <= mu f_z). The least-norm split has neither bound; a lightly loaded
    stance foot would otherwise slide, or its leg lift off under the feed-forward torque.
    Plain floats: for four 3-vectors numpy's per-call overhead would cost ten times more."""
    rows = f.tolist()
    changed = False
    for i, (fx, fy, fz) in enumerate(rows):
        if fz < 0.0:
            fz, changed = 0.0, True
        t = math.hypot(fx, fy)
        lim = mu * fz
        if t > lim:
            k = lim / t if t > 1e-9 else 0.0
            fx, fy, changed = fx * k, fy * k, True
        rows[i] = (fx, fy, fz)
    if changed:
        f[:] = rows


def com_offset(model) -> np.ndarray:
    """The CoG in the base frame at the nominal stance (the VMC and the plans regulate the CoG)."""
    model.update(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), model.nominal_q())
    return model.com()


class Controller:
    def __init__(self, model, vmc: str = "lstsq", gains: VmcGains | None = None, fz_max: float | None = None):
        self.model = model
        cfg = model.cfg
        self.cfg = cfg
        self.mass = model.mass
        self.com_offset = com_offset(model)
        self.gains = gains or VmcGains()
        self.vmc_mode = vmc
        self.distributor = make_distributor(vmc, cfg.friction * 0.8, fz_max or 1.5 * self.mass * 9.81, cfg.tau_max)
        self.traj = TrajectoryGenerator(model, self.com_offset)
        self.cmd = JointCommand()
        self.tau_fb = np.zeros(12)
        self.tau_ff = np.zeros(12)
        self.forces = np.zeros((4, 3))
        self._W = np.zeros(6)
        self._R_des = np.eye(3)
        self._ref_t_ns = 0
        self._stance_kp = cfg.kp
        self._stance_kd = cfg.kd
        self._swing_kp = cfg.swing_kp
        self._swing_kd = cfg.swing_kd
        self._leg_mask = np.zeros(12, dtype=bool)
        self._r = np.zeros((4, 3))
        self._mu = cfg.friction * 0.8

    # ------------------------------------------------------------------ 250 Hz
    def update_reference(self, stamp_ns: int) -> None:
        self.traj.update(stamp_ns)
        ref = self.traj.ref
        self._R_des = rpy_to_matrix(ref.base_rpy)
        self._ref_t_ns = stamp_ns
        stance = ref.stance
        for i in range(4):
            sl = slice(3 * i, 3 * i + 3)
            self.cmd.kp[sl] = self._stance_kp[sl] if stance[i] else self._swing_kp[sl]
            self.cmd.kd[sl] = self._stance_kd[sl] if stance[i] else self._swing_kd[sl]

    @property
    def ref(self):
        return self.traj.ref

    # ------------------------------------------------------------------ 1 kHz
    def tick(self, state: RobotState, stamp_ns: int) -> JointCommand:
        m = self.model
        ref = self.traj.ref
        m.update(state.position, state.orientation, state.q)
        R = quat_to_matrix(state.orientation)
        off = R @ self.com_offset
        com = state.position + off
        w = state.angular_velocity
        v_com = state.linear_velocity + (w[1] * off[2] - w[2] * off[1], w[2] * off[0] - w[0] * off[2],
                                         w[0] * off[1] - w[1] * off[0])
        W = virtual_wrench(self.mass, self.gains, ref.base_position, ref.base_velocity, self._R_des,
                           ref.base_angular_velocity, com, v_com, R, state.angular_velocity, self._W)
        np.subtract(m.feet, com, out=self._r)
        J = m.foot_jacobians
        f = self.distributor.solve(W, self._r, ref.stance, J)
        if self.vmc_mode == "lstsq":
            _friction_clamp(f, self._mu)
        self.forces[:] = f
        feedforward_torques(f, J, ref.stance, self.tau_ff)
        if not ref.stance.all():
            g = m.gravity_torques()
            for i in range(4):
                if not ref.stance[i]:
                    self.tau_ff[3 * i:3 * i + 3] = g[3 * i:3 * i + 3]
        cmd = self.cmd
        dt = (stamp_ns - self._ref_t_ns) * 1e-9
        np.multiply(ref.dq_des, dt, out=cmd.q_des)
        cmd.q_des += ref.q_des
        cmd.dq_des[:] = ref.dq_des
        cmd.tau_ff[:] = self.tau_ff
        cmd.stamp_ns = stamp_ns
        # the feedback part the drive will add, for the record
        np.subtract(cmd.q_des, state.q, out=self.tau_fb)
        self.tau_fb *= cmd.kp
        self.tau_fb += cmd.kd * (cmd.dq_des - state.dq)
        return cmd
