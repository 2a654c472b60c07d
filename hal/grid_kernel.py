"""The frame grid, compiled: a SensorFrame's numbers put on their grids (``grid``) in one call
(~1 µs), in place, at the HAL edge."""
from __future__ import annotations

import numpy as np
from numba import njit

from .grid import ACCEL, ANGLE, FORCE, GYRO, JOINT_RATE, QUATERNION, TEMPERATURE, TORQUE


@njit(cache=True)
def _snap_into(a, step):
    inv = 1.0 / step  # (a power of two: exact)
    for i in range(a.shape[0]):
        a[i] = np.rint(a[i] * inv) * step


@njit(cache=True)
def _snap_frame(q, dq, tau, temperature, quat, gyro, accel, loads):
    _snap_into(q, ANGLE)
    _snap_into(dq, JOINT_RATE)
    _snap_into(tau, TORQUE)
    _snap_into(temperature, TEMPERATURE)
    _snap_into(quat, QUATERNION)
    _snap_into(gyro, GYRO)
    _snap_into(accel, ACCEL)
    _snap_into(loads, FORCE)


def snap_frame(frame) -> None:
    """Put a SensorFrame's numbers on the frame grid, in place (its arrays: float64, 1-D)."""
    j, imu = frame.joints, frame.imu
    _snap_frame(j.q, j.dq, j.tau, j.temperature, imu.orientation, imu.angular_velocity,
                imu.linear_acceleration, frame.load_cells.values)


def warm_up() -> None:
    """Compile (or load) the kernel before a loop needs it."""
    z = np.zeros(1)
    _snap_frame(z, z, z, z, z, z, z, z)
