"""A built-in statically stable crawl for flat ground, so the robot walks before any planner.

Before each swing an intermediate body-shift state moves the CoG into the support triangle of
the three other feet, shrunk by a safety margin, at a point between the triangle's centre and
the mean of the next stance (as the paper's body pose finder does); then the leg swings by the
step length. Legs follow the configured sequence (default RH, RF, LH, LF).
"""
from __future__ import annotations

import numpy as np

from footfall.hal.types import BodyPose, Plan, State

from .swing import swing_duration


def _cross2(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def shrink_triangle(tri: np.ndarray, margin: float) -> np.ndarray:
    """Move each edge of a 2D triangle inward by ``margin`` (returns the smaller triangle)."""
    tri = np.asarray(tri, dtype=float)[:, :2]
    c = tri.mean(axis=0)
    # inradius: area / semiperimeter; scale about the incentre keeps edges parallel
    a = np.linalg.norm(tri[1] - tri[2])
    b = np.linalg.norm(tri[0] - tri[2])
    cc = np.linalg.norm(tri[0] - tri[1])
    per = a + b + cc
    area = 0.5 * abs(_cross2(tri[1] - tri[0], tri[2] - tri[0]))
    if per == 0 or area == 0:
        return np.repeat(c[None], 3, axis=0)
    inc = (a * tri[0] + b * tri[1] + cc * tri[2]) / per
    r = 2 * area / per
    k = max(0.0, (r - margin) / r)
    return inc + (tri - inc) * k


def inside_triangle(p: np.ndarray, tri: np.ndarray, margin: float = 0.0) -> bool:
    """Whether the 2D point ``p`` lies at least ``margin`` inside the triangle."""
    t = tri[:, :2]
    sign = np.sign(_cross2(t[1] - t[0], t[2] - t[0]))
    for i in range(3):
        a, b = t[i], t[(i + 1) % 3]
        e = b - a
        d = sign * _cross2(e, p[:2] - a) / np.linalg.norm(e)
        if d < margin - 1e-9:
            return False
    return True


def closest_in_triangle(p: np.ndarray, tri: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Walk from ``p`` toward ``toward`` (inside ``tri``) until inside: bisection on the segment."""
    if inside_triangle(p, tri):
        return p.copy()
    lo, hi = 0.0, 1.0  # fraction of the way toward ``toward``
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if inside_triangle(p + (toward - p) * mid, tri):
            hi = mid
        else:
            lo = mid
    return p + (toward - p) * hi


def support_cog(feet: np.ndarray, swing: int, next_feet: np.ndarray, margin: float, blend: float = 0.5) -> np.ndarray:
    """CoG (x, y) for the shift before swinging ``swing``: between the triangle centre and the next stance's mean."""
    tri = np.delete(feet, swing, axis=0)[:, :2]
    small = shrink_triangle(tri, margin)
    centre = small.mean(axis=0)
    target = centre + blend * (next_feet[:, :2].mean(axis=0) - centre)
    return closest_in_triangle(target, small, centre)


def crawl_plan(start_feet: np.ndarray, start_body: BodyPose, goal_xy: np.ndarray, nominal: np.ndarray,
               gait, body_height: float, max_steps: int = 400) -> Plan:
    """States from the start stance to a stance centred on ``goal_xy`` (flat ground, yaw 0).

    ``nominal`` (4, 2) are the footholds relative to the CoG; ``gait`` a GaitConfig.
    """
    feet = np.array(start_feet, dtype=float)
    body = start_body.copy()
    states = [State(feet.copy(), body.copy(), None, 0.0)]
    goal = np.asarray(goal_xy, dtype=float)
    final = np.zeros((4, 3))
    final[:, :2] = goal + nominal
    final[:, 2] = feet[:, 2]
    seq = gait.sequence_idx
    k = 0
    idle = 0
    while len(states) < max_steps and idle < 4:
        leg = seq[k % 4]
        k += 1
        delta = final[leg, :2] - feet[leg, :2]
        dist = float(np.linalg.norm(delta))
        if dist < 0.02:
            idle += 1
            continue
        idle = 0
        step = delta if dist <= gait.step_length else delta / dist * gait.step_length
        nxt = feet.copy()
        nxt[leg, :2] += step
        cog = support_cog(feet, leg, nxt, gait.stability_margin)
        shift = float(np.linalg.norm(cog - body.position[:2]))
        body = BodyPose(np.array([cog[0], cog[1], body.position[2]]), body.rpy.copy())
        states.append(State(feet.copy(), body.copy(), None, max(gait.shift_time, shift / 0.25)))
        swing_t = swing_duration(float(np.linalg.norm(step)), gait.swing_time_min, gait.swing_speed)
        feet = nxt
        states.append(State(feet.copy(), body.copy(), leg, swing_t, clearance=gait.swing_height))
    centre = feet[:, :2].mean(axis=0)
    body = BodyPose(np.array([centre[0], centre[1], body.position[2]]), body.rpy.copy())
    states.append(State(feet.copy(), body, None, max(gait.shift_time, 0.8)))
    return Plan(states, goal=goal)
