"""The HAL edge's checks, compiled (``RobotInterface``): a JointCommand's five arrays tested for
non-finite values and clamped to the joint limits in one call, in place (``write``); a
SensorFrame's readings tested for non-finite values and its joint angles against the limits
(``read``). The messages that name what failed are made in Python, from these codes."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _clamp(x, lo, hi):
    for i in range(x.shape[0]):
        v = x[i]
        if v < lo[i]:
            v = lo[i]
        if v > hi[i]:
            v = hi[i]
        x[i] = v


_A = "float64[::1]"


@njit(f"int64({_A}, {_A}, {_A}, {_A}, {_A}, float64[:, ::1], float64[:, ::1])", cache=True)
def check_and_clamp(q, dq, kp, kd, tau, lo, hi) -> int:
    """-1 after clamping every field f to ``[lo[f], hi[f]]`` (rows q, dq, kp, kd, tau); or, and then
    nothing is clamped, the field index * n + the joint of the first non-finite value. Writable
    contiguous float64 arrays only (compiled for exactly those: anything else is a TypeError)."""
    n = q.shape[0]
    f = 0
    for x in (q, dq, kp, kd, tau):
        for i in range(n):
            if not np.isfinite(x[i]):
                return f * n + i
        f += 1
    _clamp(q, lo[0], hi[0])
    _clamp(dq, lo[1], hi[1])
    _clamp(kp, lo[2], hi[2])
    _clamp(kd, lo[3], hi[3])
    _clamp(tau, lo[4], hi[4])
    return -1


FRAME_OK, FRAME_NONFINITE, FRAME_JOINT_OUT = 0, 1, 2  # frame_code: FRAME_JOINT_OUT + the joint


@njit(f"int64({_A}, {_A}, {_A}, {_A}, {_A}, {_A}, {_A}, {_A})", cache=True)
def frame_code(q, dq, tau, quat, gyro, accel, q_lo, q_hi) -> int:
    """FRAME_NONFINITE for a NaN or Inf in joint q, dq, tau or the IMU's three vectors; else
    FRAME_JOINT_OUT + j for the first joint j outside ``[q_lo[j], q_hi[j]]``; else FRAME_OK."""
    for x in (q, dq, tau, quat, gyro, accel):
        for i in range(x.shape[0]):
            if not np.isfinite(x[i]):
                return FRAME_NONFINITE
    for j in range(q.shape[0]):
        if q[j] < q_lo[j] or q[j] > q_hi[j]:
            return FRAME_JOINT_OUT + j
    return FRAME_OK


def warm_up() -> None:
    """Compile (or load) the kernels before a loop needs them."""
    z = np.zeros(1)
    check_and_clamp(z, z.copy(), z.copy(), z.copy(), z.copy(), np.zeros((5, 1)), np.zeros((5, 1)))
    frame_code(z, z, z, z, z, z, z, z)
