"""The MIT-mode firmware arithmetic for all motors at once, compiled: the bus manager's encode
of a cycle's commands and decode of its replies (hal/can/mit.py's ``Ranges``; the scalar
functions there are the reference, held equal bit for bit in tests/test_can_frames.py).

float32 throughout, in the firmware's order: clamp, subtract the minimum, multiply by
2^bits - 1, divide by the span, truncate."""
from __future__ import annotations

import numpy as np
from numba import njit

SHIFTS = (48, 36, 24, 12, 0)  # p 16 bits, v, kp, kd, t 12 bits each: one big-endian uint64


@njit(cache=True)
def _encode(x, lo, hi, full, span) -> int:
    """One float32 field: clamped to [lo, hi], then (x - lo) * full / span, truncated."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return np.int64((x - lo) * full / span)


@njit(cache=True)
def pack_commands(X, lo, hi, full, span, out) -> int:
    """X: (5, n) float32 field values (p, v, kp, kd, t rows); out: n * 8 bytes. Returns -1, or
    the flat index (field * n + motor) of the first non-finite value (nothing packed then)."""
    n = X.shape[1]
    for f in range(5):
        for j in range(n):
            if not np.isfinite(X[f, j]):
                return f * n + j
    for j in range(n):
        w = np.uint64(0)
        for f in range(5):
            w |= np.uint64(_encode(X[f, j], lo[f, j], hi[f, j], full[f, 0], span[f, j])) << np.uint64(SHIFTS[f])
        for b in range(8):
            out[8 * j + b] = np.uint8((w >> np.uint64(56 - 8 * b)) & np.uint64(0xFF))
    return -1


@njit(cache=True)
def pack_joint_commands(q, dq, kp, kd, tau, direction, offset, X, lo, hi, full, span, out) -> int:
    """:func:`pack_commands` of joint-space commands: motor = direction * (joint - offset) for the
    position, direction * joint for the velocity and the torque (float64, then float32 into the
    (5, n) block ``X``, as numpy would); the gains as they are."""
    for j in range(q.shape[0]):
        d = direction[j]
        X[0, j] = (q[j] - offset[j]) * d
        X[1, j] = dq[j] * d
        X[2, j] = kp[j]
        X[3, j] = kd[j]
        X[4, j] = tau[j] * d
    return pack_commands(X, lo, hi, full, span, out)


@njit(cache=True)
def unpack_replies(raw, lo, full, span, p_out, v_out, t_out, temp_out, err_out, temp_offset) -> None:
    """raw: (n, 8) uint8 reply payloads (row j = joint j, cubemars layout; a "mit" reply's last
    two bytes unused); lo/full/span: (3, n) / (3, 1) / (3, n) float32 for p, v, t."""
    for j in range(raw.shape[0]):
        r = raw[j]
        pi = (np.uint32(r[1]) << 8) | np.uint32(r[2])
        vi = (np.uint32(r[3]) << 4) | (np.uint32(r[4]) >> 4)
        ti = ((np.uint32(r[4]) & 0xF) << 8) | np.uint32(r[5])
        p_out[j] = np.float32(pi) * span[0, j] / full[0, 0] + lo[0, j]
        v_out[j] = np.float32(vi) * span[1, j] / full[1, 0] + lo[1, j]
        t_out[j] = np.float32(ti) * span[2, j] / full[2, 0] + lo[2, j]
        temp_out[j] = float(r[6]) - temp_offset
        err_out[j] = r[7]


@njit(cache=True)
def pack_replies(ids, p, v, t, temp, err, lo, hi, full, span, temp_offset, out) -> int:
    """Motor side, every motor's reply row (cubemars layout) into ``out`` (n, 8) uint8: ids, err
    int64; p, v, t, temp float64 (p, v, t to float32, then as :func:`pack_commands`, clamped);
    lo/hi/span (3, n), full (3, 1) float32 for p, v, t. Returns -1, or the first non-finite
    value's index field * n + motor, fields in the order temperature (3), p (0), v (1), t (2):
    nothing is packed then."""
    n = p.shape[0]
    for j in range(n):
        if not np.isfinite(temp[j]):
            return 3 * n + j
    for f, x in enumerate((p, v, t)):
        for j in range(n):
            if not np.isfinite(x[j]):
                return f * n + j
    for j in range(n):
        pi = _encode(np.float32(p[j]), lo[0, j], hi[0, j], full[0, 0], span[0, j])
        vi = _encode(np.float32(v[j]), lo[1, j], hi[1, j], full[1, 0], span[1, j])
        ti = _encode(np.float32(t[j]), lo[2, j], hi[2, j], full[2, 0], span[2, j])
        out[j, 0] = np.uint8(ids[j] & 0xFF)
        out[j, 1] = np.uint8(pi >> 8)
        out[j, 2] = np.uint8(pi & 0xFF)
        out[j, 3] = np.uint8(vi >> 4)
        out[j, 4] = np.uint8(((vi & 0xF) << 4) | (ti >> 8))
        out[j, 5] = np.uint8(ti & 0xFF)
        c = np.rint(temp[j]) + temp_offset
        out[j, 6] = np.uint8(min(max(c, 0.0), 255.0))
        out[j, 7] = np.uint8(err[j] & 0xFF)
    return -1
