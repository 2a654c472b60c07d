"""Plausibility of sensor frames at the HAL edge: non-finite values, and finite values no body can have.

:class:`RobotInterface <footfall.hal.interface.RobotInterface>` owns one
:class:`PlausibilityMonitor` and asks it about every frame it reads:

- :meth:`PlausibilityMonitor.nonfinite` -- a NaN or Inf in joint q, dq, tau or in the IMU's
  orientation, angular velocity or acceleration. One such sample is a fault at once.
- :meth:`PlausibilityMonitor.check` -- finite, within the sensor's range, but not what the robot
  can be doing. These latch only when the violation is *sustained*, ``n_samples`` consecutive
  samples, so that one glitched sample (or one stiff foot impact in a simulator) does not stop
  a walk:

  * joint velocity beyond ``dq_max * (1 + dq_margin)`` (for ``dq_samples``, 10 by default);
  * gyro magnitude beyond ``gyro_max``;
  * gyro rate of change beyond ``gyro_rate_max``, measured against the last sample that passed
    (so a jump that holds keeps violating, sample after sample, while a single-sample spike does
    not; the allowance grows with the time since that sample);
  * accelerometer magnitude beyond ``accel_max``;
  * joint temperature above ``temperature_max`` (a NaN temperature reads as "unknown", not hot).

Defaults, checked against walks (``footfall run --goal 1.0 0``, HyQ and Pegasus, pybullet and
can-virtual, sensor noise on) where the largest values held for 3 consecutive samples were:
joint velocity 1.34 dq_max (Pegasus' knees at touchdown; 2.1 dq_max for a single sample), gyro
0.42 rad/s, gyro rate 153 rad/s^2 (394 rad/s^2 single sample: the CAN IMU node's samples step),
accelerometer 25 m/s^2 (34 single sample), temperature 28 degC. A limit of ``math.inf`` turns its
check off.

Per tick in the normal case nothing is allocated but the few Python floats of the arithmetic:
the joint arrays go through ``ndarray.dot`` (a NaN or Inf anywhere makes the dot non-finite),
the three-vectors through ``tolist``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .types import SensorFrame


@dataclass
class PlausibilityLimits:
    """What a sample may show; a violation latches after ``n_samples`` consecutive samples."""

    n_samples: int = 3  # consecutive violating samples that latch (3 ms at 1 kHz)
    dq_margin: float = 1.0  # |dq| beyond dq_max * (1 + dq_margin) [rad/s]
    dq_samples: int = 10  # ... for this many samples: a stiff impact (HyQ's knee on an obstacle in
    #                       pybullet: 24.8 rad/s > 24 for 3 ms) is not a broken encoder
    gyro_max: float = 10.0  # |angular velocity| [rad/s]; a 2000 dps gyro reads up to 34.9
    gyro_rate_max: float = 1000.0  # |d(angular velocity)/dt| [rad/s^2]
    accel_max: float = 100.0  # |specific force| [m/s^2], about 10 g
    temperature_max: float = 80.0  # joint (motor) temperature [degC]
    dt_s: float = 0.001  # nominal sample period, for the gyro rate when stamps do not advance


_JOINT_FIELDS = ("q", "dq", "tau")
_IMU_FIELDS = ("orientation", "angular_velocity", "linear_acceleration")


def _first_nonfinite(arr) -> int | None:
    bad = np.flatnonzero(~np.isfinite(np.asarray(arr, dtype=float)))
    return int(bad[0]) if bad.size else None


class PlausibilityMonitor:
    """Checks frames against :class:`PlausibilityLimits`; preallocated, one per robot interface."""

    def __init__(self, limits: PlausibilityLimits | None, dq_max, joint_names):
        self.limits = limits = limits if limits is not None else PlausibilityLimits()
        if limits.n_samples < 1 or limits.dq_samples < 1:
            raise ValueError("PlausibilityLimits.n_samples and dq_samples must be >= 1")
        self.joint_names = list(joint_names)
        thr = np.asarray(dq_max, dtype=float) * (1.0 + limits.dq_margin)
        self.dq_threshold = thr
        # |dq_j| * inv_j > 1 is a violation; an infinite (or non-positive) limit checks nothing
        self._inv_dq = np.where(np.isfinite(thr) & (thr > 0), 1.0 / np.where(thr > 0, thr, 1.0), 0.0)
        self._buf = np.zeros(thr.shape)
        self._hot = np.zeros(thr.shape, dtype=bool)
        self._gyro2 = limits.gyro_max ** 2
        self._accel2 = limits.accel_max ** 2
        self.reset()

    def reset(self) -> None:
        """Forget the history (counters and the gyro reference), as after ``clear_faults()``."""
        self.n_dq = self.n_gyro = self.n_gyro_rate = self.n_accel = self.n_temp = 0
        self._ref = None  # (gx, gy, gz) of the last sample that passed the rate check
        self._ref_ns = 0
        self._since_ref = 0

    def _name(self, j: int) -> str:
        return self.joint_names[j] if j < len(self.joint_names) else f"joint {j}"

    # ------------------------------------------------------------------ at once
    def nonfinite(self, frame: SensorFrame) -> str | None:
        """The first NaN / Inf in joint q, dq, tau or the IMU's three vectors, else None."""
        js, imu = frame.joints, frame.imu
        q, dq, tau = js.q, js.dq, js.tau
        s = q.dot(q) + dq.dot(dq) + tau.dot(tau)
        o, g, a = imu.orientation.tolist(), imu.angular_velocity.tolist(), imu.linear_acceleration.tolist()
        if math.isfinite(s) and math.isfinite(sum(o) + sum(g) + sum(a)):
            return None
        # rare path: find it (a dot of values beyond 1e154 overflows without any NaN: not a fault here)
        for f in _JOINT_FIELDS:
            arr = getattr(js, f)
            j = _first_nonfinite(arr)
            if j is not None:
                return f"non-finite joint reading: {f} of {self._name(j)} is {float(arr[j])}"
        for f in _IMU_FIELDS:
            arr = getattr(imu, f)
            j = _first_nonfinite(arr)
            if j is not None:
                return f"non-finite IMU reading: {f}[{j}] is {float(arr[j])}"
        return None

    # ------------------------------------------------------------------ sustained
    def check(self, frame: SensorFrame) -> str | None:
        """Update the counters with one frame; the first violation held ``n_samples`` samples, else None.

        Meant for finite frames (ask :meth:`nonfinite` first): a NaN compares as no violation."""
        L = self.limits
        n = L.n_samples
        js, imu = frame.joints, frame.imu
        msg = None

        # joint velocity: sum((dq / thr)^2) <= 1 proves every |dq_j| <= thr_j (the usual case)
        b = self._buf
        np.multiply(js.dq, self._inv_dq, out=b)
        over = False
        if b.dot(b) > 1.0:
            np.abs(b, out=b)
            j = int(b.argmax())
            over = b[j] > 1.0
        if over:
            self.n_dq += 1
            if self.n_dq >= L.dq_samples:
                msg = (f"implausible joint velocity: dq of {self._name(j)} is {float(js.dq[j]):.2f} rad/s, "
                       f"beyond {self.dq_threshold[j]:.2f} rad/s for {self.n_dq} samples")
        else:
            self.n_dq = 0

        # gyro magnitude
        gx, gy, gz = imu.angular_velocity.tolist()
        g2 = gx * gx + gy * gy + gz * gz
        if g2 > self._gyro2:
            self.n_gyro += 1
            if self.n_gyro >= n and msg is None:
                msg = (f"implausible gyro: |angular_velocity| is {math.sqrt(g2):.2f} rad/s, beyond "
                       f"{L.gyro_max:.2f} rad/s for {self.n_gyro} samples")
        else:
            self.n_gyro = 0

        # gyro rate of change, against the last sample that passed
        stamp = frame.stamp_ns
        ref = self._ref
        if ref is None:
            if g2 == g2:  # not NaN
                self._ref, self._ref_ns, self._since_ref = (gx, gy, gz), stamp, 0
            self.n_gyro_rate = 0
        else:
            self._since_ref += 1
            elapsed = max((stamp - self._ref_ns) * 1e-9, self._since_ref * L.dt_s)
            dx, dy, dz = gx - ref[0], gy - ref[1], gz - ref[2]
            d2 = dx * dx + dy * dy + dz * dz
            allowed = L.gyro_rate_max * elapsed
            if d2 <= allowed * allowed:
                self._ref, self._ref_ns, self._since_ref = (gx, gy, gz), stamp, 0
                self.n_gyro_rate = 0
            elif d2 > allowed * allowed:
                self.n_gyro_rate += 1
                if self.n_gyro_rate >= n and msg is None:
                    msg = (f"implausible gyro rate: angular velocity changed {math.sqrt(d2):.2f} rad/s in "
                           f"{elapsed * 1e3:.1f} ms ({math.sqrt(d2) / elapsed:.0f} rad/s^2, beyond "
                           f"{L.gyro_rate_max:.0f} rad/s^2) for {self.n_gyro_rate} samples")
            # NaN: neither passes nor counts

        # accelerometer magnitude
        ax, ay, az = imu.linear_acceleration.tolist()
        a2 = ax * ax + ay * ay + az * az
        if a2 > self._accel2:
            self.n_accel += 1
            if self.n_accel >= n and msg is None:
                msg = (f"implausible accelerometer: |linear_acceleration| is {math.sqrt(a2):.1f} m/s^2, "
                       f"beyond {L.accel_max:.1f} m/s^2 for {self.n_accel} samples")
        else:
            self.n_accel = 0

        # joint temperature (max over a list: a third of ndarray.max's cost on 12 values)
        temp = js.temperature
        hot = False
        if not max(temp.tolist()) <= L.temperature_max:  # hot, or a NaN first: look properly
            h = self._hot
            np.greater(temp, L.temperature_max, out=h)
            hot = bool(h.any())
        if hot:
            self.n_temp += 1
            if self.n_temp >= n and msg is None:
                j = int(h.argmax())
                msg = (f"over-temperature: {self._name(j)} at {float(temp[j]):.1f} degC, above "
                       f"{L.temperature_max:.1f} degC for {self.n_temp} samples")
        else:
            self.n_temp = 0
        return msg
