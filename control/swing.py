"""Swing-leg trajectories: lift, move, lower; outward when stepping onto high ground.

The foot rises to an apex ``clearance`` above the higher of its two end points during the first
40 % of the swing, travels horizontally during 20-80 %, and comes down during the last 40 %,
each part a minimum-jerk blend. When ``outward`` is non-zero the foot also swings sideways away
from the body by that much at mid-swing (the paper's outward swing for targets higher than
10 % of the leg length), which keeps the knee clear of the obstacle's edge.
"""
from __future__ import annotations

import numpy as np


def minjerk(s: float) -> float:
    s = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def minjerk_d(s: float) -> float:
    if s <= 0.0 or s >= 1.0:
        return 0.0
    return 30.0 * s * s * (1.0 - s) * (1.0 - s)


def swing_duration(distance: float, t_min: float, speed: float) -> float:
    """Short motions get less time: t_min plus the horizontal distance at ``speed``."""
    return t_min + distance / speed


def swing_point(p0: np.ndarray, p1: np.ndarray, s: float, clearance: float, outward: float = 0.0,
                side: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Foot position and d(position)/ds at phase s in [0, 1]. ``side`` is +1 for left legs, -1 right."""
    apex = max(p0[2], p1[2]) + clearance
    h = (s - 0.2) / 0.6
    sh, dsh = minjerk(h), minjerk_d(h) / 0.6
    pos = np.empty(3)
    vel = np.empty(3)
    pos[0:2] = p0[0:2] + (p1[0:2] - p0[0:2]) * sh
    vel[0:2] = (p1[0:2] - p0[0:2]) * dsh
    if s < 0.4:
        a = s / 0.4
        pos[2] = p0[2] + (apex - p0[2]) * minjerk(a)
        vel[2] = (apex - p0[2]) * minjerk_d(a) / 0.4
    elif s < 0.6:
        pos[2], vel[2] = apex, 0.0
    else:
        a = (s - 0.6) / 0.4
        pos[2] = apex + (p1[2] - apex) * minjerk(a)
        vel[2] = (p1[2] - apex) * minjerk_d(a) / 0.4
    if outward:
        pos[1] += side * outward * np.sin(np.pi * min(max(s, 0.0), 1.0))
        vel[1] += side * outward * np.pi * np.cos(np.pi * min(max(s, 0.0), 1.0))
    return pos, vel
