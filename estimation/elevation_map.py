"""World-frame elevation map from lidar points, with a height variance per cell.

Each cell holds a height estimate h and variance s2. A point measures the height of the cell
it falls in with variance

    var = (sigma_range * d_z)^2 + sigma_z0^2 + var_pose_z + (r_h * sigma_tilt)^2

(d_z the beam's vertical direction component, r_h its horizontal reach, var_pose_z and
sigma_tilt the pose estimate's height and roll/pitch uncertainty). With ``sides`` (the default)
each scan's returns are first checked against the edges its line crosses
(:func:`footfall.estimation.scan_sides.edge_sides`): returns on a step's face are dropped, and a
return next to an edge is moved along its beam onto its level and kept only where its cell's
centre lies on its side of the edge. Per scan the points of a cell are then reduced: points well below the highest point of the cell (the side of a step
seen through the same cell) are dropped, the rest are fused as one information-weighted
measurement. That measurement then meets the cell's estimate in the manner of Fankhauser et
al. (2014): a measurement far *above* the estimate (Mahalanobis distance > ``gate``) replaces
it (something is there that was not seen before), one far *below* it is ignored (occlusion,
or the side of an obstacle), anything else is fused by the scalar Kalman update

    h <- (s2 z + var h) / (s2 + var),   s2 <- s2 var / (s2 + var).

Marks. One height per cell cannot hold both levels of an edge that crosses the cell (a yawed
step's edge cuts its cells at every angle), so every cell also counts its returns and sums
their heights, squared heights and variances (every point that fell in it, the lower level
included, also those a measurement far above has since replaced). A cell is
*marked* (``marked_cells()``, ``HeightMap.marked``) when

- its returns spread more than the range noise explains: ``sqrt(max(S - V, 0)) >
  level_std``, with ``S`` the variance of the returns' heights and ``V`` their mean variance
  (two levels ``d`` apart, a share ``p`` of the returns on one of them, spread by
  ``d sqrt(p (1 - p))``: the default 1.5 cm marks a 10 cm step's cell from a 2.3 % share of the
  other level on, a 5 cm one's from 10 %), or
- an observed neighbour (8-neighbourhood) differs from it by more than ``level_gap`` and by
  more than ``gate`` sigmas of the two cells' variances: at 1 cm cells a step's vertical face
  is seen by one scan line at one height per cell, so the cells an edge crosses rarely see both
  levels themselves; they read a height between the two, and their neighbours tell, or
- a scan found one of its returns on a step's lip (``lip_gap``, off by default), or, with
  ``sides=False``, on a step's face (:func:`scan_edges`), or
- it got fewer than ``min_returns`` returns.

A hole filled by ``height_map(fill_holes=k)`` is marked when the cells it is filled from spread
by more than ``level_std`` (it lies between two levels). The footstep planner never puts a
foot on a marked cell (``planning/footsteps.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from footfall.hal.spatial import quat_to_matrix
from footfall.hal.types import HeightMap, LidarScan

from .scan_sides import edge_sides, scan_edges, scan_line_direction


@dataclass
class ElevationMapParams:
    resolution: float = 0.02
    sigma_range: float = 0.01  # m, lidar range noise std
    sigma_z0: float = 0.002  # m, floor on a point's height std
    sigma_tilt: float = 0.0  # rad, roll/pitch std of the pose used (0: from base_cov)
    gate: float = 3.0  # Mahalanobis distance (sigmas) for "far above / below"
    min_range: float = 0.3  # m: closer returns are the robot itself
    max_range: float = 8.0  # m
    min_variance: float = 1e-6  # m^2, floor of a cell's variance
    z_min: float = -5.0  # world heights accepted
    z_max: float = 5.0
    exclude_radius: float = 0.0  # m: ignore points this close (horizontally) to the base
    # marks (see the module docstring): a cell whose returns' heights spread (std) more than
    # their noise explains by over level_std, or whose neighbour differs from it by over
    # level_gap, holds two levels; one with fewer than min_returns returns is too thinly seen
    level_std: float = 0.015  # m
    level_gap: float = 0.04  # m: a neighbour this much higher or lower (and beyond ``gate`` sigmas)
    min_returns: int = 1
    lip_gap: float = math.inf  # m: the lip test of scan_edges (inf: off; 0.04 marks more, see README)
    face_beams: int = 6  # baseline (beams) of the face test of scan_edges
    face_slope: float = 0.7  # steeper than this (height / distance along the scan line, 35 deg) is a face
    neighbour_marks: bool = True
    # each return against the edges its scan line crosses (estimation/scan_sides.py): returns on a
    # face are dropped, the others kept only where their cell's centre is on their side of the edge
    sides: bool = True
    drop_gap: float = 0.04  # m: a change of level between two neighbouring returns
    level_sigmas: float = 1.5  # a return within this many sigmas (of a difference) of a side's level is on it
    side_window: int = 12  # beams on either side of a change of level whose returns are checked
    side_margin: float = 0.002  # m: a kept return's cell centre lies this far on its side of the edge
    side_min_dz: float = 0.1  # beams flatter than this (vertical component) are not moved onto their level


def scan_points(scan: LidarScan, base_pose=None, range_min: float = 0.0, range_max: float | None = None):
    """World points (N, 3) of a scan's valid returns, with their ranges, beam directions, origin
    and beam indices.

    ``base_pose=(position, quaternion)``: the scan's sensor pose is relative to the base and the
    base is at that (estimated) pose; None: the scan's pose is in the world.
    """
    R = quat_to_matrix(scan.sensor_orientation)
    o = np.asarray(scan.sensor_position, dtype=float)
    if base_pose is not None:
        bp, bq = base_pose
        Rb = quat_to_matrix(bq)
        o = np.asarray(bp, dtype=float) + Rb @ o
        R = Rb @ R
    r = np.asarray(scan.ranges, dtype=float)
    rmax = scan.range_max if range_max is None else range_max
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= range_min) & (r <= rmax)
    a = np.asarray(scan.angles, dtype=float)[ok]
    dirs = np.stack([np.cos(a), np.sin(a), np.zeros(len(a))], axis=1) @ R.T
    pts = o + r[ok, None] * dirs
    return pts, r[ok], dirs, o, np.flatnonzero(ok)


class ElevationMapper:
    """Fuses scans into a (nx, ny) grid; ``height_map()`` returns a :class:`HeightMap`."""

    def __init__(self, origin=(0.0, 0.0), shape=(200, 200), params: ElevationMapParams | None = None):
        self.params = params or ElevationMapParams()
        self.origin = (float(origin[0]), float(origin[1]))
        self.shape = (int(shape[0]), int(shape[1]))
        self.h = np.full(self.shape, np.nan)
        self.var = np.full(self.shape, np.inf)
        # per cell, over all its returns: count, sum of heights, of squared heights, of the
        # points' variances (the marks)
        self.returns = np.zeros(self.shape, dtype=np.int64)
        self.zsum = np.zeros(self.shape)
        self.z2sum = np.zeros(self.shape)
        self.vsum = np.zeros(self.shape)
        self.edge_hits = np.zeros(self.shape, dtype=np.int64)  # returns a scan found on a face or lip
        self.n_points = 0
        self.dropped = 0  # returns on a face, or whose cell lies across an edge from them (scan_sides.py)
        self.n_scans = 0
        self.rejected = 0  # non-finite points or poses

    @classmethod
    def like(cls, hm: HeightMap, params: ElevationMapParams | None = None) -> "ElevationMapper":
        """An empty map on the same grid as an existing HeightMap (e.g. the terrain's)."""
        p = params or ElevationMapParams()
        p.resolution = hm.resolution
        return cls(hm.origin, hm.shape, p)

    @classmethod
    def around(cls, center, size=(4.0, 4.0), params: ElevationMapParams | None = None) -> "ElevationMapper":
        p = params or ElevationMapParams()
        nx, ny = int(round(size[0] / p.resolution)) + 1, int(round(size[1] / p.resolution)) + 1
        return cls((center[0] - size[0] / 2, center[1] - size[1] / 2), (nx, ny), p)

    # ------------------------------------------------------------------ input
    def add_scan(self, scan: LidarScan, base_pose=None, base_cov=None) -> int:
        """Fuse one scan; returns the number of points used.

        ``base_pose=(position, quaternion)`` (the *estimated* base pose): the scan's pose is
        taken as relative to the base (``RotatingLidar(frame="base")``). ``base_cov``: the EKF
        covariance (27 x 27, or any matrix whose [2, 2] is the height variance and [6:8, 6:8]
        the roll/pitch one) to widen the points' variance by the pose uncertainty.
        """
        pm = self.params
        if base_pose is not None:
            bp, bq = base_pose
            if not (np.all(np.isfinite(bp)) and np.all(np.isfinite(bq))):
                self.rejected += 1
                return 0
        pts, r, dirs, o, beams = scan_points(scan, base_pose, pm.min_range, pm.max_range)
        var = (pm.sigma_range * dirs[:, 2]) ** 2 + pm.sigma_z0 ** 2
        tilt2 = pm.sigma_tilt ** 2
        if base_cov is not None:
            C = np.asarray(base_cov)
            var = var + float(C[2, 2])
            tilt2 = tilt2 + float(max(C[6, 6], C[7, 7]))
        if tilt2 > 0:
            var = var + tilt2 * (r * np.hypot(dirs[:, 0], dirs[:, 1])) ** 2
        if pm.sides:
            line = scan_line_direction(dirs)
            _, keep, xy = edge_sides(pts, beams, var, dirs, o, self.origin, pm.resolution, pm, line)
            # the lip test (off by default) still marks; the face test's returns are dropped or sided
            edge = scan_edges(pts, beams, var, pm, line, faces=False)
            pts = np.column_stack([xy, pts[:, 2]])[keep]
            var, edge = var[keep], edge[keep]
            self.dropped += int((~keep).sum())
        else:  # the map before the sides (the face test over the whole horizontal distance)
            edge = scan_edges(pts, beams, var, pm)
        if pm.exclude_radius > 0:
            c = o if base_pose is None else np.asarray(base_pose[0], dtype=float)
            keep = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) > pm.exclude_radius
            pts, var, edge = pts[keep], var[keep], edge[keep]
        self.n_scans += 1
        return self.add_points(pts, var, edge)

    def add_points(self, pts: np.ndarray, var: np.ndarray, edge: np.ndarray | None = None) -> int:
        """Fuse world points (N, 3) with height variances (N,); ``edge`` (N,) bool: the points a
        scan found on a step's face or lip (:func:`scan_edges`), which mark their cells."""
        pm = self.params
        pts = np.asarray(pts, dtype=float)
        var = np.broadcast_to(np.asarray(var, dtype=float), (len(pts),))
        edge = np.zeros(len(pts), dtype=bool) if edge is None else np.asarray(edge, dtype=bool)
        good = np.isfinite(pts).all(axis=1) & np.isfinite(var) & (pts[:, 2] >= pm.z_min) & (pts[:, 2] <= pm.z_max)
        self.rejected += int((~good).sum())
        pts, var, edge = pts[good], var[good], edge[good]
        nx, ny = self.shape
        i = np.rint((pts[:, 0] - self.origin[0]) / pm.resolution).astype(np.int64)
        j = np.rint((pts[:, 1] - self.origin[1]) / pm.resolution).astype(np.int64)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        if not inside.any():
            return 0
        i, j, z, var, edge = i[inside], j[inside], pts[inside, 2], var[inside], edge[inside]
        cell = i * ny + j
        ncell = nx * ny
        # 0. every return of the scan, for the marks (the lower level of an edge cell included)
        cnt = np.bincount(cell, minlength=ncell)
        s1 = np.bincount(cell, weights=z, minlength=ncell)
        s2 = np.bincount(cell, weights=z * z, minlength=ncell)
        sv = np.bincount(cell, weights=var, minlength=ncell)
        se = np.bincount(cell, weights=edge.astype(float), minlength=ncell)
        # 1. per cell, drop points well below the scan's highest point in that cell
        zmax = np.full(ncell, -np.inf)
        np.maximum.at(zmax, cell, z)
        keep = z >= zmax[cell] - pm.gate * np.sqrt(2.0 * var)
        cell, z, var = cell[keep], z[keep], var[keep]
        # 2. information-weighted fusion of the remaining points of each cell
        w = 1.0 / np.maximum(var, pm.min_variance)
        info = np.bincount(cell, weights=w, minlength=ncell)
        zsum = np.bincount(cell, weights=w * z, minlength=ncell)
        touched = np.flatnonzero(info > 0)
        zm = zsum[touched] / info[touched]
        vm = 1.0 / info[touched]
        # 3. against the map
        hf, vf = self.h.reshape(-1), self.var.reshape(-1)
        h0, v0 = hf[touched], vf[touched]
        empty = ~np.isfinite(h0)
        with np.errstate(invalid="ignore"):
            dist = (zm - h0) / np.sqrt(v0 + vm)
        above = ~empty & (dist > pm.gate)
        below = ~empty & (dist < -pm.gate)
        fuse = ~empty & ~above & ~below
        hn, vn = h0.copy(), v0.copy()
        hn[empty | above] = zm[empty | above]
        vn[empty | above] = vm[empty | above]
        f = fuse
        hn[f] = (v0[f] * zm[f] + vm[f] * h0[f]) / (v0[f] + vm[f])
        vn[f] = np.maximum(v0[f] * vm[f] / (v0[f] + vm[f]), pm.min_variance)
        hf[touched] = hn
        vf[touched] = vn
        # the marks' sums (kept when a measurement far above replaces the estimate: a cell that
        # was seen low and is now seen high holds two levels)
        for acc, scan_sum in ((self.returns, cnt), (self.zsum, s1), (self.z2sum, s2), (self.vsum, sv),
                              (self.edge_hits, se)):
            acc.reshape(-1)[touched] += scan_sum[touched].astype(acc.dtype)
        self.n_points += int(len(z))
        return int(len(z))

    def inflate(self, dvar: float) -> None:
        """Add ``dvar`` to every known cell's variance (e.g. per second, for pose drift)."""
        known = np.isfinite(self.var)
        self.var[known] += dvar

    # ------------------------------------------------------------------ output
    @property
    def observed(self) -> np.ndarray:
        return np.isfinite(self.h)

    def level_spread(self) -> np.ndarray:
        """(nx, ny) std [m] of each cell's returns beyond their noise (0 where none)."""
        n = np.maximum(self.returns, 1)
        mean = self.zsum / n
        excess = self.z2sum / n - mean * mean - self.vsum / n
        return np.sqrt(np.maximum(excess, 0.0))

    def marked_cells(self) -> np.ndarray:
        """(nx, ny) bool: observed cells that hold two levels or got too few returns."""
        pm = self.params
        seen = self.observed
        two = (self.level_spread() > pm.level_std) | (self.edge_hits > 0)
        if pm.neighbour_marks:
            two |= _step_to_neighbour(self.h, self.var, pm.level_gap, pm.gate)
        return seen & (two | (self.returns < pm.min_returns))

    def height_map(self, fill: float | None = None, fill_holes: int = 0) -> HeightMap:
        """The map as a HeightMap, with its marks. Unobserved cells are NaN (variance inf) unless
        ``fill``.

        ``fill_holes=k`` first fills an unobserved cell from the observed cells within k cells
        (their mean height, variance widened by their spread plus one resolution squared); such a
        cell is marked when that spread exceeds ``level_std``.
        """
        h, v = self.h.copy(), self.var.copy()
        marked = self.marked_cells()
        if fill_holes > 0:
            h, v, hole, spread = _fill_holes(h, v, fill_holes, self.params.resolution)
            marked |= hole & (spread > self.params.level_std ** 2)
        if fill is not None:
            miss = ~np.isfinite(h)
            h[miss] = fill
        return HeightMap(heights=h, resolution=self.params.resolution, origin=self.origin, variance=v,
                         marked=marked)


