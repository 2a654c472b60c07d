"""The raw CAN traffic of a run in a file python-can's tools read (``--can-log``).

python-can's ``can.Logger`` picks the writer by suffix (``.log`` candump, ``.asc``, ``.blf``,
``.csv``, ...). :class:`CanTrafficLog` feeds it so that the file reads as one bus analyser's
view of all the robot's buses:

- direction: the host's own frames (commands, enter/exit) are Tx, everything received Rx;
- each frame carries its bus's channel name (text formats) or the bus's index (``.asc``,
  ``.blf``: channels are numbers there; ASC shows index + 1);
- time stamps never go backwards over all buses: a cycle's frames (handled bus by bus, each
  stamped when it arrived) are written in time order when the next cycle starts, none earlier
  than the last one written;
- ``clock="wall"``: Unix time (the arrival stamps of the interface; the sending time for Tx);
  ``clock="robot"``: the robot's clock from the log's start (Unix time when it was opened, so
  tools show the right date): cycle k at k control periods, each frame offset within its cycle
  by how long after the cycle's send it came (a lock-stepped simulation's log spans the
  simulated time, not the wall time it took to compute).
"""
from __future__ import annotations

import time

import can

CLOCKS = ("wall", "robot")


class CanTrafficLog:
    def __init__(self, path, period_s: float, clock: str = "wall"):
        if clock not in CLOCKS:
            raise ValueError(f"CAN log clock '{clock}' unknown; use {' or '.join(CLOCKS)}")
        self.clock = clock
        self.period_s = float(period_s)
        self._writer = can.Logger(str(path))
        self._numbered = str(path).lower().endswith((".asc", ".blf"))
        self._pending: list = []
        self._last = float("-inf")
        self._cycle = 0
        self._cycle_wall = self._t0 = time.time()
        self.written = 0

    def _stamp(self, wall: float) -> float:
        if self.clock == "wall":
            return wall
        off = min(max(wall - self._cycle_wall, 0.0), self.period_s * 0.999)
        return self._t0 + self._cycle * self.period_s + off

    def cycle(self, k: int) -> None:
        """A new cycle begins (its commands are about to go out): the last one's frames are written."""
        self.flush()
        self._cycle = k
        self._cycle_wall = time.time()

    def sent(self, msg: can.Message, bus: int, channel: str) -> None:
        self._add(msg, bus if self._numbered else channel, False, time.time())

    def received(self, msg: can.Message, bus: int, channel: str) -> None:
        self._add(msg, bus if self._numbered else channel, True, msg.timestamp or time.time())

    def _add(self, msg, channel, is_rx: bool, wall: float) -> None:
        m = can.Message(timestamp=self._stamp(wall), arbitration_id=msg.arbitration_id,
                        is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                        is_error_frame=msg.is_error_frame, channel=channel, dlc=msg.dlc,
                        data=None if msg.is_remote_frame else bytes(msg.data), is_fd=msg.is_fd, is_rx=is_rx,
                        bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
                        check=False)
        self._pending.append(m)

    def flush(self) -> None:
        if not self._pending:
            return
        self._pending.sort(key=lambda m: m.timestamp)
        for m in self._pending:
            if m.timestamp < self._last:
                m.timestamp = self._last
            self._last = m.timestamp
            self._writer(m)
        self.written += len(self._pending)
        self._pending.clear()

    def stop(self) -> None:
        self.flush()
        self._writer.stop()
