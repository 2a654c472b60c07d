"""Which side of an edge each lidar return lies on, within one scan (``ElevationMapper.add_scan``).

A 1 cm cell that an edge crosses holds two levels, and a single return in it says nothing about
the level at the cell's centre. Returns near an edge are also displaced across it: the range
noise (1 cm) moves a return along its beam, ~1 cm sideways at the grazing angles a lidar sees a
step from, so a return of the top lands in the last cell before the riser and one of the floor
in the first cell of the top. One scan knows more than the cells do: its returns come in beam
order along one line (the scan plane's intersection with the ground), so an edge the line crosses
shows as a change of level between two runs of returns. Per scan, :func:`edge_sides`

1. finds the changes of level: the runs of returns :func:`scan_edges` flags (a face, steeper
   than ``face_slope`` along the line), a drop or rise of more than ``drop_gap`` between two
   neighbouring returns (a lip and its shadow), and the ends of the line (the first and last
   return, and those beside a gap of missing beams: nothing came back beyond them);
2. takes the level on either side (the median height of ``ctx`` returns before and after); a
   return between the two levels is on the *face* and measures no cell's height (dropped); a
   return within ``level_sigmas`` of one level belongs to that side;
3. moves each side's returns within ``side_window`` beams along their beams onto their level's
   height: on a level surface that undoes the range noise's displacement, so the return's x, y is
   where its beam really met the level (and its cell is the one it fell in);
4. keeps a return only if its cell's centre lies on its own side of the edge: along the scan
   line, before the farthest return of its side (and before the face's returns) by
   ``side_margin``. The edge is taken as crossing the line at right angles (a riser the lines
   meet obliquely shifts by the half-cell offset times the cotangent of the angle).

A return dropped this way leaves its cell unobserved unless another return vouches for it; the
planner's map fills such holes from their neighbours and marks them when those span two levels
(``ElevationMapper.height_map(fill_holes=k)``). What one rotation cannot resolve stays: a scan
line that runs along a side edge (the scan planes contain the robot's x axis) sees no change of
level, and its top returns mark nothing (README: "The lidar map knows its edges").
"""
from __future__ import annotations

import numpy as np


def scan_line_direction(dirs: np.ndarray):
    """Unit (2,) horizontal direction of the scan's line on level ground (the scan plane's normal
    crossed with z), or None when the plane is nearly horizontal. ``dirs``: (N, 3) beam directions."""
    if len(dirs) < 2:
        return None
    nrm = np.cross(dirs[0], dirs[-1])
    d = np.array([nrm[1], -nrm[0]])
    nd = float(np.hypot(d[0], d[1]))
    if nd <= 0.2 * float(np.linalg.norm(nrm)):
        return None
    return d / nd


def scan_edges(pts: np.ndarray, beams: np.ndarray, var: np.ndarray, p, line=None, faces: bool = True) -> np.ndarray:
    """(N,) bool: the returns of one scan (in beam order) that lie on a step's face or its lip.

    Face: the return ``p.face_beams`` beams on (or back) rises or drops more steeply than
    ``p.face_slope`` by more than ``p.gate`` sigmas, both returns flagged; steepness is height
    over the horizontal distance along ``line`` (the scan line's direction: on a riser seen from
    the side the returns climb the face sideways, which a plain horizontal distance would read as
    a 30 deg slope) or, with ``line`` None, over the whole horizontal distance. Lip: the next
    return is more than ``p.lip_gap`` (and ``gate`` sigmas) lower, the higher one flagged (the
    last return on a step before the shadow behind it). Returns further apart in beam index than
    twice the baseline (a dropout) are not compared. ``faces=False``: the lip test alone.
    """
    n = len(pts)
    edge = np.zeros(n, dtype=bool)
    sd = np.sqrt(var)
    for m, face in ((int(p.face_beams), True), (1, False)):
        if n <= m or (face and not faces) or (not face and not np.isfinite(p.lip_gap)):
            continue
        a, b = np.arange(n - m), np.arange(m, n)
        near = beams[b] - beams[a] <= 2 * m
        dz = pts[b, 2] - pts[a, 2]
        sig = np.abs(dz) > p.gate * np.hypot(sd[a], sd[b])
        if face:
            d = pts[b, :2] - pts[a, :2]
            dxy = np.hypot(d[:, 0], d[:, 1]) if line is None else np.abs(d @ line)
            hit = near & sig & (np.abs(dz) > p.face_slope * dxy)
            edge[a[hit]] = True
            edge[b[hit]] = True
        else:
            hit = near & sig & (np.abs(dz) > p.lip_gap)
            edge[np.where(dz[hit] < 0, a[hit], b[hit])] = True
    return edge


