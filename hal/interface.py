"""The robot-level HAL object: ``read() -> SensorFrame`` and ``write(JointCommand)``.

A backend (pybullet, a CAN bus manager, an EtherCAT-style master, a log replay) implements two
methods, ``_read`` and ``_write``, in the way python-can's ``BusABC`` backends implement
``_recv_internal`` and ``send``. The base class gives what every backend needs the same way:

- clamping of commands to the configured joint limits before they reach a device;
- a latched safety state in the manner of ODRI's ``has_error``: once any fault is reported
  (a device error, missing replies, a joint out of range, an e-stop), every later command is
  replaced by the damping command until ``clear_faults()`` is called;
- a record of why it latched, for the run report.

The HAL knows nothing of controllers.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from .types import CommandMode, JointCommand, SensorFrame


class HalError(RuntimeError):
    """A device or bus problem a user can fix (bus not found, device missing, bad config)."""


@dataclass
class JointLimits:
    q_min: np.ndarray
    q_max: np.ndarray
    tau_max: np.ndarray
    dq_max: np.ndarray
    kp_max: float = 1000.0
    kd_max: float = 100.0
    q_margin: float = 0.15  # beyond the limit by this much [rad] is a fault


class RobotInterface(ABC):
    """One robot, whatever carries its data."""

    def __init__(self, limits: JointLimits, check_joint_limits: bool = True):
        self.limits = limits
        self.check_joint_limits = check_joint_limits
        self._latched: list[str] = []
        self._damping = JointCommand(mode=CommandMode.DAMPING)
        self._neg_dq_max = -np.asarray(limits.dq_max, dtype=float)
        self._neg_tau_max = -np.asarray(limits.tau_max, dtype=float)
        self.n_writes = 0

    # -- what a backend implements
    @abstractmethod
    def _read(self) -> SensorFrame:
        """Return the newest sample of every device."""

    @abstractmethod
    def _write(self, cmd: JointCommand) -> None:
        """Hand one (already clamped, possibly damping) command to the devices."""

    def close(self) -> None:  # pragma: no cover - trivial
        """Release buses, sockets, simulator."""

    # -- what every backend gets
    def read(self) -> SensorFrame:
        frame = self._read()
        for f in frame.faults:
            self.latch(f)
        if self.check_joint_limits and not self._latched:
            q = frame.joints.q
            bad = (q < self.limits.q_min - self.limits.q_margin) | (q > self.limits.q_max + self.limits.q_margin)
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                self.latch(f"joint {j} at {q[j]:.3f} rad is outside its limits "
                           f"[{self.limits.q_min[j]:.3f}, {self.limits.q_max[j]:.3f}]")
        return frame

    def write(self, cmd: JointCommand) -> None:
        self.n_writes += 1
        if self._latched:
            self._damping.stamp_ns = cmd.stamp_ns
            self._write(self._damping)
            return
        self._write(self.clamp(cmd))

    def clamp(self, cmd: JointCommand) -> JointCommand:
        """Clamp in place to the configured limits (no allocation on the hot path)."""
        lim = self.limits
        # np.minimum/np.maximum with out= cost a fraction of np.clip's Python wrapper
        for x, lo, hi in ((cmd.q_des, lim.q_min, lim.q_max), (cmd.dq_des, self._neg_dq_max, lim.dq_max),
                          (cmd.kp, 0.0, lim.kp_max), (cmd.kd, 0.0, lim.kd_max),
                          (cmd.tau_ff, self._neg_tau_max, lim.tau_max)):
            np.maximum(x, lo, out=x)
            np.minimum(x, hi, out=x)
        return cmd

    # -- safety
    def latch(self, reason: str) -> None:
        if reason not in self._latched:
            self._latched.append(reason)

    @property
    def has_error(self) -> bool:
        return bool(self._latched)

    @property
    def fault_reasons(self) -> list[str]:
        return list(self._latched)

    def clear_faults(self) -> None:
        self._latched.clear()
