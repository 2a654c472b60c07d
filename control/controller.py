"""The locomotion controller: 250 Hz reference update and the 1 kHz VMC + joint PD tick.

``update_reference()`` runs the trajectory generator (250 Hz). ``tick()`` (1 kHz) turns the
robot state and the reference into one :class:`JointCommand`:

- VMC feed-forward for stance legs (``tau_ff = -J^T f``, :mod:`control.vmc`), plus the leg's own
  gravity for swing legs;
- low-gain joint PD on every joint toward the IK solution (swing legs by PD alone), sent as the
  hybrid command ``q_des, dq_des, kp, kd, tau_ff`` the drive applies: ``tau = tau_ff + tau_fb``,
  clamped by the HAL. ``tau_fb`` is also computed here for the record (the paper's Fig. 7).

The tick's arithmetic after the forward kinematics is compiled (:mod:`control.vmc_kernel`:
the wrench, the force split, the friction clamp of the least-squares split, the command); its
kernels are compiled (or loaded from numba's cache) when the controller is built. All arrays
are preallocated; a tick allocates only pinocchio's and, with a swing leg, the gravity torques.
"""
from __future__ import annotations

import numpy as np

from footfall.hal.spatial import rpy_to_matrix
from footfall.hal.types import GRAVITY, JointCommand, RobotState

from . import vmc_kernel as K
from .trajectory import TrajectoryGenerator
from .vmc import VmcGains, make_distributor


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
        self.distributor = make_distributor(vmc, cfg.friction * 0.8, fz_max or 1.5 * self.mass * GRAVITY, cfg.tau_max)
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
        self._r = np.zeros((4, 3))
        self._mu = cfg.friction * 0.8
        self._clamp_mu = float(self._mu) if vmc == "lstsq" else -1.0  # the lstsq split is clamped after
        g = self.gains
        self._gains = np.concatenate([g.kp_lin, g.kd_lin, g.kp_ang, g.kd_ang]).astype(float)
        self._forces12 = self.forces.reshape(12)  # a view: the kernel writes self.forces
        self._zero12 = np.zeros(12)
        self._all_stance = True
        self._gain_key = None
        # the state's vectors are copied into one buffer of the controller's own, so the kernels
        # always see the same array types (C-ordered, writeable float64) whatever the estimator
        # hands over: nothing is compiled for a new type after the warm-up
        self._st = np.zeros(37)
        st = self._st
        self._pos, self._quat, self._v, self._w = st[0:3], st[3:7], st[7:10], st[10:13]
        self._q, self._dq = st[13:25], st[25:37]
        self._quat[3] = 1.0
        self._warm_up()

    def _warm_up(self) -> None:
        """One call of each kernel on the controller's own buffers (compiles or loads them)."""
        ref, cmd = self.traj.ref, JointCommand()
        J = np.zeros((4, 3, 3))
        K.wrench(self._pos, self._quat, self._v, self._w, self._r, self.com_offset, self.mass, self._gains,
                 ref.base_position, ref.base_velocity, self._R_des, ref.base_angular_velocity, np.zeros(6),
                 np.zeros((4, 3)))
        K.command(np.zeros(12), J, ref.stance, self._zero12, self._clamp_mu, ref.q_des, ref.dq_des, 0.0,
                  self._q, self._dq, cmd.kp, cmd.kd, np.zeros(12), np.zeros(12), cmd.q_des, cmd.dq_des,
                  cmd.tau_ff, np.zeros(12))

    # ------------------------------------------------------------------ 250 Hz
    def update_reference(self, stamp_ns: int) -> None:
        self.traj.update(stamp_ns)
        ref = self.traj.ref
        self._R_des = rpy_to_matrix(ref.base_rpy)
        self._ref_t_ns = stamp_ns
        stance = ref.stance
        key = stance.tobytes()
        if key != self._gain_key:  # the gains follow the stance flags: set them when those change
            self._gain_key = key
            for i in range(4):
                sl = slice(3 * i, 3 * i + 3)
                self.cmd.kp[sl] = self._stance_kp[sl] if stance[i] else self._swing_kp[sl]
                self.cmd.kd[sl] = self._stance_kd[sl] if stance[i] else self._swing_kd[sl]
            self._all_stance = bool(stance.all())

    @property
    def ref(self):
        return self.traj.ref

    # ------------------------------------------------------------------ 1 kHz
    def tick(self, state: RobotState, stamp_ns: int) -> JointCommand:
        """One 1 kHz command. Forward kinematics once (``model.update``, pinocchio), the wrench
        and the command compiled (``vmc_kernel.wrench`` / ``command``: the same arithmetic as
        ``vmc.virtual_wrench``, ``_friction_clamp`` and ``vmc.feedforward_torques``, to rounding)."""
        m = self.model
        ref = self.traj.ref
        np.concatenate((state.position, state.orientation, state.linear_velocity, state.angular_velocity,
                        state.q, state.dq), out=self._st)
        m.update(self._pos, self._quat, self._q)
        K.wrench(self._pos, self._quat, self._v, self._w, m.feet, self.com_offset, self.mass, self._gains,
                 ref.base_position, ref.base_velocity, self._R_des, ref.base_angular_velocity, self._W, self._r)
        J = m.foot_jacobians
        stance = ref.stance
        f = self.distributor.solve(self._W, self._r, stance, J)
        g = self._zero12 if self._all_stance else m.gravity_torques()
        cmd = self.cmd
        K.command(f.reshape(12), J, stance, g, self._clamp_mu, ref.q_des, ref.dq_des,
                  (stamp_ns - self._ref_t_ns) * 1e-9, self._q, self._dq, cmd.kp, cmd.kd,
                  self._forces12, self.tau_ff, cmd.q_des, cmd.dq_des, cmd.tau_ff, self.tau_fb)
        cmd.stamp_ns = stamp_ns
        return cmd
