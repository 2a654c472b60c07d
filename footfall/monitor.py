"""What watches a walk at 250 Hz (the scheduler's ``on_monitor``): falls, heights and tilt, stairs
climbed, gait cycles for the energy meter, the estimator's error, the truth in the log."""
from __future__ import annotations

import math

import numpy as np

from footfall.estimation.energy import motor_current
from footfall.hal.spatial import quat_to_matrix, quat_to_rpy
from footfall.hal.types import RH

FALL_ANGLE = 0.5  # [rad] roll or pitch beyond this is a fall


class WalkMonitor:
    """Called at 250 Hz with (stamp_ns, frame, state); returns True when the run should end (a
    fall, unless the HAL has latched: the run then ends on its own clock).

    Falls and heights are judged on the simulator's truth (with the EKF the truth is fetched and
    the estimator's error recorded, ``est_rec``); ``meter`` gets a gait cycle at each RH swing;
    ``rec`` logs the truth and the motors' electrical + positive mechanical power."""

    def __init__(self, backend, hal, terrain, ctl, com_offset, truth, est_rec=None, meter=None, rec=None):
        self.backend, self.hal, self.terrain, self.ctl, self.off = backend, hal, terrain, ctl, com_offset
        self.est_rec, self.meter, self.rec = est_rec, meter, rec
        self.falls, self.fall_reason, self.fall_t = 0, "", None
        self.h_min, self.rp_max = math.inf, 0.0
        self.start = self.cog_xy(truth)
        self.rise = float(terrain.meta.get("rise", 0.0)) if terrain.meta else 0.0
        self.level = self.now_level = 0  # stairs: the highest step all four feet stood on, and now
        self._n = 0
        self._cycle = -1

    def cog_xy(self, state) -> np.ndarray:
        """The centre of mass over the ground (x, y) of a body state."""
        return (state.position + quat_to_matrix(state.orientation) @ self.off)[:2]

    def prepare_log(self) -> None:
        """The recorder's layout of the truth's record, built now (before the loop's first
        deadline) from the backend's truth: not at the first monitor tick."""
        if self.rec is not None:
            self.rec.prepare_tick(states={"truth": self.backend.truth(feet=False)})

    def __call__(self, t, frame, state) -> bool:
        backend, ctl, meter, rec = self.backend, self.ctl, self.meter, self.rec
        if self.est_rec is not None:
            real = backend.truth(feet=False)
            self.est_rec.add(state, real)
            state = real  # falls and heights are judged on the truth
        if meter is not None and ctl.traj.k != self._cycle:
            self._cycle = ctl.traj.k
            if ctl.traj.current.swing_leg == RH:  # a gait cycle starts with each RH swing
                meter.mark_cycle(self.cog_xy(state))
        if rec is not None:
            rec.log_tick(states={"truth": state})  # (the fast path: a third of log_state's cost)
            if meter is not None:
                i = motor_current(frame.joints.tau, meter.motor)
                watts = meter.motor.resistance * i * i + np.maximum(frame.joints.tau * frame.joints.dq, 0.0)
                rec.log_array("/motor/power", t, watts)
        self._n += 1
        terrain = self.terrain
        if self.rise > 0.0 and self._n % 25 == 0:
            feet = backend.truth().feet
            low = min(terrain.ground_height(f[0], f[1]) for f in feet)
            self.now_level = int(math.floor(low / self.rise + 0.5))
            self.level = max(self.level, self.now_level)
        rp = quat_to_rpy(state.orientation)
        self.rp_max = max(self.rp_max, abs(rp[0]), abs(rp[1]))
        h = state.position[2] - terrain.ground_height(state.position[0], state.position[1])
        self.h_min = min(self.h_min, h)
        if not self.falls:
            if abs(rp[0]) > FALL_ANGLE or abs(rp[1]) > FALL_ANGLE:
                self.falls = 1
                self.fall_reason = f"fell: roll/pitch {max(abs(rp[0]), abs(rp[1])):.2f} rad > {FALL_ANGLE}"
            elif backend.trunk_contact():
                self.falls, self.fall_reason = 1, "fell: trunk touched the ground"
            if self.falls:
                self.fall_t = t * 1e-9
                return not self.hal.has_error  # after a latch the run ends on its own clock
        return False

    def stairs(self) -> dict:
        """The report's ``stairs`` section (empty off stairs)."""
        if self.rise <= 0.0:
            return {}
        meta = self.terrain.meta
        return {"stairs": {"steps_climbed": self.level, "steps_total": int(meta.get("steps", 0)),
                           "steps_descended": self.level - self.now_level,
                           "steps_down_total": int(meta.get("steps_down", 0)), "rise_m": self.rise}}
