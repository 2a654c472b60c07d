"""One walk on a built backend, in the manner of ros2_control's lifecycle: configure (every first
call, on a throwaway session) -> [survey the terrain] -> plan -> enable the motors -> the loop ->
the report. :class:`Walk` holds the walk's parts; ``footfall run`` (runner.py) builds the backend
and the options it needs."""
from __future__ import annotations

import gc
import sys
import time
from dataclasses import replace

import numpy as np

from footfall.hal.log.records import state_to_dict
from footfall.hal.spatial import quat_to_rpy
from footfall.hal.types import BodyPose

from .lifecycle import phase, warm_up
from .monitor import WalkMonitor
from .report import no_plan_report, walk_report
from .scheduler import WATCHDOG_MS, SteppedClock, WallClock
from .session import EkfEstimator, GroundTruthEstimator, open_session
from .walk_plan import STAND_S, crawl, paper_plan, stand_first

AFTER_LATCH_NS = 1_000_000_000  # a run goes on this long after a safety latch (to see the fall)
SETTLE_NS = 500_000_000  # ... and this long after the plan's end
GAIN_RAMP_S = 0.25  # the joint PD gains rise from 0 to full over the first part of the stand


class RunEnd:
    """The scheduler's stop condition: a second after a safety latch (to see the fall), or half a
    second after the plan's end. Remembers when each began (``latched_ns``, ``settled_ns``)."""

    def __init__(self, hal, clock, ref):
        self.hal, self.clock, self.ref = hal, clock, ref
        self.latched_ns = self.settled_ns = None

    def __call__(self) -> bool:
        now = self.clock.now_ns
        if self.hal.has_error:  # damping: watch the robot for a second, then end the run
            if self.latched_ns is None:
                self.latched_ns = now
            return now - self.latched_ns > AFTER_LATCH_NS
        if self.ref.done:
            if self.settled_ns is None:
                self.settled_ns = now
            return now - self.settled_ns > SETTLE_NS
        return False


