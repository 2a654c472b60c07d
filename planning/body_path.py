"""Body path planner (Winkler et al., HyQ, section III.C).

The body cost of a cell reflects how desirable it is for the CoG to be there:

    c_b = w21 * mean terrain cost around the four nominal footholds
        + w22 * distance from the straight start-goal line (goal deviation)
        + w23 * estimated roll/pitch from the mean heights under left/right and front/hind feet.

Cells where a nominal foothold falls off the map, or where the estimated height range between
the four foot areas exceeds ``max_step`` (a wall), are impassable -- unless the foot areas lie
on a slope the body can follow (stairs, a ramp: tilt at most ``max_slope``, no foot area with
a rise above ``max_step`` within ``rise_window``): a long stance spans two or three stair rises.
Gaps narrower than the robot's limit (:mod:`footfall.planning.gaps`) are no walls: the heights
are taken with them filled to their banks' level, and the footstep planner steps over them.
When no path is found the error names what blocks the straight line (a gap too wide, a step too
high) where it can. Dijkstra (scipy's C implementation) or A* (heapq, as an option) then finds
the cheapest 8-connected path from start to goal on a grid coarser than the height map
(``resolution``, 4 cm by default) for speed.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra as _cs_dijkstra

from footfall.hal.spatial import wrap_angle
from footfall.hal.types import HeightMap

from .gaps import GapMap, blocking_feature
from .terrain_cost import CostMap, _fill_nan


class PlanningError(ValueError):
    """A user-caused planning failure (goal off the map, unreachable goal): one clear message."""


class UnreachableError(PlanningError):
    """Valid input, but no plan: the message names the rule and the place that blocked it."""


@dataclass
class BodyPathParams:
    resolution: float = 0.04  # body grid [m]
    foot_area: float = 0.10  # side of the square averaged around each nominal foothold [m]
    w_terrain: float = 1.0  # w21
    w_goal: float = 0.6  # w22
    w_rollpitch: float = 1.0  # w23
    w_distance: float = 1.0  # cost per metre travelled, so that shorter paths win ties
    goal_ref: float = 0.5  # goal deviation costing 1 [m]
    rollpitch_ref: float = np.deg2rad(20.0)  # estimated pitch costing 1 [rad]
    roll_gain: float = 4.0  # roll costs this much more than pitch (narrower support)
    max_step: float | None = None  # impassable height range between foot areas; None: 0.5 leg
    # ... unless the four foot areas lie on a slope (stairs, a ramp) the body can follow: the plane
    # through them tilts at most max_slope, they twist out of it by at most max_step, and no foot
    # area has a rise of more than max_step within rise_window around it (a wall)
    max_slope: float = 0.55  # [rad] (HyQ on 15 cm stairs of 30 cm run: 0.49)
    rise_window: float = 0.20  # [m] square side
    algorithm: str = "dijkstra"  # or "astar"
    smooth: int = 5  # moving-average window over path cells (odd)
    spacing: float = 0.02  # resampled path spacing [m]


@dataclass
class BodyCostMap:
    cost: np.ndarray  # (NX, NY), inf where impassable
    resolution: float
    origin: tuple
    step: int  # fine cells per body cell
    yaw: float  # body yaw the nominal footholds were placed with

    def index(self, x: float, y: float) -> tuple[int, int]:
        return (int(round((x - self.origin[0]) / self.resolution)),
                int(round((y - self.origin[1]) / self.resolution)))

    def xy(self, i, j) -> np.ndarray:
        return np.stack([self.origin[0] + np.asarray(i) * self.resolution,
                         self.origin[1] + np.asarray(j) * self.resolution], axis=-1)


def _check_inside(hm: HeightMap, xy, what: str) -> None:
    x0, x1, y0, y1 = hm.extent
    x, y = float(xy[0]), float(xy[1])
    if not (x0 <= x <= x1 and y0 <= y <= y1):
        raise PlanningError(f"{what} ({x:.2f}, {y:.2f}) is outside the map "
                            f"(x {x0:.2f}..{x1:.2f} m, y {y0:.2f}..{y1:.2f} m)")


def body_cost_map(height_map: HeightMap, cost_map: CostMap, stance_xy: np.ndarray, leg_length: float,
                  start_xy, goal_xy, params: BodyPathParams | None = None,
                  gaps: GapMap | None = None) -> BodyCostMap:
    """Body cost ``c_b`` on the coarse grid, for a body yawed along start -> goal; ``gaps``
    (crossable gaps) are seen at their banks' level."""
    p = params or BodyPathParams()
    res = float(height_map.resolution)
    step = max(1, int(round(p.resolution / res)))
    nx, ny = height_map.shape
    if gaps is not None and gaps.any:
        h = gaps.filled
    else:
        h, _ = _fill_nan(np.asarray(height_map.heights, dtype=float))
    k = max(1, int(round(p.foot_area / res)))
    k += 1 - k % 2
    ct = ndimage.uniform_filter(cost_map.cost, size=k, mode="nearest")
    hm = ndimage.uniform_filter(h, size=k, mode="nearest")
    start_xy, goal_xy = np.asarray(start_xy, float), np.asarray(goal_xy, float)
    d = goal_xy - start_xy
    yaw = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-9 else 0.0
    c, s = math.cos(yaw), math.sin(yaw)
    I = np.arange(0, nx, step)
    J = np.arange(0, ny, step)
    II, JJ = np.meshgrid(I, J, indexing="ij")
    valid = np.ones(II.shape, bool)
    t_sum = np.zeros(II.shape)
    hl, rise = [], []
    kw = max(1, int(round(p.rise_window / res)))
    kw += 1 - kw % 2
    local = ndimage.maximum_filter(h, size=kw, mode="nearest") - ndimage.minimum_filter(h, size=kw, mode="nearest")
    for fx, fy in np.asarray(stance_xy, float):
        di = int(round((c * fx - s * fy) / res))
        dj = int(round((s * fx + c * fy) / res))
        fi, fj = II + di, JJ + dj
        ok = (fi >= 0) & (fi < nx) & (fj >= 0) & (fj < ny)
        valid &= ok
        fi, fj = np.clip(fi, 0, nx - 1), np.clip(fj, 0, ny - 1)
        t_sum += ct[fi, fj]
        hl.append(hm[fi, fj])
        rise.append(local[fi, fj])
    hl = np.array(hl)  # LF RF LH RH
    width = max(1e-3, float(np.mean(np.abs(stance_xy[[0, 2], 1] - stance_xy[[1, 3], 1]))))
    length = max(1e-3, float(np.mean(np.abs(stance_xy[[0, 1], 0] - stance_xy[[2, 3], 0]))))
    roll = np.arctan2(0.5 * (hl[0] + hl[2] - hl[1] - hl[3]), width)
    pitch = np.arctan2(0.5 * (hl[0] + hl[1] - hl[2] - hl[3]), length)
    c_rp = (p.roll_gain * np.abs(roll) + np.abs(pitch)) / p.rollpitch_ref
    X = height_map.origin[0] + II * res
    Y = height_map.origin[1] + JJ * res
    n = np.array([-s, c])
    c_goal = np.abs((X - start_xy[0]) * n[0] + (Y - start_xy[1]) * n[1]) / p.goal_ref
    cb = p.w_terrain * t_sum / 4.0 + p.w_goal * c_goal + p.w_rollpitch * c_rp
    max_step = p.max_step if p.max_step is not None else 0.5 * leg_length
    level = (hl.max(axis=0) - hl.min(axis=0)) <= max_step
    twist = 0.5 * np.abs(hl[0] - hl[1] - hl[2] + hl[3])
    slope = ((np.maximum(np.abs(roll), np.abs(pitch)) <= p.max_slope) & (twist <= max_step)
             & (np.max(rise, axis=0) <= max_step))
    valid &= level | slope
    cb = np.where(valid, cb, np.inf)
    return BodyCostMap(cb, res * step, tuple(height_map.origin), step, yaw)


