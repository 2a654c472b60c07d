"""One controller session: estimator + controller + foothold adaptation over a given plan.

The runner (live, on any backend) and the replay (from a log) build their sessions here, so a
replay runs exactly the code the run did. A session is deterministic given the plan, the
estimator's start state and the sensor frames.
"""
from __future__ import annotations

import numpy as np

from footfall.hal.log.records import plan_from_dict, plan_to_dict, state_from_dict, state_to_dict
from footfall.hal.types import GRAVITY, Plan, RobotState


def paper_replanner(cfg):
    """The paper planner's re-plan after a contact event (``replan(plan, index, leg, foot)``):
    the live run's and the replay's, the same function."""
    from footfall.planning.planner import replan_from

    def replan(p, index, leg, foot):
        return replan_from(p, index, leg, foot, cfg)
    return replan


class EkfEstimator:
    """``--state ekf``: IMU + leg-odometry error-state EKF with contact detection."""

    name = "ekf"

    def __init__(self, model, first_truth: RobotState):
        from footfall.estimation.contact import ContactDetector, ContactParams
        from footfall.estimation.ekf import Ekf, EkfParams

        # tuned from the robot's description ([sensors], [estimation]), on hardware as in simulation
        self.ekf = Ekf(model, EkfParams.from_robot(model.cfg))
        self.ekf.reset(first_truth)
        self.contacts = ContactDetector(model, ContactParams.for_robot(model.cfg))
        self.state = RobotState()

    def reset(self, state: RobotState) -> None:
        """Start again from ``state`` (the first frame after the motors are enabled)."""
        self.ekf.reset(state)

    @property
    def fault(self) -> str | None:
        """The filter's divergence, once it has diverged (the scheduler latches it)."""
        return self.ekf.fault

    def update(self, frame):
        c = self.contacts.update(frame, orientation=self.ekf.quat)
        return self.ekf.update(frame, c, out=self.state)


class GroundTruthEstimator:
    """``--state ground-truth``: the simulator's truth as the RobotState (joints from the HAL frame)."""

    name = "ground-truth"

    def __init__(self, sim_or_truth):
        self.truth = getattr(sim_or_truth, "ground_truth", sim_or_truth)

    def update(self, frame):
        s = self.truth(feet=False)
        s.q, s.dq = frame.joints.q, frame.joints.dq
        return s


class Session:
    def __init__(self, model, vmc: str, plan: Plan, estimator, replan=None):
        from footfall.control.adaptation import FootholdAdaptation
        from footfall.control.controller import Controller

        self.model = model
        self.controller = Controller(model, vmc=vmc)
        self.controller.traj.set_plan(plan, model.nominal_q())
        self.estimator = estimator
        self.adaptation = FootholdAdaptation(self.controller.traj, model, model.mass * GRAVITY, replan=replan)
        self.recorder = None
        self.scheduler = None  # set by whoever runs the session: its tick stats go to /timing
        self._tau_total = np.zeros(12)
        self._events_seen = 0

    def on_traj_tick(self, t_ns, frame, state) -> None:
        """250 Hz, after the reference update: foothold adaptation (edits the running plan)."""
        self.adaptation.update(frame, self.model.feet, t_ns)
        if self.recorder is not None:
            log = self.adaptation.log
            while self._events_seen < len(log):
                ev = dict(log[self._events_seen])
                self.recorder.log_event(ev.pop("kind"), ev.pop("t_ns"), **ev)
                self._events_seen += 1

    def on_tick(self, t_ns, frame, state, cmd) -> None:
        """1 kHz, after the write: hand the tick to the recorder (a copy into its ring, no encoding)."""
        rec = self.recorder
        if rec is None:
            return
        ctl = self.controller
        np.add(ctl.tau_ff, ctl.tau_fb, out=self._tau_total)
        st = self.scheduler.stats if self.scheduler is not None else None
        tick_us = float(st.us[st.n - 1]) if st is not None and st.n else None
        rec.log_tick(frame, cmd, ctl.tau_fb, self._tau_total, {"estimate": state}, ctl.ref,
                     stamp_ns=frame.stamp_ns, tick_us=tick_us)


# the session_start event's encodings of the plan and the start state (the log format's, in hal.log)
__all__ = ["EkfEstimator", "GroundTruthEstimator", "Session", "plan_from_dict", "plan_to_dict",
           "state_from_dict", "state_to_dict"]
