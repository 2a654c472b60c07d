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

Per tick the sustained checks are one compiled call (``_check``) that counts and returns the
code of a violation; its message is made in Python.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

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
        self._gyro2 = limits.gyro_max ** 2
        self._accel2 = limits.accel_max ** 2
        self._ci = np.zeros(8, dtype=np.int64)
        self._cf = np.zeros(3)
        self._info = np.zeros(2)
        z = np.zeros(thr.shape)  # compile (or load) the check now, not at the first frame
        _check(z, self._inv_dq, np.zeros(3), np.zeros(3), z, 0, self._ci, self._cf, 1.0, 1.0, 1.0, 1.0, 1.0, 1, 1,
               self._info)
        self.reset()

    def reset(self) -> None:
        """Forget the history (counters and the gyro reference), as after ``clear_faults()``."""
        self._ci[:] = 0  # counters, whether there is a reference, its stamp, samples since it
        self._cf[:] = 0.0  # (gx, gy, gz) of the last sample that passed the rate check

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

        Meant for finite frames (ask :meth:`nonfinite` first): a NaN compares as no violation.
        The counting is :func:`_check` (compiled); the message is made here."""
        L = self.limits
        js, imu = frame.joints, frame.imu
        info = self._info
        code = _check(js.dq, self._inv_dq, imu.angular_velocity, imu.linear_acceleration, js.temperature,
                      frame.stamp_ns, self._ci, self._cf, self._gyro2, self._accel2, L.gyro_rate_max, L.dt_s,
                      L.temperature_max, L.n_samples, L.dq_samples, info)
        if code == _OK:
            return None
        ci = self._ci
        if code == _DQ:
            j = int(info[0])
            return (f"implausible joint velocity: dq of {self._name(j)} is {float(js.dq[j]):.2f} rad/s, "
                    f"beyond {self.dq_threshold[j]:.2f} rad/s for {ci[_N_DQ]} samples")
        if code == _GYRO:
            return (f"implausible gyro: |angular_velocity| is {info[0]:.2f} rad/s, beyond "
                    f"{L.gyro_max:.2f} rad/s for {ci[_N_GYRO]} samples")
        if code == _RATE:
            d, elapsed = info[0], info[1]
            return (f"implausible gyro rate: angular velocity changed {d:.2f} rad/s in "
                    f"{elapsed * 1e3:.1f} ms ({d / elapsed:.0f} rad/s^2, beyond "
                    f"{L.gyro_rate_max:.0f} rad/s^2) for {ci[_N_RATE]} samples")
        if code == _ACCEL:
            return (f"implausible accelerometer: |linear_acceleration| is {info[0]:.1f} m/s^2, "
                    f"beyond {L.accel_max:.1f} m/s^2 for {ci[_N_ACCEL]} samples")
        j = int(info[0])
        return (f"over-temperature: {self._name(j)} at {float(js.temperature[j]):.1f} degC, above "
                f"{L.temperature_max:.1f} degC for {ci[_N_TEMP]} samples")

    # the counters, by name (the compiled check keeps them in _ci)
    n_dq = property(lambda self: int(self._ci[_N_DQ]))
    n_gyro = property(lambda self: int(self._ci[_N_GYRO]))
    n_gyro_rate = property(lambda self: int(self._ci[_N_RATE]))
    n_accel = property(lambda self: int(self._ci[_N_ACCEL]))
    n_temp = property(lambda self: int(self._ci[_N_TEMP]))


# _check's codes (the first violation held long enough, in this order) and its state
_OK, _DQ, _GYRO, _RATE, _ACCEL, _TEMP = range(6)
_N_DQ, _N_GYRO, _N_RATE, _N_ACCEL, _N_TEMP, _HAS_REF, _REF_NS, _SINCE_REF = range(8)


@njit(cache=True)
def _held(violates, ci, k, n, code, mine, info, figure) -> int:
    """Counter ``ci[k]`` of consecutive violations; ``mine`` once it reaches ``n`` (the first code wins)."""
    if not violates:
        ci[k] = 0
        return code
    ci[k] += 1
    if ci[k] >= n and code == _OK:
        info[0] = figure
        return mine
    return code


@njit(cache=True)
def _check(dq, inv_dq, gyro, accel, temp, stamp, ci, cf, gyro2, accel2, rate_max, dt_s, temp_max, n, dq_n,
           info) -> int:
    """The sustained checks of one frame (see the module): counters in ``ci``, the gyro reference
    in ``cf``; returns the code of the first violation held long enough (``info``: its figures)."""
    code = _OK
    # joint velocity: sum((dq / thr)^2) <= 1 proves every |dq_j| <= thr_j (the usual case)
    s = 0.0
    for j in range(dq.shape[0]):
        b = dq[j] * inv_dq[j]
        s += b * b
    over = False
    if s > 1.0:
        jm, bm = 0, -1.0
        for j in range(dq.shape[0]):
            b = abs(dq[j] * inv_dq[j])
            if b > bm:
                jm, bm = j, b
        over = bm > 1.0
    if over:
        ci[_N_DQ] += 1
        if ci[_N_DQ] >= dq_n:
            code = _DQ
            info[0] = jm
    else:
        ci[_N_DQ] = 0
    gx, gy, gz = gyro[0], gyro[1], gyro[2]
    g2 = gx * gx + gy * gy + gz * gz
    code = _held(g2 > gyro2, ci, _N_GYRO, n, code, _GYRO, info, np.sqrt(g2))
    # gyro rate of change, against the last sample that passed
    if ci[_HAS_REF] == 0:
        if g2 == g2:  # not NaN
            cf[0], cf[1], cf[2] = gx, gy, gz
            ci[_HAS_REF], ci[_REF_NS], ci[_SINCE_REF] = 1, stamp, 0
        ci[_N_RATE] = 0
    else:
        ci[_SINCE_REF] += 1
        elapsed = max((stamp - ci[_REF_NS]) * 1e-9, ci[_SINCE_REF] * dt_s)
        dx, dy, dz = gx - cf[0], gy - cf[1], gz - cf[2]
        d2 = dx * dx + dy * dy + dz * dz
        allowed = rate_max * elapsed
        if d2 <= allowed * allowed:
            cf[0], cf[1], cf[2] = gx, gy, gz
            ci[_REF_NS], ci[_SINCE_REF] = stamp, 0
            ci[_N_RATE] = 0
        elif d2 > allowed * allowed:
            ci[_N_RATE] += 1
            if ci[_N_RATE] >= n and code == _OK:
                code = _RATE
                info[0], info[1] = np.sqrt(d2), elapsed
        # NaN: neither passes nor counts
    ax, ay, az = accel[0], accel[1], accel[2]
    a2 = ax * ax + ay * ay + az * az
    code = _held(a2 > accel2, ci, _N_ACCEL, n, code, _ACCEL, info, np.sqrt(a2))
    # joint temperature (a NaN reads as unknown, not hot)
    hot = -1
    for j in range(temp.shape[0]):
        if temp[j] > temp_max:
            hot = j
            break
    if hot >= 0:
        ci[_N_TEMP] += 1
        if ci[_N_TEMP] >= n and code == _OK:
            code = _TEMP
            info[0] = hot
    else:
        ci[_N_TEMP] = 0
    return code