# --------------------------------------------------------------------------- graph search
_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def edge_cost(cu: float, cv: float, length: float, w_distance: float) -> float:
    return length * (w_distance + 0.5 * (cu + cv))


def _sparse_graph(cost: np.ndarray, resolution: float, w_distance: float) -> csr_matrix:
    nx, ny = cost.shape
    ids = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, data = [], [], []
    for di, dj in _NEIGHBOURS:
        i0, i1 = max(0, -di), nx - max(0, di)
        j0, j1 = max(0, -dj), ny - max(0, dj)
        cu = cost[i0:i1, j0:j1]
        cv = cost[i0 + di:i1 + di, j0 + dj:j1 + dj]
        ok = np.isfinite(cu) & np.isfinite(cv)
        L = resolution * math.hypot(di, dj)
        rows.append(ids[i0:i1, j0:j1][ok])
        cols.append(ids[i0 + di:i1 + di, j0 + dj:j1 + dj][ok])
        data.append(L * (w_distance + 0.5 * (cu[ok] + cv[ok])))
    return csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(nx * ny, nx * ny))


def _astar(cost: np.ndarray, start, goal, resolution: float, w_distance: float):
    nx, ny = cost.shape
    finite = cost[np.isfinite(cost)]
    cmin = float(finite.min()) if finite.size else 0.0
    hk = resolution * (w_distance + max(0.0, cmin))  # admissible: every metre costs at least this
    gi, gj = goal

    def heur(i, j):  # octile distance, exact on an 8-grid of uniform cost
        a, b = abs(i - gi), abs(j - gj)
        return hk * (max(a, b) + (math.sqrt(2.0) - 1.0) * min(a, b))

    g = {start: 0.0}
    parent = {start: None}
    closed = set()
    heap = [(heur(*start), 0.0, start)]
    diag = resolution * math.sqrt(2.0)
    while heap:
        _, gu, u = heapq.heappop(heap)
        if u in closed:
            continue
        if u == goal:
            path = []
            while u is not None:
                path.append(u)
                u = parent[u]
            return path[::-1], gu
        closed.add(u)
        ui, uj = u
        cu = cost[ui, uj]
        for di, dj in _NEIGHBOURS:
            vi, vj = ui + di, uj + dj
            if not (0 <= vi < nx and 0 <= vj < ny):
                continue
            cv = cost[vi, vj]
            if not math.isfinite(cv) or (vi, vj) in closed:
                continue
            L = diag if di and dj else resolution
            gv = gu + L * (w_distance + 0.5 * (cu + cv))
            if gv < g.get((vi, vj), math.inf):
                g[(vi, vj)] = gv
                parent[(vi, vj)] = u
                heapq.heappush(heap, (gv + heur(vi, vj), gv, (vi, vj)))
    return None, math.inf


