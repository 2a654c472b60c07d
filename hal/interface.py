"""The robot-level HAL object: ``read() -> SensorFrame`` and ``write(JointCommand)``.

A backend (pybullet, a CAN bus manager, an EtherCAT-style master, a log replay) implements two
methods, ``_read`` and ``_write``, in the way python-can's ``BusABC`` backends implement
``_recv_internal`` and ``send``. The base class gives what every backend needs the same way:

- refusal of non-finite commands: a NaN or Inf in any of ``q_des, dq_des, kp, kd, tau_ff``
  latches a fault naming the field and the joint, and that very write sends the damping command;
- clamping of (finite) commands to the configured joint limits before they reach a device;
- checks of every frame read (:mod:`footfall.hal.plausibility`): a non-finite joint or IMU
  reading latches at once, an implausible-but-finite one (joint speed, gyro, gyro rate,
  accelerometer, over-temperature) when it is sustained for a few samples;
- a latched safety state in the manner of ODRI's ``has_error``: once any fault is reported
  (a device error, missing replies, a joint out of range, a non-finite or implausible value, an
  e-stop), every later command is replaced by the damping command until ``clear_faults()``;
- a record of why and when it latched and when damping went out (:meth:`safety_report`);
- a fault-injection hook, ``injector``: ``on_frame(frame)`` right after ``_read()`` and
  ``on_command(cmd)`` first thing in ``write()``, both before any check, both free to modify
  the object in place (``footfall.faults`` implements it).

The HAL knows nothing of controllers.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from . import edge_kernel, grid_kernel
from .plausibility import PlausibilityLimits, PlausibilityMonitor
from .types import JOINT_NAMES, CommandMode, JointCommand, SensorFrame

COMMAND_FIELDS = ("q_des", "dq_des", "kp", "kd", "tau_ff")
# the wire faults a bus backend injects for tests and ``footfall run --fault`` (``wire_fault``)
WIRE_FAULTS = ("motor-silent", "frame-loss", "forged-reply", "second-commander")
FORGED_OFFSET = 0.3  # [rad] a forged reply's position is off by this much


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
    """One robot, whatever carries its data.

    ``joint_names``: names for fault messages (default :data:`JOINT_NAMES`, the canonical
    ``LF_HAA, LF_HFE, ...``; ``joint j`` beyond them). ``plausibility``: the limits of the frame
    checks (default :class:`PlausibilityLimits()`; a limit of ``math.inf`` turns that check off;
    the non-finite checks are always on). ``read`` puts each frame on the frame grid
    (``footfall.hal.grid``) unless ``snaps_frames`` is False (a replay: its frames are a log's).
    """

    snaps_frames = True

    def __init__(self, limits: JointLimits, check_joint_limits: bool = True, joint_names=None,
                 plausibility: PlausibilityLimits | None = None):
        self.limits = limits
        self.check_joint_limits = check_joint_limits
        n = len(np.asarray(limits.dq_max))
        if joint_names is None:
            joint_names = JOINT_NAMES if n == len(JOINT_NAMES) else [f"joint {j}" for j in range(n)]
        self.joint_names = list(joint_names)
        self.plausibility = PlausibilityMonitor(plausibility, limits.dq_max, self.joint_names)
        grid_kernel.warm_up()
        self.injector = None  # fault injection: on_frame(frame), on_command(cmd) (footfall.faults)
        self._latched: list[str] = []
        self.latched_at_ns: int | None = None  # stamp of the first latch
        self.damping_at_ns: int | None = None  # cmd.stamp_ns of the first command replaced by damping
        self._last_frame_ns: int | None = None
        self._damping = JointCommand(mode=CommandMode.DAMPING)
        self._set_bounds()
        edge_kernel.warm_up()
        self.n_writes = 0

    # -- what a backend implements
    @abstractmethod
    def _read(self) -> SensorFrame:
        """Return the newest sample of every device."""

    @abstractmethod
    def _write(self, cmd: JointCommand) -> None:
        """Hand one (already checked and clamped, possibly damping) command to the devices."""

    def close(self) -> None:  # pragma: no cover - trivial
        """Release buses, sockets, simulator."""

    # -- a simulator as the world behind emulated devices
    def sense(self) -> SensorFrame:
        """The newest sample without the HAL edge's checks: for a physics driven by emulated
        devices (their world must never latch damping; the host's HAL checks what they send)."""
        return self._read()

    def apply(self, cmd: JointCommand) -> None:
        """Hand ``cmd`` to the backend as it is (no checks, no clamping, no latch): see :meth:`sense`."""
        self._write(cmd)

    # -- what every backend gets
    def read(self) -> SensorFrame:
        frame = self._read()
        if self.snaps_frames:
            grid_kernel.snap_frame(frame)
        if self.injector is not None:
            self.injector.on_frame(frame)
        stamp = frame.stamp_ns
        self._last_frame_ns = stamp
        for f in frame.faults:
            self.latch(f, stamp)
        code = self._frame_code(frame)
        if not self._latched:
            mon = self.plausibility
            msg = mon.nonfinite(frame) if code == edge_kernel.FRAME_NONFINITE else mon.check(frame)
            if msg is not None:
                self.latch(msg, stamp)
        if self.check_joint_limits and not self._latched and code >= edge_kernel.FRAME_JOINT_OUT:
            j = code - edge_kernel.FRAME_JOINT_OUT
            q = frame.joints.q
            self.latch(f"joint {j} ({self._joint_name(j)}) at {q[j]:.3f} rad is outside its limits "
                       f"[{self.limits.q_min[j]:.3f}, {self.limits.q_max[j]:.3f}]", stamp)
        return frame

    def _frame_code(self, frame: SensorFrame) -> int:
        """:func:`edge_kernel.frame_code` of a frame (numpy's way where its arrays are not float64)."""
        js, imu = frame.joints, frame.imu
        q = js.q
        try:
            return edge_kernel.frame_code(q, js.dq, js.tau, imu.orientation, imu.angular_velocity,
                                          imu.linear_acceleration, self._q_lo, self._q_hi)
        except TypeError:
            pass
        if self.plausibility.nonfinite(frame) is not None:
            return edge_kernel.FRAME_NONFINITE
        bad = np.flatnonzero((np.asarray(q) < self._q_lo) | (np.asarray(q) > self._q_hi))
        return edge_kernel.FRAME_JOINT_OUT + int(bad[0]) if bad.size else edge_kernel.FRAME_OK

    def write(self, cmd: JointCommand) -> None:
        self.n_writes += 1
        if self.injector is not None:
            self.injector.on_command(cmd)
        if not self._latched:
            if self._check_and_clamp(cmd) < 0:  # all finite, now clamped
                self._write(cmd)
                return
            self.latch(self._nonfinite_command(cmd), cmd.stamp_ns)
        if self.damping_at_ns is None:
            self.damping_at_ns = cmd.stamp_ns
        self._damping.stamp_ns = cmd.stamp_ns
        self._write(self._damping)

    def _nonfinite_command(self, cmd: JointCommand) -> str | None:
        for f in COMMAND_FIELDS:
            arr = np.asarray(getattr(cmd, f), dtype=float)
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                j = int(bad[0])
                return f"non-finite command: {f} of {self._joint_name(j)} is {float(arr[j])}"
        return None

    def _joint_name(self, j: int) -> str:
        return self.joint_names[j] if j < len(self.joint_names) else f"joint {j}"

    def _set_bounds(self) -> None:
        """The five command fields' bounds as (5, n) arrays for the compiled check (from ``limits``)."""
        lim = self.limits
        n = len(np.asarray(lim.dq_max))
        self._lo = np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in
                             (lim.q_min, -np.asarray(lim.dq_max, dtype=float), 0.0, 0.0,
                              -np.asarray(lim.tau_max, dtype=float))])
        self._hi = np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in
                             (lim.q_max, lim.dq_max, lim.kp_max, lim.kd_max, lim.tau_max)])
        self._q_lo = np.ascontiguousarray(self._lo[0] - lim.q_margin)  # beyond these a reading latches
        self._q_hi = np.ascontiguousarray(self._hi[0] + lim.q_margin)

    def _check_and_clamp(self, cmd: JointCommand) -> int:
        """-1: every field finite and clamped in place; else nothing is changed (see
        :func:`edge_kernel.check_and_clamp`)."""
        q = cmd.q_des
        if q.shape[0] == self._lo.shape[1]:
            try:
                return edge_kernel.check_and_clamp(q, cmd.dq_des, cmd.kp, cmd.kd, cmd.tau_ff, self._lo, self._hi)
            except TypeError:  # not five writable float64 arrays: numpy's way below, same rules
                pass
        if self._nonfinite_command(cmd) is not None:
            return 0
        self.clamp(cmd)
        return -1

    def clamp(self, cmd: JointCommand) -> JointCommand:
        """Clamp in place to the configured limits (no allocation on the hot path).

        NaN-safe: np.maximum / np.minimum propagate a NaN (unlike np.fmax / np.fmin, or C's
        fmaxf), so a NaN is never turned into a limit value; ``write()`` refuses non-finite
        commands before they get here."""
        for k, name in enumerate(COMMAND_FIELDS):
            x = getattr(cmd, name)
            np.maximum(x, self._lo[k], out=x)
            np.minimum(x, self._hi[k], out=x)
        return cmd

    # -- safety
    def latch(self, reason: str, stamp_ns: int | None = None) -> None:
        """Latch damping for ``reason``. The first latch records ``latched_at_ns``: ``stamp_ns``,
        else the stamp of the last frame read. Reasons stay in order, first first, each once."""
        if not self._latched and self.latched_at_ns is None:
            self.latched_at_ns = stamp_ns if stamp_ns is not None else self._last_frame_ns
        if reason not in self._latched:
            self._latched.append(reason)

    @property
    def has_error(self) -> bool:
        return bool(self._latched)

    @property
    def fault_reasons(self) -> list[str]:
        return list(self._latched)

    def safety_report(self) -> dict:
        """For the run report: whether it latched, why (first first), when, and when damping went out."""
        la, da = self.latched_at_ns, self.damping_at_ns
        return {"latched": bool(self._latched), "reasons": list(self._latched),
                "latched_at_s": la / 1e9 if la is not None else None,
                "damping_at_s": da / 1e9 if da is not None else None,
                "fault_to_damping_ms": (da - la) / 1e6 if la is not None and da is not None else None}

    def clear_faults(self) -> None:
        self._latched.clear()
        self.latched_at_ns = None
        self.damping_at_ns = None
        self.plausibility.reset()
