"""Small rotation helpers (quaternions x, y, z, w; roll-pitch-yaw as fixed-axis X-Y-Z)."""
from __future__ import annotations

import math

import numpy as np


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = q.tolist() if isinstance(q, np.ndarray) else q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rpy_to_matrix(rpy) -> np.ndarray:
    r, p, y = rpy.tolist() if isinstance(rpy, np.ndarray) else rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(R) -> np.ndarray:
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def quat_to_rpy(q) -> np.ndarray:
    return matrix_to_rpy(quat_to_matrix(q))


def rpy_to_quat(rpy) -> np.ndarray:
    r, p, y = (0.5 * a for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])


def skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_error(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking R to R_des (log map of R_des R^T)."""
    (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = (R_des @ R.T).tolist()
    c = max(-1.0, min(1.0, 0.5 * (e00 + e11 + e22 - 1.0)))
    angle = math.acos(c)
    k = 0.5 if angle < 1e-6 else angle / (2.0 * math.sin(angle))
    return np.array([k * (e21 - e12), k * (e02 - e20), k * (e10 - e01)])


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
