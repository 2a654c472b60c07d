"""``footfall replay RUN.mcap``: feed a log's sensor frames through estimation and control again.

The session (plan, estimator start, VMC mode, planner) is rebuilt from the log's first
``/planning/plan``, its ``session_start`` event and metadata by the run's own session build
(``session.open_session``), and run by the same scheduler over a
:class:`footfall.hal.replay.ReplayRobot`. With ``--check`` the replayed estimator output and
joint commands are compared with the recorded ones; the largest deviation per channel is
printed and the exit code is 1 when one exceeds its tolerance (estimate: exact; commands 1e-9;
a protobuf log's outputs at the precision it keeps: float32, on their grids). ``live`` (``[HOST:]PORT``) serves the
replayed walk over the Foxglove WebSocket protocol as ``footfall run --live`` does (frames,
estimate, commands and what Foxglove shows of them; with ``rate=1`` at recorded speed).
"""
from __future__ import annotations

import sys
import time

from footfall.hal.log.reader import LogError, ReadStatus, decoded
from footfall.hal.log.records import EVENT, PLAN, STATE, plan_from_dict, plan_from_message, state_from_dict
from footfall.hal.replay import ReplayEnded, ReplayRobot
from footfall.errors import EXIT_TRUNCATED


def _session_start(path: str) -> tuple[dict, dict, object]:
    """The log's metadata, its ``session_start`` fields and the plan the walk began with: the
    first ``/planning/plan`` record (logs before it was the only one: the event's own copy)."""
    status = ReadStatus()
    start, plan = None, None
    for topic, _t, m in decoded(path, {EVENT.topic, PLAN.topic}, status):
        if topic == PLAN.topic:
            if plan is None:
                plan = plan_from_message(m)
        elif m.get("kind") == "session_start":
            start = m.get("fields", {})
        if start is not None and plan is not None:
            break
    meta = status.metadata.get("footfall", {})
    if start is None or not meta:
        raise LogError(f"{path}: no footfall session in this log (was it written by `footfall run --log`?)")
    if "plan" in start:
        plan = plan_from_dict(start["plan"])
    if plan is None:
        raise LogError(f"{path}: no plan in this log (its /planning/plan record is missing)")
    return meta, start, plan


def replay(path: str, check: bool = False, start: float | None = None, end: float | None = None,
           rate: float = 0.0, progress: bool = True, live: str | None = None) -> int:
    from footfall.hal.interface import JointLimits
    from footfall.replay_check import DEFAULT_TOLERANCES, OutputCollector, compare, format_result, recorded_outputs
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    from footfall.scheduler import SteppedClock, WallClock

    from .session import EkfEstimator, open_session

    meta, begin, plan = _session_start(path)
    if begin.get("replayable") is False:
        raise LogError(f"{path}: this run mapped with the lidar before walking; its estimator state at the "
                       f"walk's start is not in the log, so it cannot be replayed exactly")
    cfg = load_robot(meta["robot"])
    model = RobotModel(cfg)
    # the recorded commands were clamped by the live HAL: clamp the replayed ones the same way
    limits = JointLimits(model.q_min, model.q_max, cfg.tau_max, model.dq_max)
    hal = ReplayRobot(path, start=start, end=end, rate=rate, limits=limits, check_joint_limits=False)
    if hal.truncated:  # hal.status: the reader's ReadStatus (footfall.hal.log.reader)
        print(f"footfall replay: warning: {path}: {hal.status.recovered()}; replaying the frames recovered",
              file=sys.stderr)
    if meta.get("state") == "ekf":
        if start:
            raise LogError("--start needs the estimator's state at that time; replay EKF logs from the beginning")
        est = EkfEstimator(model, state_from_dict(begin["start"]))
    else:
        est = _RecordedState(path)
    rec = _live_recorder(live, meta, plan)
    session = open_session(model, meta.get("vmc", "lstsq"), plan, est, meta.get("planner", "crawl"), recorder=rec)
    out = OutputCollector()
    ctl = session.controller

    def on_tick(t, frame, state, cmd):
        out.add_command(cmd, ctl.tau_fb, ctl.tau_ff + ctl.tau_fb, stamp_ns=frame.stamp_ns)
        out.add_state("estimate", state, stamp_ns=frame.stamp_ns)

    n = len(hal.frames)

    def prog(_t):
        if progress:
            sys.stderr.write(f"\r[footfall replay] {hal.index}/{n} frames")
            sys.stderr.flush()

    clock = SteppedClock() if rate == 0 else WallClock()
    sched = session.scheduler(_Restamped(hal), clock, on_tick=on_tick, progress=prog,
                              gain_ramp_s=float(begin.get("gain_ramp_s", 0.0)))
    t0 = time.perf_counter()
    try:
        sched.run(n * 1e-3)
    except ReplayEnded:
        pass
    finally:
        if rec is not None:
            rec.close()
    if progress:
        sys.stderr.write(f"\r[footfall replay] {hal.index}/{n} frames in {time.perf_counter() - t0:.1f} s\n")
    if not check:
        print(f"replayed {hal.index} frames of {path}" + (" (a truncated file: the frames recovered)"
                                                          if hal.truncated else ""))
        return EXIT_TRUNCATED if hal.truncated else 0
    first, last = hal.frames[0].stamp_ns, hal.frames[min(hal.index, n) - 1].stamp_ns
    rec = recorded_outputs(path, start_ns=first, end_ns=last)
    res = compare(rec, out.outputs(), DEFAULT_TOLERANCES)
    print(format_result(res))
    if hal.truncated:
        print(f"checked the {hal.index} frames of a {hal.status.recovered()}")
        return res.exit_code or EXIT_TRUNCATED
    return res.exit_code


def _live_recorder(live, meta: dict, plan):
    """A recorder with no file that serves the replay live (None without ``live``)."""
    if not live:
        return None
    from footfall.recorder import Recorder, RecorderError

    from .errors import UserError
    try:
        rec = Recorder(None, metadata=meta, live=live, block_when_full=True, handle_signals=False)
    except RecorderError as e:
        raise UserError(str(e)) from None
    sys.stderr.write(f"[footfall replay] live: ws://{rec.live_address} (Foxglove: Open connection)\n")
    rec.log_plan(plan, 0)
    return rec


class _Restamped:
    """The scheduler stamps ticks from its clock; a replay keeps the recorded stamps instead."""

    def __init__(self, hal):
        self.hal = hal
        self._frame = None

    def read(self):
        self._frame = self.hal.read()
        return self._frame

    def write(self, cmd):
        self.hal.write(cmd)

    def __getattr__(self, k):
        return getattr(self.hal, k)


class _RecordedState:
    """For logs made with ``--state ground-truth``: the recorded estimate is the state source."""

    def __init__(self, path):
        from footfall.hal.log.reader import messages
        self.by_stamp = {}
        for _topic, _t, m in messages(path, {STATE.topic.format(name="estimate")}):
            s = STATE.to_object(m)
            self.by_stamp[s.stamp_ns] = s

    def update(self, frame):
        s = self.by_stamp.get(int(frame.stamp_ns))
        if s is None:
            raise LogError(f"no recorded state at t={frame.stamp_ns} ns")
        return s
