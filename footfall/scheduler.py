"""One multi-rate loop: 1 kHz control and 250 Hz trajectories.

The loop is read -> estimate -> (every 4th tick) reference -> control -> write, the same on
every backend. Only the clock differs:

- :class:`SteppedClock` (simulation): time advances by exactly one tick per loop; the backend's
  ``write()`` steps the physics. Deterministic: tick counts per rate are exact.
- :class:`WallClock` (hardware): absolute deadlines on ``time.perf_counter_ns``; a tick that
  ends past its deadline is an overrun, counted, and the next deadline stays on the grid.

Re-planning never runs in the loop on the wall clock: the foothold adaptation sends its requests
to a planner process (:mod:`footfall.planner_process`) and looks for the answer at 250 Hz; in
stepped mode it runs them inline, so simulations stay deterministic.
"""
from __future__ import annotations

import gc
import time

import numpy as np

from footfall.hal.rt import HOST_PRIORITY, mlockall, pin, sched_fifo

TICK_NS = 1_000_000
TRAJ_DIVIDER = 4  # 1 kHz / 4 = 250 Hz


class SteppedClock:
    stepped = True

    def __init__(self, tick_ns: int = TICK_NS):
        self.tick_ns = tick_ns
        self.now_ns = 0

    def start(self) -> None:
        self.now_ns = 0

    def wait_next(self) -> bool:
        self.now_ns += self.tick_ns
        return True  # never late


class WallClock:
    stepped = False

    def __init__(self, tick_ns: int = TICK_NS, realtime: bool = False, cpu: int | None = None):
        self.tick_ns = tick_ns
        self.now_ns = 0
        self.overruns = 0
        self._t0 = 0
        self._deadline = 0
        # what the operating system granted: the report says so (a robot without them overruns)
        self.granted = {"sched_fifo": False, "mlockall": False, "cpu": None}
        # the CPU first: locking the memory (hundreds of MB faulted in) at SCHED_FIFO on another
        # process's CPU would stall it (the emulated devices) for a tenth of a second
        if cpu is not None:
            got = pin({cpu})
            self.granted["cpu"] = cpu if got == [cpu] else None
        if realtime:
            self.granted["sched_fifo"] = sched_fifo(HOST_PRIORITY)
            self.granted["mlockall"] = mlockall()

    def start(self) -> None:
        self._t0 = time.perf_counter_ns()
        self._deadline = self._t0 + self.tick_ns
        self.now_ns = 0

    @property
    def tick_start_ns(self) -> int:
        """perf_counter_ns at which the current tick was due to start."""
        return self._deadline - self.tick_ns

    def wait_next(self) -> bool:
        now = time.perf_counter_ns()
        on_time = now <= self._deadline
        if not on_time:
            self.overruns += 1
            missed = (now - self._deadline) // self.tick_ns
            self._deadline += missed * self.tick_ns  # stay on the grid
        else:
            while True:
                rem = self._deadline - time.perf_counter_ns()
                if rem <= 0:
                    break
                if rem > 200_000:
                    time.sleep((rem - 150_000) * 1e-9)
        self.now_ns = self._deadline - self._t0
        self._deadline += self.tick_ns
        return on_time


class TickStats:
    """Per-tick cost, preallocated; p50/p99/max at the end."""

    def __init__(self, capacity: int):
        self.us = np.zeros(capacity)
        self.n = 0

    def add(self, us: float) -> None:
        if self.n < len(self.us):
            self.us[self.n] = us
            self.n += 1

    def summary(self, name: str = "tick") -> dict:
        a = self.us[: self.n]
        if not len(a):
            return {f"{name}_us_p50": 0.0, f"{name}_us_p99": 0.0, f"{name}_us_max": 0.0,
                    f"{name}_max_index": None}
        return {f"{name}_us_p50": round(float(np.percentile(a, 50)), 1),
                f"{name}_us_p99": round(float(np.percentile(a, 99)), 1),
                f"{name}_us_max": round(float(a.max()), 1),
                f"{name}_max_index": int(a.argmax())}  # the worst tick (0: the first after enabling)

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.us[: self.n], q)) if self.n else 0.0


# default host watchdog per clock kind: on the wall clock a few periods; in lock-step the world
# waits for the host, so only a stall (not a preempted tick on a loaded machine) should trip it
WATCHDOG_MS = {"wall": 5.0, "stepped": 1000.0}