def _step_to_neighbour(h, v, gap, gate):
    """(nx, ny) bool: cells with an observed 8-neighbour more than ``gap`` and ``gate`` sigmas away."""
    nx, ny = h.shape
    hp = np.pad(h, 1, constant_values=np.nan)
    vp = np.pad(v, 1, constant_values=np.inf)
    out = np.zeros(h.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == 0 and dj == 0:
                    continue
                sl = (slice(1 + di, 1 + di + nx), slice(1 + dj, 1 + dj + ny))
                d = np.abs(hp[sl] - h)
                out |= (d > gap) & (d > gate * np.sqrt(vp[sl] + v))
    return out


def _fill_holes(h, v, k, res):
    nx, ny = h.shape
    known = np.isfinite(h)
    hz = np.where(known, h, 0.0)
    s = np.zeros_like(h)
    s2 = np.zeros_like(h)
    n = np.zeros_like(h)
    pad = lambda a: np.pad(a, k)  # noqa: E731
    hp, kp = pad(hz), pad(known.astype(float))
    for di in range(-k, k + 1):
        for dj in range(-k, k + 1):
            sl = (slice(k + di, k + di + nx), slice(k + dj, k + dj + ny))
            s += hp[sl]
            s2 += hp[sl] ** 2
            n += kp[sl]
    hole = ~known & (n > 0)
    mean = np.divide(s, n, out=np.zeros_like(s), where=n > 0)
    spread = np.maximum(np.divide(s2, n, out=np.zeros_like(s), where=n > 0) - mean ** 2, 0.0)
    h = h.copy()
    v = v.copy()
    h[hole] = mean[hole]
    v[hole] = spread[hole] + res ** 2
    return h, v, hole, spread
