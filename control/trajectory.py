"""The 250 Hz trajectory generator: interpolate the plan's states, swing the legs, solve IK.

Between two states the body pose is a minimum-jerk blend; the swing leg (if any) follows
:func:`control.swing.swing_point`; the other feet stay where the stance puts them. The
Cartesian reference is mapped to desired joint angles by pinocchio IK at the desired body
pose, and ``dq_des`` is the joint velocity to the next sample, so the 1 kHz loop can
interpolate between 250 Hz updates.

The plan may be edited while it runs (foothold adaptation): :meth:`hold_swing` stops the
current segment's clock, :meth:`finish_swing_at` ends the swing where the foot is, and
:meth:`replace_future` swaps the states after the current one.
"""
from __future__ import annotations

import numpy as np

from footfall.hal.spatial import rpy_to_matrix
from footfall.hal.types import Plan, Reference

from .swing import minjerk, minjerk_d, swing_point


class TrajectoryGenerator:
    def __init__(self, model, com_offset: np.ndarray, rate_hz: float = 250.0):
        self.model = model
        self.com_offset = np.asarray(com_offset, dtype=float)  # CoG in the base frame
        self.dt = 1.0 / rate_hz
        self.plan: Plan | None = None
        self.k = 1
        self.seg_t = 0.0  # time spent in the current segment [s]
        self.ref = Reference()
        self._q_prev: np.ndarray | None = None
        self.ik_error_max = 0.0
        self._side = np.array([1.0, -1.0, 1.0, -1.0])
        self.held = False
        self._fresh = True
        self.extra_time = 0.0  # time added to the current segment (late contact)
        self.ik_trust_step = 5e-3  # see RobotModel.ik
        # the sample's arithmetic and IK compiled (control.traj_kernel) where the legs are
        # chains of three revolute joints (HyQ, Pegasus); RobotModel.ik and numpy otherwise
        geo = None
        if getattr(model, "model", None) is not None:
            from footfall.robots.chains import chain_geometry
            geo = chain_geometry(model.model, model.foot_ids, model.iq)
        self._geo = geo
        if geo is not None:
            from . import traj_kernel
            self._tk = traj_kernel
            max_step = getattr(model, "_ik_max_step", None)
            # RobotModel.ik's defaults: 8 iterations, 1e-4 m, damping 1e-4
            self._ik_prm = np.array([8.0, 1e-4, 1e-4, self.ik_trust_step,
                                     -1.0 if max_step is None else float(max_step),
                                     float(bool(getattr(model, "_ik_active_set", False)))])
            self._q_lo = np.array(model.q_min, dtype=float)
            self._q_hi = np.array(model.q_max, dtype=float)
            self._seg = np.zeros(traj_kernel.N_SEG)
            self._wk = np.zeros(traj_kernel.WK_SIZE)
            self._qbuf = np.zeros(12)  # the last IK solution (the kernel's warm start)
            self._warm_up()

    def _warm_up(self) -> None:
        """One kernel call on the generator's own buffers (compiles or loads it), nothing kept."""
        r = Reference()
        self._seg[24:36] = self.model.nominal_feet_base().ravel() if hasattr(self.model, "nominal_feet_base") else 0.0
        q = np.zeros(12)
        self._tk.reference(self._seg, 0.5, 1.0, 0, 0.1, 0.0, 1.0, True, self.com_offset, self._geo,
                           self._ik_prm, self._q_lo, self._q_hi, q, True, self.dt, r.base_rpy,
                           r.base_angular_velocity, r.base_velocity, r.base_position, r.feet,
                           r.feet_velocity, r.stance, r.q_des, r.dq_des, self._wk)
        self._seg[:] = 0.0

    def set_plan(self, plan: Plan, q_now: np.ndarray) -> None:
        self.plan = plan
        self.k = 1
        self.seg_t = 0.0
        self.extra_time = 0.0
        self._q_prev = np.array(q_now, dtype=float)
        if self._geo is not None:
            self._qbuf[:] = self._q_prev
        self._fresh = True  # no joint velocity from the first sample (q_now is not an IK solution)
        self.ref.done = len(plan.states) < 2

    # ---------------------------------------------------------------- plan edits
    def replace_future(self, states: list) -> None:
        """Replace every state after the current target state."""
        self.plan.states[self.k + 1:] = states

    def prolong(self, seconds: float) -> None:
        self.extra_time += seconds

    def finish_segment(self) -> None:
        """End the current segment now (the next update starts the following state)."""
        self.held = False
        self.seg_t = self.current.duration + self.extra_time

    @property
    def current(self):
        return self.plan.states[self.k]

    @property
    def previous(self):
        return self.plan.states[self.k - 1]

    def phase(self) -> float:
        d = self.current.duration
        return 1.0 if d <= 0 else min(1.0, self.seg_t / d)

    # ---------------------------------------------------------------- 250 Hz
    def update(self, stamp_ns: int) -> Reference:
        ref = self.ref
        ref.stamp_ns = stamp_ns
        plan = self.plan
        if plan is None:
            return ref
        n = len(plan.states)
        if not self.held:
            self.seg_t += self.dt
        while self.k < n - 1 and self.seg_t >= plan.states[self.k].duration + self.extra_time:
            self.seg_t -= plan.states[self.k].duration + self.extra_time
            self.extra_time = 0.0
            self.k += 1
        s0, s1 = plan.states[self.k - 1], plan.states[self.k]
        d = s1.duration
        s = 1.0 if d <= 0 else min(1.0, self.seg_t / d)
        ref.done = self.k >= n - 1 and s >= 1.0
        if self._geo is not None:
            return self._update_compiled(ref, s0, s1, s, d)
        b = minjerk(s)
        db = minjerk_d(s) / d if d > 0 and s < 1.0 else 0.0
        cog = s0.body.position + (s1.body.position - s0.body.position) * b
        rpy = s0.body.rpy + (s1.body.rpy - s0.body.rpy) * b
        ref.base_rpy[:] = rpy
        ref.base_angular_velocity[:] = (s1.body.rpy - s0.body.rpy) * db  # small-angle rates
        ref.base_velocity[:] = (s1.body.position - s0.body.position) * db
        R = rpy_to_matrix(rpy)
        ref.base_position[:] = cog  # the VMC regulates the CoG
        base = cog - R @ self.com_offset
        ref.feet[:] = s1.stance
        ref.feet_velocity[:] = 0.0
        ref.stance[:] = True
        ref.swing_leg = -1
        ref.swing_phase = 0.0
        leg = s1.swing_leg
        if leg is not None:
            ds = 1.0 / d if d > 0 else 0.0
            pos, vel = swing_point(s0.stance[leg], s1.stance[leg], s, s1.clearance, s1.outward, self._side[leg])
            ref.feet[leg] = pos
            ref.feet_velocity[leg] = vel * ds if s < 1.0 else 0.0
            if s < 1.0 or self.extra_time > 0:
                ref.stance[leg] = False
                ref.swing_leg = leg
                ref.swing_phase = s
        ref.state_index = self.k
        feet_base = (ref.feet - base) @ R
        q, err = self.model.ik(feet_base, self._q_prev, trust_step=self.ik_trust_step)
        if err == err:  # measured (not a trusted single step)
            self.ik_error_max = max(self.ik_error_max, err)
        if self._fresh:
            ref.dq_des[:] = 0.0
            self._fresh = False
        else:
            ref.dq_des[:] = (q - self._q_prev) / self.dt
        ref.q_des[:] = q
        self._q_prev = q
        return ref

    def _update_compiled(self, ref: Reference, s0, s1, s: float, d: float) -> Reference:
        """update()'s sample by control.traj_kernel.reference: the same arithmetic as below."""
        seg = self._seg
        np.concatenate((s0.body.position, s1.body.position, s0.body.rpy, s1.body.rpy,
                        s0.stance.reshape(-1), s1.stance.reshape(-1)), out=seg)
        leg = s1.swing_leg
        swinging = leg is not None and (s < 1.0 or self.extra_time > 0)
        self._ik_prm[3] = self.ik_trust_step
        err = self._tk.reference(seg, s, float(d), -1 if leg is None else int(leg), float(s1.clearance),
                                 float(s1.outward),
                                 self._side[leg] if leg is not None else 1.0, swinging, self.com_offset,
                                 self._geo, self._ik_prm, self._q_lo, self._q_hi, self._qbuf, self._fresh,
                                 self.dt, ref.base_rpy, ref.base_angular_velocity, ref.base_velocity,
                                 ref.base_position, ref.feet, ref.feet_velocity, ref.stance, ref.q_des,
                                 ref.dq_des, self._wk)
        self._fresh = False
        if err == err:  # measured (not a trusted single step)
            self.ik_error_max = max(self.ik_error_max, err)
        ref.swing_leg = leg if swinging else -1
        ref.swing_phase = s if swinging else 0.0
        ref.state_index = self.k
        self._q_prev = ref.q_des
        return ref