class Scheduler:
    """Drives ``robot`` (a HAL object), ``estimator`` (frame -> RobotState) and ``controller``.

    Safety on the host side, every tick, before the command is written:

    - the watchdog: a tick whose command is not ready ``watchdog_ms`` after the tick was due
      (wall clock: its deadline grid, 5 ms by default; stepped: the tick's own start, 1 s,
      which in lock-step only a stalled host reaches) latches the robot's damping, counted in
      ``watchdog_trips``;
    - the estimator's ``fault`` (divergence), when it has one, latches it.

    The garbage collector does not run inside the loop: everything allocated before the first
    tick is frozen, automatic collection is off, and a young-generation collection runs only on
    a tick with at least ``gc_slack_us`` of its period left (wall clock), or every
    ``gc_every`` ticks (stepped).
    """

    def __init__(self, robot, estimator, controller, clock, *, on_traj_tick=None, on_tick=None, watchdog_ms: float | None = None,
                 gain_ramp_s: float = 0.0, on_monitor=None, stop=None, progress=None):
        self.robot = robot
        self.estimator = estimator
        self.controller = controller
        self.clock = clock
        self.on_traj_tick = on_traj_tick  # called at 250 Hz with (stamp_ns, frame, state)
        self.on_tick = on_tick  # called at 1 kHz after write, with (stamp_ns, frame, state, cmd)
        # called at 250 Hz with (stamp_ns, frame, state): what watches the run (falls, metrics,
        # logs), not the control; it returns True to end the run. Lock-step: right after
        # on_traj_tick; wall clock: two ticks later, so that no tick carries both the reference
        # update and the monitor
        self.on_monitor = on_monitor
        self.monitor_phase = 0 if getattr(clock, "stepped", True) else TRAJ_DIVIDER // 2
        self.stop = stop  # called every 50 ticks with no argument: True ends the run
        self.progress = progress  # called every second with the tick's stamp_ns (a progress line)
        self.counts = {"1000Hz": 0, "250Hz": 0}
        self.stats: TickStats | None = None
        stepped = getattr(clock, "stepped", True)
        self.watchdog_ms = float(watchdog_ms if watchdog_ms is not None
                                 else WATCHDOG_MS["stepped" if stepped else "wall"])
        self.watchdog_trips = 0
        self.latched_at_ns: int | None = None  # the first tick (scheduler clock) the robot was latched
        self.gc_every = 1000
        self.gc_slack_us = 300.0
        self.gc_runs = 0
        # the first gain_ramp_s of the run, the joint PD gains rise linearly from 0 to the
        # controller's (the feed-forward is whole from the start): the stand after enabling
        self.gain_ramp_ns = int(round(gain_ramp_s * 1e9))
        from footfall.hal.types import JointCommand
        self._ramped = JointCommand()

    def run(self, duration_s: float, collect: bool = True) -> None:
        """``collect``: a full garbage collection first (False: the caller did it, before enabling
        the motors); everything alive is then frozen and automatic collection is off."""
        n_ticks = int(round(duration_s * 1e9 / self.clock.tick_ns))
        self.stats = TickStats(n_ticks)
        wall = not getattr(self.clock, "stepped", True)
        # wall clock: how late each tick started against its deadline grid (cycle-start jitter)
        self.jitter = TickStats(n_ticks) if wall else None
        jit = self.jitter
        clock = self.clock
        robot, est, ctl = self.robot, self.estimator, self.controller
        stop, progress = self.stop, self.progress
        stop_requested = False
        perf = time.perf_counter_ns
        if collect:
            gc.collect()
        gc.freeze()
        gc_was = gc.isenabled()
        gc.disable()
        wd_ns = int(self.watchdog_ms * 1e6)
        est_fault = None
        gc_due = False
        clock.start()
        try:
            for tick in range(n_ticks):
                t = clock.now_ns
                if wall:
                    t_due = clock.tick_start_ns
                    jit.add((perf() - t_due) * 1e-3)
                else:
                    t_due = perf()
                frame = robot.read()
                t0 = perf()
                state = est.update(frame)
                if est_fault is None:
                    est_fault = getattr(est, "fault", None)
                    if est_fault is not None:
                        robot.latch(est_fault, t)
                if tick % TRAJ_DIVIDER == 0:
                    ctl.update_reference(t)
                    self.counts["250Hz"] += 1
                    if self.on_traj_tick is not None:
                        self.on_traj_tick(t, frame, state)
                if self.on_monitor is not None and tick % TRAJ_DIVIDER == self.monitor_phase:
                    if self.on_monitor(t, frame, state):  # the monitor ends the run (a fall)
                        stop_requested = True
                cmd = ctl.tick(state, t)
                t1 = perf()
                late = t1 - t_due
                if self.latched_at_ns is None and robot.has_error:
                    self.latched_at_ns = t
                if late > wd_ns:
                    self.watchdog_trips += 1
                    if self.watchdog_trips == 1:
                        robot.latch(f"watchdog: control tick {tick} at {t * 1e-9:.3f} s was ready "
                                    f"{late * 1e-6:.1f} ms after it was due (limit {self.watchdog_ms:g} ms)", t)
                        if self.latched_at_ns is None:
                            self.latched_at_ns = t
                if t < self.gain_ramp_ns:
                    cmd = self._ramp(cmd, (t + clock.tick_ns) / self.gain_ramp_ns)
                robot.write(cmd)
                self.counts["1000Hz"] += 1
                if self.on_tick is not None:
                    t2 = perf()
                    self.on_tick(t, frame, state, cmd)
                    t1 += perf() - t2  # the tick's cost includes handing it to the recorder
                self.stats.add((t1 - t0) * 1e-3)
                if tick % self.gc_every == self.gc_every - 1:
                    gc_due = True
                if gc_due and (not wall or clock.tick_start_ns + clock.tick_ns - perf() > self.gc_slack_us * 1e3):
                    gc.collect(0)  # young objects only: all older ones are frozen
                    self.gc_runs += 1
                    gc_due = False
                if tick % 50 == 49:
                    if tick % 1000 == 999 and progress is not None:
                        progress(t)
                    if stop is not None and stop():
                        break
                if stop_requested:
                    break
                clock.wait_next()
        finally:
            if gc_was:
                gc.enable()
            gc.unfreeze()

    def _ramp(self, cmd, a: float):
        """``cmd`` with its PD gains scaled by ``a``, in a buffer of the scheduler's own."""
        r = self._ramped
        np.multiply(cmd.kp, a, out=r.kp)
        np.multiply(cmd.kd, a, out=r.kd)
        r.q_des[:], r.dq_des[:], r.tau_ff[:] = cmd.q_des, cmd.dq_des, cmd.tau_ff
        r.mode, r.stamp_ns = cmd.mode, cmd.stamp_ns
        return r

    @property
    def overruns(self) -> int:
        return getattr(self.clock, "overruns", 0)
