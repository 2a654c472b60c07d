"""Body pose finder (Winkler et al., HyQ, section III.E).

Before every swing an intermediate (body-shift) state moves the CoG into the support triangle
of the three stance feet, shrunk by a safety margin. The CoG target lies between the triangle's
centre and the mean of the next stance's feet (``alpha`` of the way: less backward motion); where
that point is outside the shrunk triangle the finder re-plans more conservatively (smaller
``alpha``, then the triangle's incentre, the point furthest from all edges); among the points
that fit, one that keeps every foot within ``reach`` of its nominal foothold is preferred. The
body height is the feet's mean height plus the robot's body height (the planner takes the lower
of the stance before and after the swing, so the body lowers before a step down); the pitch follows the front/hind height
difference, the roll the left/right one, the yaw the hind-to-front direction of the feet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.types import BodyPose

LEFT, RIGHT, FRONT, HIND = (0, 2), (1, 3), (0, 1), (2, 3)


@dataclass
class BodyPoseParams:
    margin: float | None = None  # safety margin [m]; None: see margin_width
    margin_width: float = 0.21  # None margin: max(gait.stability_margin, this * stance half width)
    reach: float | None = 0.25  # preferred max foot excursion from its nominal foothold [m]
    alphas: tuple = (0.5, 0.35, 0.2, 0.0)  # from triangle centre towards the next stance's mean
    max_tilt: float = 0.35  # |roll|, |pitch| clamp [rad]
    com_offset: tuple = (0.0, 0.0)  # CoG minus base origin, base frame x, y [m]


def edge_distances(tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance of ``p`` (2,) to the three edges of ``tri`` (3, 2); > 0 inside."""
    a, b, c = tri
    area2 = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    sgn = 1.0 if area2 >= 0 else -1.0
    out = np.empty(3)
    for n, (u, v) in enumerate(((a, b), (b, c), (c, a))):
        e = v - u
        L = math.hypot(e[0], e[1])
        if L < 1e-12:
            out[n] = -math.inf
            continue
        out[n] = sgn * (e[0] * (p[1] - u[1]) - e[1] * (p[0] - u[0])) / L
    return out


def support_margin(tri: np.ndarray, p: np.ndarray) -> float:
    """Distance of ``p`` inside the triangle (negative: outside)."""
    return float(edge_distances(tri, p).min())


def _margins(tri: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Vectorised :func:`support_margin` of points (n, 2)."""
    a, b, c = tri
    sgn = 1.0 if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) >= 0 else -1.0
    u = np.array([a, b, c])
    e = np.array([b - a, c - b, a - c])
    L = np.linalg.norm(e, axis=1)
    L = np.where(L < 1e-12, np.nan, L)
    d = sgn * (e[None, :, 0] * (pts[:, None, 1] - u[None, :, 1])
               - e[None, :, 1] * (pts[:, None, 0] - u[None, :, 0])) / L[None, :]
    return np.nan_to_num(d, nan=-np.inf).min(axis=1)


def incentre(tri: np.ndarray) -> np.ndarray:
    a, b, c = tri
    la, lb, lc = np.linalg.norm(b - c), np.linalg.norm(c - a), np.linalg.norm(a - b)
    s = la + lb + lc
    if s < 1e-12:
        return a.copy()
    return (la * a + lb * b + lc * c) / s


def shift_target(stance: np.ndarray, swing_leg: int, next_stance: np.ndarray, margin: float,
                 alphas=(0.5, 0.35, 0.2, 0.0), stance_xy: np.ndarray | None = None,
                 reach: float | None = None) -> tuple[np.ndarray, float, bool]:
    """CoG (x, y) for the shift before ``swing_leg`` swings; (point, its margin, fits).

    Candidates lie from the triangle's centre towards the next stance's mean (``alphas`` in
    order of preference), then the incentre. With ``stance_xy`` (nominal footholds, base frame)
    and ``reach``, a candidate that keeps every foot -- the swing target included -- within
    ``reach`` of its nominal foothold is preferred; where none does, the one that fits the
    margin with the least excursion is taken (further forward or back along the same line).
    """
    tri = stance[[m for m in range(4) if m != swing_leg], :2]
    centre = tri.mean(axis=0)
    goal = next_stance[:, :2].mean(axis=0)
    cands = [centre + a * (goal - centre) for a in alphas]
    if stance_xy is not None and reach is not None:
        cands += [centre + a * (goal - centre) for a in (0.65, 0.8, 1.0, 1.2)]
    cands.append(incentre(tri))
    cands = np.array(cands)
    margins = _margins(tri, cands)
    if stance_xy is None or reach is None:
        ok = np.flatnonzero(margins >= margin)
        k = int(ok[0]) if ok.size else len(cands) - 1
        return cands[k].copy(), float(margins[k]), bool(margins[k] >= margin)
    feet = np.vstack([stance[:, :2], next_stance[swing_leg, :2]])
    legs = [0, 1, 2, 3, swing_leg]
    keep = list(range(5))  # the swing foot's start and target must both be in reach
    d = next_stance[[0, 1], :2].mean(axis=0) - next_stance[[2, 3], :2].mean(axis=0)
    yaw = math.atan2(d[1], d[0])
    c, s = math.cos(yaw), math.sin(yaw)
    nom = np.asarray(stance_xy, float)[legs] @ np.array([[c, -s], [s, c]]).T
    exc = np.linalg.norm(feet[keep][None] - (cands[:, None, :] + nom[keep][None]), axis=2).max(axis=1)
    ok = margins >= margin
    if ok.any():
        first = np.flatnonzero(ok & (exc <= reach))
        k = int(first[0]) if first.size else int(np.flatnonzero(ok)[np.argmin(exc[ok])])
        return cands[k].copy(), float(margins[k]), True
    return cands[-1].copy(), float(margins[-1]), False


def body_pose(stance: np.ndarray, cog_xy: np.ndarray, body_height: float, max_tilt: float = 0.35,
              com_offset=(0.0, 0.0)) -> BodyPose:
    """Base pose whose CoG projects on ``cog_xy``, height and attitude from the feet."""
    z = stance[:, 2]
    front, hind = stance[list(FRONT)].mean(axis=0), stance[list(HIND)].mean(axis=0)
    left, right = stance[list(LEFT)].mean(axis=0), stance[list(RIGHT)].mean(axis=0)
    d = front[:2] - hind[:2]
    yaw = math.atan2(d[1], d[0])
    length = max(1e-3, math.hypot(d[0], d[1]))
    w = left[:2] - right[:2]
    width = max(1e-3, math.hypot(w[0], w[1]))
    pitch = -math.atan2(front[2] - hind[2], length)  # nose up (front higher) is negative pitch
    roll = math.atan2(left[2] - right[2], width)
    pitch = min(max(pitch, -max_tilt), max_tilt)
    roll = min(max(roll, -max_tilt), max_tilt)
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy = com_offset
    pos = np.array([cog_xy[0] - (c * ox - s * oy), cog_xy[1] - (s * ox + c * oy),
                    float(z.mean()) + body_height])
    return BodyPose(pos, np.array([roll, pitch, yaw]))
