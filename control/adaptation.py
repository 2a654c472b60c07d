"""Force-based foothold adaptation (the paper's section IV.B), at 250 Hz.

The swing foot's force comes from its load cell (or from joint torques through the leg
Jacobian, for robots that sense torque). Two events edit the running plan:

- **early contact**: the foot meets ground during the second half of its swing, above its
  target. The swing stops there; the sensed foothold replaces the planned one in the following
  states, and the following CoG positions, orientations and swing trajectories are re-planned
  (through the planner's ``replan_from`` when one is given, else the foothold alone changes).
- **late contact**: no force when the swing has ended. The target is lowered by ``probe_step``
  (2 cm) and the swing is prolonged, repeatedly, until the foot feels ground or ``probe_max``
  is reached. The sensed foothold then goes through the same re-plan.

- **trip**: the foot meets something during the swing while it lags its reference (it hit an
  unperceived object's side): the swing's apex is raised over the contact (``trip_lift``) and
  the swing goes on; after ``trip_max`` raises a contact is an early contact again.

Every event is counted for the run report (``events``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .swing import minjerk


@dataclass
class AdaptationParams:
    force_on: float = 0.08  # contact when the foot force exceeds this fraction of the weight
    early_phase: float = 0.55  # contacts before this swing phase are ignored (lift-off)
    early_margin: float = 0.01  # early only when the foot is this much above its target [m]
    probe_step: float = 0.02  # lower the target by this much per probe [m]
    probe_time: float = 0.10  # prolong the swing by this much per probe [s]
    force_touch: float = 0.03  # at the end of a swing this fraction of the weight is ground
    late_margin: float = 0.01  # a late contact: ground found this much below the plan [m]
    probe_max: float = 0.16  # give up lowering beyond this [m]
    probe_block: float = 0.06  # a foot this far above the next probe's target has stopped following [m]
    # trip (stumble reflex): the swing foot meets something while it lags its reference -- it hit
    # an unperceived object's side on the way. The swing is raised over it instead of standing
    # on the face (which slides the foot down and tips the robot).
    trip_phase: float = 0.15  # contacts from this swing phase on can be trips
    trip_lag: float = 0.03  # the foot this far (horizontally) behind its reference [m]
    trip_lift: float = 0.12  # the new apex: this far above the foot where it hit [m]
    trip_clearance_max: float = 0.30  # apex above the higher end point, at most [m]
    trip_max: int = 2  # raises per swing; a further contact is an early contact
    trip_cooldown: float = 0.12  # after a raise the contact is ignored this long while the foot lifts [s]


class FootholdAdaptation:
    def __init__(self, traj, model, weight_n: float, replan=None, params: AdaptationParams | None = None):
        self.traj = traj
        self.model = model
        self.p = params or AdaptationParams()
        self.threshold = self.p.force_on * weight_n
        self.touch_threshold = self.p.force_touch * weight_n
        self._planned_z = 0.0
        # callable(plan, index, leg, foot_xyz) -> Plan (inline, lock-step), or an asynchronous
        # planner (``asynchronous`` true: submit(tag, plan, index, leg, foot) now, poll() -> (tag,
        # ok, plan) later; footfall.planner_process) whose answer is applied when it comes
        self.replan = replan
        self._async = bool(getattr(replan, "asynchronous", False))
        self.events = {"early_contacts": 0, "late_contacts": 0, "replans": 0, "probes": 0, "trips": 0,
                       "probes_blocked": 0}
        if self._async:
            self.events["replans_stale"] = 0  # answers that came after the plan changed again
        self._version = 0  # plan edits so far: an answer to an older plan is not applied
        self._trip_k = -1
        self._trips_this_swing = 0
        self._cool = 0  # ticks left of a trip's cool-down
        self.log: list[dict] = []
        self._probe_depth = 0.0
        self._probing_k = -1

    def foot_forces(self, frame) -> np.ndarray:
        lc = frame.load_cells
        if lc.kind == "foot_force":
            return lc.values
        # joint torques -> foot force through the leg Jacobian: f = -J^-T tau (legs' own weight ignored)
        J = self.model.foot_jacobians
        tau = frame.joints.tau
        f = np.zeros(4)
        for i in range(4):
            try:
                f[i] = np.linalg.norm(np.linalg.solve(J[i].T, -tau[3 * i:3 * i + 3]))
            except np.linalg.LinAlgError:
                f[i] = 0.0
        return f

    def update(self, frame, feet_world: np.ndarray, stamp_ns: int) -> None:
        if self._async:
            self._take_answer(stamp_ns)
        tr = self.traj
        if tr.plan is None or tr.ref.done:
            return
        s1 = tr.current
        leg = s1.swing_leg
        if leg is None:
            return
        phase = tr.seg_t / s1.duration if s1.duration > 0 else 1.0
        force = self.foot_forces(frame)[leg]
        target = s1.stance[leg]
        foot = feet_world[leg]
        # the trajectory generator leaves this swing at its next update: decide now
        last = tr.seg_t + tr.dt >= s1.duration + tr.extra_time - 1e-9
        if tr.extra_time > 0.0 or last:
            # at the end of the swing, or probing below it: a lighter touch counts as ground
            if force > self.touch_threshold:
                if self._probing_k == tr.k:
                    self._accept(leg, foot, stamp_ns, "late")
                return
            if not last:
                return
            if self._probing_k != tr.k:
                self._probing_k = tr.k
                self._probe_depth = 0.0
                self._planned_z = float(target[2]) + 0.0
            blocked = foot[2] - (target[2] - self.p.probe_step) > self.p.probe_block
            if blocked and self._probe_depth > 0.0:
                # the foot did not follow the last probe down (it rests on an edge with its
                # shank, or the leg is stretched): lowering the target further only pushes the
                # body up and over; stand where the leg is
                self.log.append({"t_ns": stamp_ns, "kind": "probe_blocked", "leg": leg, "state": tr.k,
                                 "height_error_m": float(foot[2] - target[2])})
                self.events["probes_blocked"] += 1
                self._probing_k = -1
                self._set_foothold(leg, np.array([target[0], target[1], float(foot[2])]), from_k=tr.k)
                return
            if self._probe_depth + self.p.probe_step <= self.p.probe_max + 1e-9:
                self._probe_depth += self.p.probe_step
                self.events["probes"] += 1
                self._set_foothold(leg, target - np.array([0.0, 0.0, self.p.probe_step]), from_k=tr.k)
                tr.prolong(self.p.probe_time)
            else:  # nothing within probe_max: stand on what the leg found and go on
                self.log.append({"t_ns": stamp_ns, "kind": "late_unresolved", "leg": leg, "state": tr.k})
                self._probing_k = -1
            return
        if self._cool > 0:  # the foot is lifting off what it hit: not a foothold
            self._cool -= 1
            return
        if force > self.threshold and phase >= self.p.trip_phase and self._trip(leg, foot, s1, stamp_ns):
            return
        if force > self.threshold and phase >= self.p.early_phase and foot[2] > target[2] + self.p.early_margin:
            self.events["early_contacts"] += 1
            self.log.append({"t_ns": stamp_ns, "kind": "early", "leg": leg, "state": tr.k,
                             "height_error_m": float(foot[2] - target[2])})
            self._accept(leg, foot, stamp_ns, "early")

    def _trip(self, leg: int, foot: np.ndarray, s1, stamp_ns: int) -> bool:
        """Raise the swing over what the foot hit when it lags its reference; True if raised."""
        tr = self.traj
        if self._trip_k != tr.k:
            self._trip_k, self._trips_this_swing = tr.k, 0
        if self._trips_this_swing >= self.p.trip_max:
            return False
        ref = tr.ref.feet[leg]
        lag = float(np.hypot(ref[0] - foot[0], ref[1] - foot[1]))
        if lag < self.p.trip_lag:
            return False
        s0 = tr.plan.states[tr.k - 1]
        top = max(float(s0.stance[leg][2]), float(s1.stance[leg][2]))
        clearance = min(max(s1.clearance, float(foot[2]) + self.p.trip_lift - top), self.p.trip_clearance_max)
        if clearance <= s1.clearance + 1e-3:
            return False
        s1.clearance = clearance
        # retract: wind the swing back to where its horizontal progress is the foot's, so that it
        # lifts where it is (still rising, to the new apex) before it moves on over the object
        p0, p1 = s0.stance[leg], s1.stance[leg]
        d = p1[:2] - p0[:2]
        dd = float(d @ d)
        if dd > 1e-8 and tr.extra_time <= 0.0:
            f = min(max(float((foot[:2] - p0[:2]) @ d) / dd, 0.0), 1.0)
            lo, hi = 0.0, 1.0  # minjerk(h) = f by bisection
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if minjerk(mid) < f else (lo, mid)
            s_new = min(0.2 + 0.6 * lo, tr.seg_t / s1.duration if s1.duration > 0 else 1.0)
            tr.seg_t = s_new * s1.duration
        self._cool = int(round(self.p.trip_cooldown / tr.dt))
        self._trips_this_swing += 1
        self.events["trips"] += 1
        self.log.append({"t_ns": stamp_ns, "kind": "trip", "leg": leg, "state": tr.k,
                         "lag_m": lag, "clearance_m": clearance})
        return True

    # ------------------------------------------------------------------ plan edits
    def _take_answer(self, stamp_ns: int) -> None:
        got = self.replan.poll()
        if got is None:
            return
        (version, k, leg), ok, new = got
        if not ok:
            self.log.append({"t_ns": stamp_ns, "kind": "replan_failed", "leg": leg, "error": new})
        elif version != self._version:
            self.events["replans_stale"] += 1
        else:  # the states not yet started take the new poses
            tr = self.traj
            first = max(k, tr.k) + 1
            tr.plan.states[first:] = new.states[first:]
            self._version += 1
            self.events["replans"] += 1

    def _set_foothold(self, leg: int, foot: np.ndarray, from_k: int) -> None:
        self._version += 1
        states = self.traj.plan.states
        for j in range(from_k, len(states)):
            if j > from_k and states[j].swing_leg == leg:
                break
            states[j].stance = states[j].stance.copy()
            states[j].stance[leg] = foot

    def _accept(self, leg: int, foot: np.ndarray, stamp_ns: int, kind: str) -> None:
        tr = self.traj
        k = tr.k
        foot = np.array(foot, dtype=float)
        self._probing_k = -1
        self._probe_depth = 0.0
        if kind == "late":
            if self._planned_z - foot[2] < self.p.late_margin:
                # the ground was where the plan had it (the foot just had not pressed yet)
                self._set_foothold(leg, foot, from_k=k)
                tr.finish_segment()
                return
            self.events["late_contacts"] += 1
            self.log.append({"t_ns": stamp_ns, "kind": "late", "leg": leg, "state": k,
                             "height_error_m": float(foot[2] - self._planned_z)})
        if self._async:  # the foothold now, the poses when the planner answers
            self._set_foothold(leg, foot, from_k=k)
            self.replan.submit((self._version, k, leg), tr.plan, k, leg, foot)
        elif self.replan is not None:
            try:
                new = self.replan(tr.plan, k, leg, foot)
                tr.plan.states[k + 1:] = new.states[k + 1:]
                self._set_foothold(leg, foot, from_k=k)
                self.events["replans"] += 1
            except Exception as e:  # a failed local re-plan keeps the old poses: say so in the log
                self.log.append({"t_ns": stamp_ns, "kind": "replan_failed", "leg": leg, "error": str(e)})
                self._set_foothold(leg, foot, from_k=k)
        else:
            self._set_foothold(leg, foot, from_k=k)
        tr.finish_segment()
