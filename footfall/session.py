"""One controller session: estimator + controller + foothold adaptation over a given plan.

The runner (live, on any backend) and the replay (from a log) build their sessions here, so a
replay runs exactly the code the run did. A session is deterministic given the plan, the
estimator's start state and the sensor frames.
"""
from __future__ import annotations

import numpy as np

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
        """Start again from ``state`` (the first frame after the motors are enabled); the output
        state holds that start until the first update (the recorder's layout is built from it)."""
        self.ekf.reset(state)
        self.ekf.state(self.state)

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
    """The controller, the estimator and the foothold adaptation over ``plan``; ``replan`` is the
    re-planner after a contact event (None: no re-planning), ``recorder`` the log (None: none).

    Build one with :func:`open_session` and run it with the scheduler :meth:`scheduler` gives."""

    def __init__(self, model, vmc: str, plan: Plan, estimator, replan=None, recorder=None):
        from footfall.control.adaptation import FootholdAdaptation
        from footfall.control.controller import Controller

        self.model = model
        self.controller = Controller(model, vmc=vmc)
        self.controller.traj.set_plan(plan, model.nominal_q())
        self.estimator = estimator
        self.replan = replan
        self.adaptation = FootholdAdaptation(self.controller.traj, model, model.mass * GRAVITY, replan=replan)
        self.recorder = recorder
        self._stats = None  # the scheduler's tick figures: each tick's time goes to /timing
        self._tau_total = np.zeros(12)
        self._events_seen = 0

    def scheduler(self, hal, clock, *, on_tick=None, on_monitor=None, stop=None, progress=None,
                  watchdog_ms=None, gain_ramp_s: float = 0.0):
        """The scheduler that runs this session on ``hal`` and ``clock``: the 250 Hz foothold
        adaptation, the recorder's 1 kHz hand-off, then ``on_tick`` (the caller's, at 1 kHz),
        ``on_monitor``, ``stop`` and ``progress`` as :class:`footfall.scheduler.Scheduler` takes them."""
        from .scheduler import Scheduler

        if self.recorder is not None and on_tick is not None:
            def tick(t, frame, state, cmd, extra=on_tick, own=self.on_tick):
                extra(t, frame, state, cmd)
                own(t, frame, state, cmd)
        else:
            tick = self.on_tick if self.recorder is not None else on_tick
        sched = Scheduler(hal, self.estimator, self.controller, clock, on_tick=tick,
                          on_traj_tick=self.on_traj_tick, on_monitor=on_monitor, stop=stop, progress=progress,
                          watchdog_ms=watchdog_ms, gain_ramp_s=gain_ramp_s)
        self._sched = sched
        return sched

    def close(self) -> None:
        """End the planner's process, if the re-planner has one."""
        close = getattr(self.replan, "close", None)
        if close is not None:
            close()

    def on_traj_tick(self, t_ns, frame, state) -> None:
        """250 Hz, after the reference update: foothold adaptation (edits the running plan)."""
        self.adaptation.update(frame, self.model.feet, t_ns)
        if self.recorder is not None:
            log = self.adaptation.log
            while self._events_seen < len(log):
                ev = dict(log[self._events_seen])
                self.recorder.log_event(ev.pop("kind"), ev.pop("t_ns"), **ev)
                self._events_seen += 1

    def prepare_log(self, frame) -> None:
        """The recorder's layout of this session's ticks (``Recorder.prepare_tick``), built now
        from a frame of the backend's and the estimator's output: before the loop's first
        deadline, not in its first tick."""
        rec, state = self.recorder, getattr(self.estimator, "state", None)
        if rec is None or not isinstance(state, RobotState):
            return
        ctl = self.controller
        for tick_us in (None, 0.0):  # the first tick has no tick before it to time
            rec.prepare_tick(frame, ctl.cmd, ctl.tau_fb, self._tau_total, {"estimate": state}, ctl.ref,
                             stamp_ns=frame.stamp_ns, tick_us=tick_us)

    def on_tick(self, t_ns, frame, state, cmd) -> None:
        """1 kHz, after the write: hand the tick to the recorder (a copy into its ring, no encoding)."""
        rec = self.recorder
        if rec is None:
            return
        ctl = self.controller
        np.add(ctl.tau_ff, ctl.tau_fb, out=self._tau_total)
        st = self._sched.stats
        tick_us = float(st.us[st.n - 1]) if st is not None and st.n else None
        rec.log_tick(frame, cmd, ctl.tau_fb, self._tau_total, {"estimate": state}, ctl.ref,
                     stamp_ns=frame.stamp_ns, tick_us=tick_us)


def open_session(model, vmc: str, plan: Plan, estimator, planner: str, realtime: bool = False,
                 recorder=None) -> Session:
    """The session ``footfall run`` and ``footfall replay`` both walk with: the paper planner's
    re-planner after contact events (``planner == "paper"``; in a process of its own on the wall
    clock, where a re-plan must never run inside a tick; inline in lock-step, so that runs are
    deterministic and replays exact), none for the crawl."""
    replan = None
    if planner == "paper":
        replan = paper_replanner(model.cfg)
        if realtime:
            from .planner_process import PlannerProcess
            replan = PlannerProcess(replan)
    return Session(model, vmc, plan, estimator, replan=replan, recorder=recorder)
