"""The HAL edge's command check, compiled: a JointCommand's five arrays tested for non-finite
values and clamped to the joint limits in one call, in place (``RobotInterface.write``)."""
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


def warm_up() -> None:
    """Compile (or load) the kernel before a loop needs it."""
    z = np.zeros(1)
    check_and_clamp(z, z.copy(), z.copy(), z.copy(), z.copy(), np.zeros((5, 1)), np.zeros((5, 1)))