def grid_shortest_path(cost: np.ndarray, start: tuple, goal: tuple, resolution: float = 1.0,
                       w_distance: float = 1.0, algorithm: str = "dijkstra"):
    """Cheapest 8-connected path over ``cost`` cells (inf: impassable).

    Edge u->v costs ``|uv| * (w_distance + (c_u + c_v) / 2)``. Returns (list of (i, j), total
    cost), or (None, inf) when the goal cannot be reached.
    """
    cost = np.asarray(cost, dtype=float)
    start, goal = (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
    if not (np.isfinite(cost[start]) and np.isfinite(cost[goal])):
        return None, math.inf
    if algorithm == "astar":
        return _astar(cost, start, goal, resolution, w_distance)
    if algorithm != "dijkstra":
        raise ValueError(f"unknown search algorithm '{algorithm}' (dijkstra or astar)")
    nx, ny = cost.shape
    graph = _sparse_graph(cost, resolution, w_distance)
    s, t = start[0] * ny + start[1], goal[0] * ny + goal[1]
    dist, pred = _cs_dijkstra(graph, directed=True, indices=s, return_predecessors=True)
    if not np.isfinite(dist[t]):
        return None, math.inf
    path = [t]
    while path[-1] != s:
        path.append(int(pred[path[-1]]))
    path = [(int(v // ny), int(v % ny)) for v in path[::-1]]
    return path, float(dist[t])


def _smooth_resample(pts: np.ndarray, window: int, spacing: float) -> np.ndarray:
    if len(pts) >= 3 and window > 1:
        w = min(window, len(pts) - (1 - len(pts) % 2))
        w -= 1 - w % 2
        if w > 1:
            pad = w // 2
            ext = np.concatenate([np.repeat(pts[:1], pad, 0), pts, np.repeat(pts[-1:], pad, 0)])
            ker = np.ones(w) / w
            sm = np.stack([np.convolve(ext[:, a], ker, mode="valid") for a in range(2)], axis=1)
            sm[0], sm[-1] = pts[0], pts[-1]
            pts = sm
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return pts[:1].copy()
    n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    si = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(si, s, pts[:, 0]), np.interp(si, s, pts[:, 1])], axis=1)


def plan_body_path(height_map: HeightMap, cost_map: CostMap, stance_xy: np.ndarray, leg_length: float,
                   start_xy, goal_xy, params: BodyPathParams | None = None, gaps: GapMap | None = None):
    """World CoG path (N, 2) from start to goal, and the body cost map it was searched on."""
    p = params or BodyPathParams()
    _check_inside(height_map, start_xy, "start")
    _check_inside(height_map, goal_xy, "goal")
    bmap = body_cost_map(height_map, cost_map, stance_xy, leg_length, start_xy, goal_xy, p, gaps)
    NX, NY = bmap.cost.shape
    si, sj = bmap.index(*start_xy)
    gi, gj = bmap.index(*goal_xy)
    si, gi = min(max(si, 0), NX - 1), min(max(gi, 0), NX - 1)
    sj, gj = min(max(sj, 0), NY - 1), min(max(gj, 0), NY - 1)
    gx, gy = float(goal_xy[0]), float(goal_xy[1])
    if not np.isfinite(bmap.cost[gi, gj]):
        raise UnreachableError(f"goal ({gx:.2f}, {gy:.2f}) is not a feasible body position: the robot's "
                               "feet would be off the map or across a step higher than it can take")
    cost = bmap.cost.copy()
    if not np.isfinite(cost[si, sj]):  # the robot stands there already: let it leave
        fin = bmap.cost[np.isfinite(bmap.cost)]
        cost[si, sj] = float(fin.max()) if fin.size else 0.0
    path, _ = grid_shortest_path(cost, (si, sj), (gi, gj), bmap.resolution, p.w_distance, p.algorithm)
    if path is None:
        max_step = p.max_step if p.max_step is not None else 0.5 * leg_length
        why = blocking_feature(height_map, start_xy, goal_xy, gaps.max_gap if gaps is not None else 0.0,
                               max_step)
        raise UnreachableError(f"goal ({gx:.2f}, {gy:.2f}) is unreachable from start "
                            f"({float(start_xy[0]):.2f}, {float(start_xy[1]):.2f}): no passable "
                            "body path over this terrain" + (f": {why}" if why else ""))
    ij = np.array(path)
    pts = bmap.xy(ij[:, 0], ij[:, 1])
    pts[0] = start_xy
    pts[-1] = goal_xy
    return _smooth_resample(pts, p.smooth, p.spacing), bmap


class PathSampler:
    """Position and yaw along a polyline by arc length."""

    def __init__(self, path: np.ndarray, start_yaw: float, yaw_blend: float = 0.5):
        self.path = np.asarray(path, float)
        seg = np.linalg.norm(np.diff(self.path, axis=0), axis=1) if len(self.path) > 1 else np.zeros(0)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.s[-1])
        self.start_yaw = float(start_yaw)
        self.yaw_blend = yaw_blend

    def pos(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.length)
        return np.array([np.interp(s, self.s, self.path[:, 0]), np.interp(s, self.s, self.path[:, 1])])

    def tangent_yaw(self, s: float, h: float = 0.15) -> float:
        if self.length < 1e-6:
            return self.start_yaw
        a, b = self.pos(max(0.0, s - h)), self.pos(min(self.length, s + h))
        d = b - a
        return math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-6 else self.start_yaw

    def yaw(self, s: float) -> float:
        t = self.tangent_yaw(s)
        blend = 1.0 if self.yaw_blend <= 0 else min(1.0, s / self.yaw_blend)
        return float(self.start_yaw + blend * wrap_angle(t - self.start_yaw))
