"""A HAL backend that plays a recorded MCAP log back: ``_read()`` returns the recorded frames.

The log is the one ``footfall.recorder.Recorder`` writes (its format: ``footfall.hal.log``):
``/hal/frame`` (float64 repr, so the frames come back bit-exact), ``/hal/scan`` and
``/hal/faults`` (re-attached to the frame whose stamp they carry). ``_write`` hands nothing to
any device; it keeps the commands so that a replay can be compared with the recorded
``/control/command``.
"""
from __future__ import annotations

import time

import numpy as np

from .interface import HalError, JointLimits, RobotInterface
from .log.reader import LogError, ReadStatus, load_commands, load_frames
from .log.records import FRAME
from .types import ImuSample, JointCommand, JointStates, LidarScan, LoadCellSample, SensorFrame

__all__ = ["LogError", "ReadStatus", "ReplayEnded", "ReplayRobot", "load_frames"]


class ReplayEnded(HalError):
    """The replay has handed out its last frame."""


def _open_limits(n: int = 12) -> JointLimits:
    inf = np.full(n, np.inf)
    return JointLimits(q_min=-inf, q_max=inf.copy(), tau_max=inf.copy(), dq_max=inf.copy(),
                       kp_max=np.inf, kd_max=np.inf)


# --------------------------------------------------------------------------- backend
class ReplayRobot(RobotInterface):
    """Plays back ``/hal/frame`` of a log.

    ``start``/``end``: seconds after the first recorded frame. ``rate``: 0 hands frames out as
    fast as they are read; 1.0 paces them at recorded speed, 2.0 twice as fast, ...
    ``limits``: the robot's joint limits (for the base class's clamping and limit check);
    by default unbounded and the limit check is off, so that the replayed controller sees
    exactly what the recorded one saw (recorded device faults still latch).
    ``loop``: start over at the end instead of raising ReplayEnded. The frames are handed
    out as logged (not put on the frame grid again: a log from before the grid replays as it ran).
    """

    snaps_frames = False

    def __init__(self, path, start: float | None = None, end: float | None = None, rate: float = 0.0,
                 limits: JointLimits | None = None, check_joint_limits: bool | None = None,
                 loop: bool = False):
        self.path = str(path)
        self.status = ReadStatus()
        self.frames = load_frames(self.path, start, end, self.status)
        if not self.frames:
            raise LogError(f"{self.path}: no sensor frames on {FRAME.topic} in the requested range")
        n = self.frames[0].joints.q.shape[0]
        if check_joint_limits is None:
            check_joint_limits = limits is not None
        super().__init__(limits if limits is not None else _open_limits(n), check_joint_limits)
        if rate < 0:
            raise ValueError("rate must be >= 0")
        self.rate = float(rate)
        self.loop = loop
        self.index = 0
        self.commands: list[JointCommand] = []
        self._t_wall0: float | None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def done(self) -> bool:
        return self.index >= len(self.frames)

    @property
    def progress(self) -> float:
        return self.index / len(self.frames)

    @property
    def truncated(self) -> bool:
        return self.status.truncated

    def _read(self) -> SensorFrame:
        if self.index >= len(self.frames):
            if not self.loop:
                raise ReplayEnded(f"replay of {self.path} ended after {len(self.frames)} frames")
            self.index = 0
            self._t_wall0 = None
        fr = self.frames[self.index]
        if self.rate > 0:
            now = time.monotonic()
            if self._t_wall0 is None:
                self._t_wall0 = now
            due = self._t_wall0 + (fr.stamp_ns - self.frames[0].stamp_ns) * 1e-9 / self.rate
            if due > now:
                time.sleep(due - now)
        self.index += 1
        return _copy_frame(fr)

    def _write(self, cmd: JointCommand) -> None:
        self.commands.append(cmd.copy())

    def recorded_commands(self) -> list[dict]:
        return load_commands(self.path)


def _copy_frame(f: SensorFrame) -> SensorFrame:
    """A fresh frame, so a consumer editing arrays in place cannot change the replay."""
    j, i, lc = f.joints, f.imu, f.load_cells
    return SensorFrame(
        f.stamp_ns,
        JointStates(j.q.copy(), j.dq.copy(), j.tau.copy(), j.temperature.copy(), j.fault.copy(), j.stamp_ns),
        ImuSample(i.orientation.copy(), i.angular_velocity.copy(), i.linear_acceleration.copy(), i.stamp_ns),
        LoadCellSample(lc.values.copy(), lc.kind, lc.stamp_ns),
        [LidarScan(s.angles.copy(), s.ranges.copy(), s.sensor_position.copy(), s.sensor_orientation.copy(),
                   s.range_max, s.stamp_ns) for s in f.scans],
        list(f.faults))
