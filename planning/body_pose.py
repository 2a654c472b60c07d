"""Body pose finder (Winkler et al., HyQ, section III.E).

Before every swing an intermediate (body-shift) state moves the CoG into the support triangle
of the three stance feet, shrunk by a safety margin. The CoG target lies between the triangle's
centre and the mean of the next stance's feet (``alpha`` of the way: less backward motion); where
that point is outside the shrunk triangle the finder re-plans more conservatively (smaller
``alpha``, then the triangle's incentre, the point furthest from all edges); among the points
that fit, one that keeps every foot within ``reach`` of its nominal foothold is preferred. The
body height is the feet's mean height plus the robot's body height (the planner takes the lower
of the stance before and after the swing, so the body lowers before a step down); the pitch follows the front/hind height
difference, the roll the left/right one (both clamped at ``max_tilt``; going down feet that slope
more than ``max_tilt + STEEP``, steep stairs, the body is lowered by what the front legs would
otherwise have to reach beyond that), the
yaw the hind-to-front direction of the feet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.types import BodyPose

LEFT, RIGHT, FRONT, HIND = (0, 2), (1, 3), (0, 1), (2, 3)
STEEP = 0.05  # feet sloping more than max_tilt + STEEP lower the body [rad] (two pallets: up to 0.38)


@dataclass
class BodyPoseParams:
    margin: float | None = None  # safety margin [m]; None: see margin_width
    margin_width: float = 0.21  # None margin: max(gait.stability_margin, this * stance half width)
    reach: float | None = 0.25  # preferred max foot excursion from its nominal foothold [m]
    alphas: tuple = (0.5, 0.35, 0.2, 0.0)  # from triangle centre towards the next stance's mean
    max_tilt: float = 0.35  # |roll|, |pitch| clamp [rad]
    # on sloped ground (ramps: a quarter or more of the ground between the feet slopes more than
    # slope_min, planner.on_slope) the clamp is slope_tilt; None: the robot's [planning]
    # slope_tilt, else none. HyQ (0.2): its tall body pitched with a 20 degree ramp (0.35 rad)
    # tipped over backwards at its foot (0.50 rad); at 0.2 it climbs. Pegasus walks ramps at
    # max_tilt (at 0.2 its EKF diverged on the way down). Stairs, pallets and stones have level
    # treads: the clamp stays max_tilt there
    slope_tilt: float | None = None
    slope_min: float = 0.15  # [rad]
    # kinematic reachability (closed-form IK, planning.kinematics): a shift whose body leaves a
    # joint of a stance foot or of the swing target closer than this to its limit [rad] is
    # re-planned (other CoG points in the shrunk triangle, a lower or higher body); None: off
    joint_margin: float | None = 0.05
    height_steps: tuple = (0.0, -0.03, 0.03, -0.06)  # body height variants tried for reach [m]
    # body pitch variants tried for reach [rad], positive nose down (clamped at max_tilt): a front
    # foot one step down that no level-ish body reaches (HyQ: the front hips 0.75 m above it)
    pitch_steps: tuple = (0.0,)
    # shank clearance over a step down: a front leg (knee pointing back) whose foot stands more
    # than shank_step below the hind feet has its shank leaning back over the edge behind it;
    # a body that leans it more than shank_lean [rad] from the vertical is re-planned like one
    # short of joint margin (planner._reach_arrays: further forward, higher). None: the robot's
    # [planning] shank_lean, else off. HyQ's shanks lean 0.80 rad at its nominal stance: one
    # step (15 cm) down they came down on the edge, lifting the front feet
    shank_lean: float | None = None
    shank_step: float = 0.08  # [m]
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


_EXTRA_ALPHAS = (0.65, 0.8, 1.0, 1.2)


def shift_target(stance: np.ndarray, swing_leg: int, next_stance: np.ndarray, margin: float,
                 alphas=(0.5, 0.35, 0.2, 0.0), stance_xy: np.ndarray | None = None,
                 reach: float | None = None) -> tuple[np.ndarray, float, bool]:
    """CoG (x, y) for the shift before ``swing_leg`` swings; (point, its margin, fits).

    Candidates lie from the triangle's centre towards the next stance's mean (``alphas`` in
    order of preference), then the incentre. With ``stance_xy`` (nominal footholds, base frame)
    and ``reach``, a candidate that keeps every foot -- the swing target included -- within
    ``reach`` of its nominal foothold is preferred; where none does, the one that fits the
    margin with the least excursion is taken (further forward or back along the same line).

    Plain-float arithmetic: a dozen candidates and three edges, run several times per re-plan
    (inside one 250 Hz tick), where numpy's per-call cost would dominate.
    """
    st = np.asarray(stance, float)[:, :2].tolist()
    nx = np.asarray(next_stance, float)[:, :2].tolist()
    tri = [st[m] for m in range(4) if m != swing_leg]
    (ax, ay), (bx, by), (cx, cy) = tri
    ox, oy = (ax + bx + cx) / 3.0, (ay + by + cy) / 3.0
    gx, gy = sum(p[0] for p in nx) / 4.0, sum(p[1] for p in nx) / 4.0
    use_reach = stance_xy is not None and reach is not None
    al = tuple(alphas) + (_EXTRA_ALPHAS if use_reach else ())
    cands = [(ox + a * (gx - ox), oy + a * (gy - oy)) for a in al]
    la, lb, lc = math.hypot(bx - cx, by - cy), math.hypot(cx - ax, cy - ay), math.hypot(ax - bx, ay - by)
    per = la + lb + lc
    cands.append(((la * ax + lb * bx + lc * cx) / per, (la * ay + lb * by + lc * cy) / per) if per > 1e-12
                 else (ax, ay))
    # signed distances to the three edges (> 0 inside)
    sgn = 1.0 if (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) >= 0 else -1.0
    edges = []
    for (ux, uy), (vx, vy) in (((ax, ay), (bx, by)), ((bx, by), (cx, cy)), ((cx, cy), (ax, ay))):
        ex, ey = vx - ux, vy - uy
        L = math.hypot(ex, ey)
        edges.append(None if L < 1e-12 else (ux, uy, sgn * ex / L, sgn * ey / L))

    def fit(px, py):
        m = math.inf
        for e in edges:
            if e is None:
                return -math.inf
            d = e[2] * (py - e[1]) - e[3] * (px - e[0])
            if d < m:
                m = d
        return m

    margins = [fit(px, py) for px, py in cands]
    if not use_reach:
        k = next((i for i, m in enumerate(margins) if m >= margin), len(cands) - 1)
        return np.array(cands[k]), float(margins[k]), bool(margins[k] >= margin)
    if not any(m >= margin for m in margins):
        return np.array(cands[-1]), float(margins[-1]), False
    dx = 0.5 * (nx[0][0] + nx[1][0] - nx[2][0] - nx[3][0])
    dy = 0.5 * (nx[0][1] + nx[1][1] - nx[2][1] - nx[3][1])
    yaw = math.atan2(dy, dx)
    c, s = math.cos(yaw), math.sin(yaw)
    nom = np.asarray(stance_xy, float).tolist()
    rel = []  # each foot minus its nominal offset: where that foot alone would put the CoG
    for leg, (fx, fy) in zip((0, 1, 2, 3, swing_leg), st + [nx[swing_leg]]):
        qx, qy = nom[leg]
        rel.append((fx - (c * qx - s * qy), fy - (s * qx + c * qy)))
    best, best_exc = -1, math.inf
    for i, ((px, py), m) in enumerate(zip(cands, margins)):
        if m < margin:
            continue
        exc = max(math.hypot(rx - px, ry - py) for rx, ry in rel)
        if exc <= reach:
            return np.array(cands[i]), float(m), True
        if exc < best_exc:
            best, best_exc = i, exc
    return np.array(cands[best]), float(margins[best]), True


def body_pose(stance: np.ndarray, cog_xy: np.ndarray, body_height: float, max_tilt: float = 0.35,
              com_offset=(0.0, 0.0)) -> BodyPose:
    """Base pose whose CoG projects on ``cog_xy``, height and attitude from the feet."""
    # scalar arithmetic: this runs several times per re-plan, where numpy's per-call cost dominates
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = np.asarray(stance, float).tolist()
    dx, dy = 0.5 * (x0 + x1 - x2 - x3), 0.5 * (y0 + y1 - y2 - y3)  # hind -> front (LF RF vs LH RH)
    wx, wy = 0.5 * (x0 + x2 - x1 - x3), 0.5 * (y0 + y2 - y1 - y3)  # right -> left (LF LH vs RF RH)
    yaw = math.atan2(dy, dx)
    length = max(1e-3, math.hypot(dx, dy))
    width = max(1e-3, math.hypot(wx, wy))
    pitch = -math.atan2(0.5 * (z0 + z1 - z2 - z3), length)  # nose up (front higher) is negative pitch
    roll = math.atan2(0.5 * (z0 + z2 - z1 - z3), width)
    # where the feet slope well beyond what the body may tilt (steep stairs), the front legs would
    # reach down by the difference: the body comes down by what is beyond max_tilt + STEEP
    # -- on the way down only (front feet lower: pitch > 0): going up, the folded front legs
    # would fold further (HyQ fell on the first 15 cm steps so)
    steep = max_tilt + STEEP
    lower = 0.5 * length * (math.tan(pitch) - math.tan(steep)) if pitch > steep else 0.0
    pitch = min(max(pitch, -max_tilt), max_tilt)
    roll = min(max(roll, -max_tilt), max_tilt)
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy = com_offset
    cx, cy = float(cog_xy[0]), float(cog_xy[1])
    pos = np.array([cx - (c * ox - s * oy), cy - (s * ox + c * oy),
                    0.25 * (z0 + z1 + z2 + z3) + body_height - lower])
    return BodyPose(pos, np.array([roll, pitch, yaw]))


def reach_candidates(stance: np.ndarray, swing_leg: int, next_stance: np.ndarray,
                     alphas=np.linspace(-0.2, 1.2, 15)) -> tuple[np.ndarray, np.ndarray]:
    """CoG points for a shift when reach decides: along the centre -> next-stance-mean line and
    from there halfway to the incentre; (points (n, 2), their margins in the triangle (n,))."""
    stance = np.asarray(stance, float)
    tri = stance[[m for m in range(4) if m != swing_leg], :2]
    centre = tri.mean(axis=0)
    goal = np.asarray(next_stance, float)[:, :2].mean(axis=0)
    line = centre + np.asarray(alphas, float)[:, None] * (goal - centre)
    inc = incentre(tri)
    pts = np.vstack([line, 0.5 * (line + inc), inc[None]])
    return pts, _margins(tri, pts)