def _level_changes(pts, beams, sd, face_runs, p, ctx):
    """(start, end, level before, level after) of each change of level along the scan; a level is
    None where the line ends (end < start: the change lies between two returns)."""
    n = len(pts)
    z = pts[:, 2]
    out = []
    if face_runs.any():
        idx = np.flatnonzero(face_runs)
        brk = np.flatnonzero(np.diff(idx) > 1)
        for s, e in zip(np.r_[idx[0], idx[brk + 1]], np.r_[idx[brk], idx[-1]]):
            A, B = np.arange(max(0, s - ctx), s), np.arange(e + 1, min(n, e + 1 + ctx))
            if len(A) and len(B):
                out.append((int(s), int(e), float(np.median(z[A])), float(np.median(z[B]))))
    if n > 1:
        a = np.arange(n - 1)
        dz = z[a + 1] - z[a]
        jump = ((np.abs(dz) > p.drop_gap) & (np.abs(dz) > p.gate * np.hypot(sd[a], sd[a + 1]))
                & (beams[a + 1] - beams[a] <= 2) & ~face_runs[a] & ~face_runs[a + 1])
        out += [(int(k) + 1, int(k), float(z[k]), float(z[k + 1])) for k in a[jump]]
        gaps = np.flatnonzero(np.diff(beams) > 2)
        out += [(int(g) + 1, int(g), float(z[g]), None) for g in np.r_[gaps, n - 1]]
        out += [(int(g), int(g) - 1, None, float(z[g])) for g in np.r_[0, gaps + 1]]
    return out


def edge_sides(pts, beams, var, dirs, origin, map_origin, resolution, p, line):
    """One scan's returns against the edges its line crosses (module docstring).

    ``pts`` (N, 3) world points in beam order, ``beams`` their beam indices, ``var`` their height
    variances, ``dirs`` their beam directions, ``origin`` the sensor's position, ``map_origin``
    and ``resolution`` the map's grid, ``p`` the ElevationMapParams, ``line`` the scan line's
    direction (:func:`scan_line_direction`; None: from the returns).
    Returns ``face`` (N,) bool (on a face: no cell's height), ``keep`` (N,) bool (the returns
    that vouch for their cell) and ``xy`` (N, 2), the positions to bin them by.
    """
    n = len(pts)
    z = pts[:, 2]
    sd = np.sqrt(var)
    xy = pts[:, :2].copy()
    face = np.zeros(n, dtype=bool)
    keep = np.ones(n, dtype=bool)
    if n == 0:
        return face, keep, xy
    W, ctx = int(p.side_window), 3
    runs = scan_edges(pts, beams, var, p, line)
    res = float(resolution)
    mo = np.asarray(map_origin, dtype=float)

    def centres(q):
        return mo + np.rint((q - mo) / res) * res

    def onto(ids, level):
        out = pts[ids, :2].copy()
        dz = dirs[ids, 2]
        ok = np.abs(dz) >= p.side_min_dz
        lam = (level - origin[2]) / np.where(ok, dz, 1.0)
        out[ok] = origin[:2] + lam[ok, None] * dirs[ids][ok, :2]
        return out

    for s, e, zA, zB in _level_changes(pts, beams, sd, runs, p, ctx):
        win = np.arange(max(0, s - W), min(n, e + 1 + W))
        tol = p.level_sigmas * np.sqrt(2.0) * sd[win]
        inner = (win >= s) & (win <= e)
        onA = np.abs(z[win] - zA) <= tol if zA is not None else np.zeros(len(win), dtype=bool)
        onB = np.abs(z[win] - zB) <= tol if zB is not None else np.zeros(len(win), dtype=bool)
        # a side: the returns before (after) the change on that level, not those past another edge
        sideA = ((win < s) | (inner & onA & ~onB)) & (np.abs(z[win] - zA) < p.drop_gap if zA is not None else False)
        sideB = ((win > e) | (inner & onB & ~onA)) & (np.abs(z[win] - zB) < p.drop_gap if zB is not None else False)
        on_face = inner & ~onA & ~onB
        face[win[on_face]] = True
        keep[win[inner & onA & onB]] = False  # both levels within the noise: the spread test's
        t = line
        fwd = pts[win[-1], :2] - pts[win[0], :2]
        if t is None:
            t = fwd / max(float(np.hypot(fwd[0], fwd[1])), 1e-12)
        elif fwd @ t < 0:
            t = -t
        iA, iB = win[sideA], win[sideB]
        qA = onto(iA, zA) if len(iA) else np.zeros((0, 2))
        qB = onto(iB, zB) if len(iB) else np.zeros((0, 2))
        lo = float((qA @ t).max()) if len(iA) else -np.inf
        hi = float((qB @ t).min()) if len(iB) else np.inf
        if on_face.any():
            sf = pts[win[on_face], :2] @ t
            lo = min(lo, float(sf.min()))
            hi = max(hi, float(sf.max())) if np.isfinite(hi) else hi
        if lo > hi:
            lo, hi = hi, lo
        xy[iA], xy[iB] = qA, qB
        keep[iA[centres(qA) @ t > lo - p.side_margin]] = False
        keep[iB[centres(qB) @ t < hi + p.side_margin]] = False
    return face, keep & ~face, xy