class ProgressLine:
    """The walk's progress on stderr once a second (a line every 5 s when it is not a terminal)."""

    def __init__(self, backend, goal, ctl, n_states: int, cog_xy, show: bool):
        self.backend, self.goal, self.ctl, self.n, self.cog_xy, self.show = backend, goal, ctl, n_states, cog_xy, show
        self.tty = sys.stderr.isatty()

    def __call__(self, t_ns) -> None:
        tty = self.tty
        if not self.show or (not tty and (t_ns // 1_000_000_000) % 5 != 4):
            return
        cur = self.backend.truth(feet=False)
        pos = cur.position
        d = float(np.linalg.norm(self.goal - self.cog_xy(cur)))
        sys.stderr.write(f"{chr(13) if tty else ''}[footfall] t={t_ns * 1e-9:6.1f}s  x={pos[0]:+.2f} y={pos[1]:+.2f}  "
                         f"to goal {d:.2f} m  state {self.ctl.traj.k}/{self.n - 1}   {'' if tty else chr(10)}")
        sys.stderr.flush()

    def end(self) -> None:
        if self.show and self.tty:
            sys.stderr.write("\n")


class Walk:
    """``opt`` (resolved RunOptions: planner and noise set) on ``backend``; :meth:`run` walks and
    returns the report."""

    stand_s = STAND_S

    def __init__(self, opt, cfg, model, backend, terrain, goal, faults=(), host_cpu=None):
        self.opt, self.cfg, self.model, self.backend, self.terrain, self.goal = opt, cfg, model, backend, terrain, goal
        self.faults, self.host_cpu = faults, host_cpu
        self.hal = backend.hal
        self.show = opt.progress
        self.planner = opt.planner
        self.scenario = terrain.name if opt.terrain else opt.scenario  # for the report and the log
        self.planner_info, self.planner_details, self.map_info = {}, {}, None
        self.rec = self.meter = self.est_rec = self.injector = None
        self.start = None  # the EKF's start state (the first frame's, once enabled)
        self.first_frame = None  # the first frame after the motors are on

    # ------------------------------------------------------------------ the parts, in order
    def run(self, observe=None) -> dict:
        from footfall.control.controller import com_offset
        from footfall.planning.planner import UnreachableError

        opt, cfg = self.opt, self.cfg
        phase("configure", f"{cfg.name} on {opt.backend}, {self.scenario}", self.show)
        truth = self.backend.truth()
        self.est = self._estimator(truth)
        self.off = com_offset(self.model)
        start_body = self._start_body(truth)
        self.rec = self._recorder()
        if self.rec is not None and self.rec.live_address:
            sys.stderr.write(f"[footfall] live: ws://{self.rec.live_address} (Foxglove: Open connection)\n")
        if cfg.motor is not None:  # electric robot: energy and cost of transport per gait cycle
            from footfall.estimation.energy import EnergyMeter
            self.meter = EnergyMeter.for_robot(cfg, mass=self.model.mass)
        if opt.map == "lidar":
            from .survey import lidar_survey
            self.configure(crawl(cfg, truth, start_body, self.goal, self.off), truth)
            self.enable()
            hm, self.map_info = lidar_survey(opt, self.model, self.backend, self.est, self.terrain, truth, start_body)
            self.terrain = replace(self.terrain, planner_map=hm)
            truth = self.backend.truth()
            start_body = self._start_body(truth)
        try:
            plan = self.first_plan(truth, start_body)
        except UnreachableError as e:  # valid input, goal not reached: a report, exit 1
            if self.rec is not None:
                self.rec.close()
            return no_plan_report(opt, cfg, self.scenario, self.goal, start_body, self.terrain,
                                  self.planner, str(e))
        stand_first(plan)
        self.plan = plan
        self.session = open_session(self.model, opt.vmc, plan, self.est, self.planner, realtime=opt.realtime,
                                    recorder=self.rec)
        if self.map_info is None:
            self.configure(plan, truth)
        if self.rec is not None:
            self.rec.log_plan(plan, 0)
            self.rec.log_map("planner", self.terrain.planner_map, 0)
        self.injector = getattr(self.hal, "injector", None)
        self.monitor = WalkMonitor(self.backend, self.hal, self.terrain, self.session.controller, self.off, truth,
                                   self.est_rec, self.meter, self.rec)
        self.sched = self._scheduler()
        t_wall = time.perf_counter()
        if self.map_info is None:
            self.enable()
        self.session.prepare_log(self.first_frame)
        self.monitor.prepare_log()
        if self.rec is not None:  # the estimator's start is the first frame's: known now
            self.rec.log_event("session_start", 0, start=state_to_dict(self.start) if opt.state == "ekf" else None,
                               replayable=self.map_info is None, gain_ramp_s=GAIN_RAMP_S)
        limit = opt.duration if opt.duration is not None else max(60.0, 1.5 * plan.duration + 10.0)
        try:
            self.sched.run(limit, collect=False)
        finally:
            if self.rec is not None:
                self.rec.close()
            self.session.close()
        if observe is not None:
            observe(self.sched)
        self.sched.progress.end()
        return walk_report(self, time.perf_counter() - t_wall)

    def first_plan(self, truth, start_body):
        """The plan the walk begins with (before the stand is put first): the crawl, or the
        paper's planner from where the robot stands (``truth``); ``planner_info`` and
        ``planner_details`` (the planner's own, cost map included) are kept. Raises
        UnreachableError when no plan reaches the goal."""
        if self.planner == "crawl":
            return crawl(self.cfg, truth, start_body, self.goal, self.off)
        plan, self.planner_info, self.planner_details = paper_plan(
            self.cfg, self.terrain, truth, start_body, self.goal, self.opt.planner_options, self.opt.foothold)
        return plan

    def plan_only(self):
        """``footfall plan``: the plan a walk from here would begin with, nothing enabled.
        Returns ``(plan, start_body)``."""
        from footfall.control.controller import com_offset
        truth = self.backend.truth()
        self.off = com_offset(self.model)
        start_body = self._start_body(truth)
        return self.first_plan(truth, start_body), start_body

    def _estimator(self, truth):
        if self.opt.state == "ekf":
            # the estimator starts where the robot stands (as a robot is started on hardware); it is
            # built now and reset on the first frame after the motors are enabled
            self.start = self.backend.truth(feet=False)
            if not np.asarray(self.start.q).any():
                self.start.q = self.model.nominal_q()
            from footfall.estimation.metrics import EstimatorRecorder
            self.est_rec = EstimatorRecorder(every=1)
            return EkfEstimator(self.model, self.start)
        return GroundTruthEstimator(self.backend.truth)

    def _start_body(self, truth) -> BodyPose:
        """The body pose the plan starts from: the centre of mass over where the robot stands."""
        com0 = truth.position + self.off
        return BodyPose(np.array([com0[0], com0[1], truth.position[2] + self.off[2]]),
                        np.array([0.0, 0.0, quat_to_rpy(truth.orientation)[2]]))

    def _recorder(self):
        opt = self.opt
        if not opt.log and not opt.live:
            return None
        from footfall.recorder import Recorder, RecorderError

        from .errors import UserError
        meta = {"robot": self.cfg.name, "mass_kg": f"{self.model.mass:.4f}", "vmc": opt.vmc, "state": opt.state,
                "planner": self.planner, "scenario": self.scenario, "seed": str(opt.seed), "backend": opt.backend}
        try:
            return Recorder(opt.log, metadata=meta, block_when_full=not opt.realtime, overwrite=opt.overwrite,
                            encoding=opt.log_encoding, live=opt.live)
        except RecorderError as e:
            raise UserError(str(e)) from None

    def configure(self, warm_plan, truth) -> None:
        """Every first call, on a throwaway session of the robot standing as ``truth``, before the
        motors are on."""
        est = self.est
        make_est = (lambda m: EkfEstimator(m, self.start)) if self.opt.state == "ekf" else (lambda m: est)
        ws = warm_up(self.model, self.opt.vmc, warm_plan, make_est, truth, progress=self.show)
        phase("configure", f"warm-up done in {ws:.1f} s (kernels compiled or loaded, first solves)", self.show)
        if self.faults:
            from .faults import FaultInjector
            self.hal.injector = FaultInjector(self.faults, self.hal)
            self.hal.injector.before_enable()

    def enable(self) -> None:
        """The motors on, the first frame, the estimator started from it. On the wall clock the
        devices' watchdogs run from here: the loop must start at once (everything else is built)."""
        gc.collect()  # the last full collection (tens of ms): before the motors are on
        phase("enable", "motors on", self.show)
        hal = self.hal
        if getattr(hal, "enable", None) is not None and not getattr(hal, "enabled", False):
            hal.enable()  # a HAL with an explicit bring-up; the others are ready once built
        first = self.first_frame = hal.read()  # the first frame (bus backends: devices answered, truth published)
        if self.opt.state == "ekf":
            self.start.q, self.start.dq = first.joints.q, first.joints.dq
            self.start.stamp_ns = first.stamp_ns  # the robot's clock, not the configure-time truth's
            self.est.reset(self.start)

    def _scheduler(self):
        opt = self.opt
        clock = self.clock = WallClock(realtime=True, cpu=self.host_cpu) if opt.realtime else SteppedClock()
        watchdog_ms = opt.watchdog_ms
        if watchdog_ms is None and opt.reply_timeout is not None and clock.stepped:
            watchdog_ms = max(WATCHDOG_MS["stepped"], 2e3 * opt.reply_timeout + 50.0)  # slow emulation (VM)
        ctl = self.session.controller
        self.end = RunEnd(self.hal, clock, ctl.ref)
        meter = self.meter
        on_tick = None
        if meter is not None:
            def on_tick(t, frame, state, cmd):
                meter.add(frame.joints.tau, frame.joints.dq)
        progress = ProgressLine(self.backend, self.goal, ctl, len(self.plan.states), self.monitor.cog_xy, self.show)
        return self.session.scheduler(self.hal, clock, on_tick=on_tick, on_monitor=self.monitor, stop=self.end,
                                      progress=progress, watchdog_ms=watchdog_ms, gain_ramp_s=GAIN_RAMP_S)
