"""The stepped clock gives exact tick counts per rate; the wall clock counts overruns."""
import time

import numpy as np

from footfall.hal.interface import JointLimits, RobotInterface
from footfall.hal.types import ImuSample, JointCommand, JointStates, LoadCellSample, SensorFrame
from footfall.scheduler import Scheduler, SteppedClock, WallClock


class CountingRobot(RobotInterface):
    def __init__(self):
        super().__init__(JointLimits(np.full(12, -3.0), np.full(12, 3.0), np.full(12, 100.0), np.full(12, 20.0)))
        self.writes = []
        self.t = 0

    def _read(self):
        self.t += 1
        return SensorFrame(self.t, JointStates(), ImuSample(), LoadCellSample())

    def _write(self, cmd):
        self.writes.append(cmd.stamp_ns)


class Est:
    def update(self, frame):
        return frame


class Ctl:
    def __init__(self, slow_us=0):
        self.refs = []
        self.ticks = []
        self.slow_us = slow_us

    def update_reference(self, t):
        self.refs.append(t)

    def tick(self, state, t):
        if self.slow_us:
            end = time.perf_counter_ns() + self.slow_us * 1000
            while time.perf_counter_ns() < end:
                pass
        self.ticks.append(t)
        return JointCommand(stamp_ns=t)


def test_stepped_clock_exact_counts_per_rate():
    robot, ctl = CountingRobot(), Ctl()
    s = Scheduler(robot, Est(), ctl, SteppedClock())
    s.run(2.5)
    assert s.counts == {"1000Hz": 2500, "250Hz": 625}
    assert ctl.ticks == [i * 1_000_000 for i in range(2500)]
    assert ctl.refs == [i * 4_000_000 for i in range(625)]
    assert len(robot.writes) == 2500
    assert s.stats.n == 2500


def test_wall_clock_counts_overruns_and_keeps_the_grid():
    robot, ctl = CountingRobot(), Ctl(slow_us=1500)
    clock = WallClock()
    s = Scheduler(robot, Est(), ctl, clock)
    t0 = time.perf_counter()
    s.run(0.05)
    assert s.overruns >= 20  # every 1.5 ms tick misses its 1 ms deadline
    assert time.perf_counter() - t0 < 10.0  # no hang; timing figures are bench's job
    # ticks land on the 1 ms grid even after overruns
    assert all(t % 1_000_000 == 0 for t in ctl.ticks)


def test_wall_clock_on_time_when_work_is_short():
    robot, ctl = CountingRobot(), Ctl()
    s = Scheduler(robot, Est(), ctl, WallClock())
    t0 = time.perf_counter()
    s.run(0.2)
    # paced by the wall clock: it never runs ahead of its 0.2 s (the upper bound only catches a
    # hang -- on a loaded machine the run overruns; `footfall bench control` gives the figures)
    assert 0.19 < time.perf_counter() - t0 < 10.0
    assert s.counts["1000Hz"] == 200
