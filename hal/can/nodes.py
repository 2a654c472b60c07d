"""Sensor nodes on the CAN buses: the IMU node and the load-cell nodes (layouts this project defines).

All little-endian (Intel), standard 11-bit ids, described in ``footfall.dbc`` beside this file.

IMU node (on ``CanConfig.imu_bus``), ids ``imu_base_id + k``::

    +0 IMU_Quat   8 bytes  x, y, z, w     int16, 1/32767
    +1 IMU_Gyro   8 bytes  wx, wy, wz     int16, 0.001 rad/s   counter u8, status u8
    +2 IMU_Accel  8 bytes  ax, ay, az     int16, 0.004 m/s^2   counter u8, status u8

The node sends one of the three per 1 ms cycle, in the order of ``CanConfig.imu_schedule``
(each quantity at 333 Hz by default): three 8-byte frames a millisecond would push the bus that
also carries three MIT motors past 100 % (see DESIGN.md, "CAN bus budget").

Load-cell node of leg ``k`` (on that leg's bus), id ``loadcell_base_id + k``::

    LoadCell_k    4 bytes  force int16, 0.1 N (foot force along the cell axis)
                           counter u8, status u8

status: 0 ok, non-zero = device fault (bit 0 saturated, bit 1 sensor fault).
"""
from __future__ import annotations

import struct

import numpy as np

QUAT_SCALE = 1.0 / 32767.0
GYRO_SCALE = 0.001
ACCEL_SCALE = 0.004
FORCE_SCALE = 0.1

IMU_QUAT, IMU_GYRO, IMU_ACCEL = 0, 1, 2
IMU_KINDS = {"quat": IMU_QUAT, "gyro": IMU_GYRO, "accel": IMU_ACCEL}
IMU_DLC = 8
LOADCELL_DLC = 4

_q = struct.Struct("<4h")
_v = struct.Struct("<3hBB")
_f = struct.Struct("<hBB")

_I16 = 32767


def _i16(x: float) -> int:
    x = int(round(x))
    return -_I16 if x < -_I16 else (_I16 if x > _I16 else x)


def pack_quat(q) -> bytes:
    return _q.pack(*(_i16(float(c) / QUAT_SCALE) for c in q))


def pack_gyro(w, counter: int = 0, status: int = 0) -> bytes:
    return _v.pack(*(_i16(float(c) / GYRO_SCALE) for c in w), counter & 0xFF, status & 0xFF)


def pack_accel(a, counter: int = 0, status: int = 0) -> bytes:
    return _v.pack(*(_i16(float(c) / ACCEL_SCALE) for c in a), counter & 0xFF, status & 0xFF)


def pack_force(f: float, counter: int = 0, status: int = 0) -> bytes:
    raw = f / FORCE_SCALE
    if abs(raw) > _I16:
        status |= 1
    return _f.pack(_i16(raw), counter & 0xFF, status & 0xFF)


def unpack_quat(data, out: np.ndarray) -> None:
    x, y, z, w = _q.unpack_from(data)
    out[0], out[1], out[2], out[3] = x * QUAT_SCALE, y * QUAT_SCALE, z * QUAT_SCALE, w * QUAT_SCALE
    n = float(np.sqrt(out @ out))
    if n > 0.5:
        out /= n


def unpack_vec3(data, scale: float, out: np.ndarray) -> tuple:
    x, y, z, counter, status = _v.unpack_from(data)
    out[0], out[1], out[2] = x * scale, y * scale, z * scale
    return counter, status


def unpack_force(data) -> tuple:
    """(force [N], counter, status)."""
    f, counter, status = _f.unpack_from(data)
    return f * FORCE_SCALE, counter, status
