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

    def set_plan(self, plan: Plan, q_now: np.ndarray) -> None:
        self.plan = plan
        self.k = 1
        self.seg_t = 0.0
        self.extra_time = 0.0
        self._q_prev = np.array(q_now, dtype=float)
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
