"""Unsupported ground: trenches and holes the robot steps over, and the ones too wide for it.

A *gap* is a depression -- cells more than ``depth`` below the ground on both sides of them
within ``grow`` (1 m), along x or along y -- that holds a cell with banks within the robot's gap
limit ``max_gap`` on both sides, where the depression's run along x or along y is at most
``max_gap`` (and the junctions of such runs, as between stepping stones). A gap is crossed, not
walked round or refused: the body path sees its banks' level (``filled``), the footstep planner
never puts a foot on it nor within ``clearance`` of its rim (``no_foot``), and a step over it
may be as long as the gap plus both clearances plus ``gap_slack`` (see
:mod:`footfall.planning.footsteps`). Depressions wider than ``max_gap`` stay ordinary ground: a
foot may go down into a wide shallow one, a deep one is a wall, and when that leaves no body
path :func:`blocking_feature` names its place and size.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from footfall.hal.types import HeightMap

from .terrain_cost import _fill_nan


@dataclass
class GapParams:
    depth: float = 0.10  # a cell this far below the ground on both sides is unsupported [m]
    max_gap: float | None = None  # widest gap crossed [m]; None: fraction * leg length
    fraction: float = 0.28  # HyQ (leg 0.75 m): 21 cm; Pegasus (0.54 m): 15.1 cm (the widest each plans
    # with every step reachable: HyQ 22 cm and Pegasus 16 cm trenches left steps out of reach)
    clearance: float = 0.05  # foothold centre to a gap's rim, at least [m]
    grow: float = 1.0  # window of the depression a gap is grown over [m]

    def limit(self, leg_length: float) -> float:
        return float(self.max_gap) if self.max_gap is not None else self.fraction * float(leg_length)


@dataclass
class GapMap:
    gap: np.ndarray  # (nx, ny) bool: unsupported cells of crossable gaps
    no_foot: np.ndarray  # (nx, ny) bool: gap cells and cells within clearance of them
    filled: np.ndarray  # (nx, ny) heights, gap cells at their nearest bank's height
    max_gap: float  # the limit the gaps were found with [m]
    clearance: float
    widths: list  # width [m] of each crossable gap found

    @property
    def any(self) -> bool:
        return bool(self.gap.any())


def _banks(h: np.ndarray, reach: int, axis: int) -> np.ndarray:
    """Lower of the highest cells within ``reach`` cells before and after each cell along ``axis``
    (outside the map counts as no bank)."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (reach + 1, reach + 1)
    P = np.pad(h, pad, mode="constant", constant_values=-np.inf)
    size = 2 * (reach // 2) + 1  # odd window, centred
    k = size // 2
    M = ndimage.maximum_filter1d(P, size=size, axis=axis, mode="constant", cval=-np.inf)
    n = h.shape[axis]
    idx = np.arange(n) + reach + 1
    # the window [i + 1, i + size] and [i - size, i - 1]
    ahead = np.take(M, idx + 1 + k, axis=axis)
    back = np.take(M, idx - 1 - k, axis=axis)
    return np.minimum(ahead, back)


def _below_banks(h: np.ndarray, reach: int, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """(mask of cells more than ``depth`` below their banks along x or y, the bank height)."""
    bank = np.full(h.shape, -np.inf)
    for axis in (0, 1):
        bank = np.maximum(bank, _banks(h, reach, axis))
    return (bank - h) > depth, bank


def _runs(mask: np.ndarray, axis: int) -> np.ndarray:
    """Length in cells of the run of True cells along ``axis`` through each cell (0 where False,
    inf where the run reaches the map's edge: no bank there)."""
    st = np.zeros((3, 3), bool)
    if axis == 0:
        st[:, 1] = True
    else:
        st[1, :] = True
    labels, n = ndimage.label(mask, structure=st)
    size = np.bincount(labels.ravel(), minlength=n + 1).astype(float)
    edge = np.unique(np.concatenate([np.take(labels, 0, axis=axis), np.take(labels, -1, axis=axis)]))
    size[edge] = np.inf
    size[0] = 0.0
    return size[labels]


def find_gaps(height_map: HeightMap, leg_length: float, params: GapParams | None = None) -> GapMap:
    """The crossable gaps of ``height_map`` for a robot of ``leg_length``.

    A depression (cells more than ``depth`` below their banks within ``grow``) is crossable
    where its run along x or along y is at most ``max_gap``; the blobs where such runs cross
    (a junction of trenches between stones) join them when no thicker than ``max_gap``. Only
    depressions holding a cell with banks within ``max_gap`` on both sides count.
    """
    p = params or GapParams()
    h, _ = _fill_nan(np.asarray(height_map.heights, float))
    res = float(height_map.resolution)
    max_gap = p.limit(leg_length)
    reach = int(math.ceil(max_gap / res)) + 1
    seed, _ = _below_banks(h, reach, p.depth)
    gap = np.zeros(h.shape, bool)
    widths = []
    if seed.any():
        deep, _ = _below_banks(h, max(reach, int(round(p.grow / res))), p.depth)
        deep |= seed
        lim = max_gap / res + 0.5
        run = np.minimum(_runs(deep, 0), _runs(deep, 1))
        crossable = deep & (run <= lim)
        rest, n = ndimage.label(deep & ~crossable)
        if n:
            edt = ndimage.distance_transform_edt(rest > 0, sampling=res)
            thick = np.atleast_1d(2.0 * np.asarray(ndimage.maximum(edt, rest, index=np.arange(1, n + 1))))
            crossable |= np.concatenate([[False], thick <= max_gap + 0.5 * res])[rest]
        labels, n = ndimage.label(crossable)
        if n:
            hit = np.zeros(n + 1, bool)
            hit[np.unique(labels[seed & crossable])] = True
            hit[0] = False
            gap = hit[labels]
            if gap.any():  # each gap's width: its longest run across (x or y) that is within the limit
                across = np.where(run <= lim, run, 0.0) * res
                widths = [round(float(w), 4) for w in
                          np.atleast_1d(ndimage.maximum(across, labels, index=np.flatnonzero(hit)))]
    r = int(math.ceil(p.clearance / res))
    if gap.any() and r > 0:
        g = np.arange(-r, r + 1)
        disk = (g[:, None] ** 2 + g[None, :] ** 2) <= r * r
        no_foot = ndimage.binary_dilation(gap, structure=disk)
    else:
        no_foot = gap.copy()
    filled = h
    if gap.any():
        idx = ndimage.distance_transform_edt(gap, return_distances=False, return_indices=True)
        filled = h[tuple(idx)]
    return GapMap(gap, no_foot, filled, max_gap, float(p.clearance), widths)


def blocking_feature(height_map: HeightMap, start_xy, goal_xy, max_gap: float, max_step: float,
                     depth: float = 0.10) -> str | None:
    """What blocks the straight line from start to goal, in words: the first depression on it
    deeper than ``max_step`` and wider than ``max_gap`` ("the gap at x = 1.80-2.05 m is 25 cm
    wide, wider than the robot's limit of 22 cm"), else the first rise higher than ``max_step``
    within 10 cm; None when neither is found."""
    h, _ = _fill_nan(np.asarray(height_map.heights, float))
    a, b = np.asarray(start_xy, float)[:2], np.asarray(goal_xy, float)[:2]
    L = float(np.hypot(*(b - a)))
    res = float(height_map.resolution)
    if L < res:
        return None
    n = int(L / (0.5 * res)) + 1
    s = np.linspace(0.0, L, n)
    pts = a + (b - a) * (s / L)[:, None]
    i, j = height_map.index(pts[:, 0], pts[:, 1])
    z = h[i, j]
    left = np.maximum.accumulate(z)
    right = np.maximum.accumulate(z[::-1])[::-1]
    low = (np.minimum(left, right) - z) > max(depth, 0.0)
    along_x = abs(b[0] - a[0]) >= abs(b[1] - a[1])
    axis, coord = ("x", pts[:, 0]) if along_x else ("y", pts[:, 1])
    labels, m = ndimage.label(low)
    for k in range(1, m + 1):
        idx = np.flatnonzero(labels == k)
        cells = i[idx] if along_x else j[idx]  # whole cells along the line's main axis
        width = (int(cells.max()) - int(cells.min()) + 1) * res * L / max(abs(float(d)) for d in (b - a))
        dep = float(np.minimum(left, right)[idx].max() - z[idx].min())
        if width > max_gap + 0.5 * res and dep > max_step:
            o = height_map.origin[0] if along_x else height_map.origin[1]
            c0, c1 = o + int(cells.min()) * res, o + int(cells.max()) * res
            return (f"the gap at {axis} = {c0:.2f}-{c1:.2f} m is {100 * width:.0f} cm wide and {100 * dep:.0f} cm "
                    f"deep, wider than the robot's limit of {100 * max_gap:.0f} cm")
    w = max(1, int(round(0.10 / (0.5 * res))))
    for k in range(n - 1):
        seg = z[k:k + w + 1]
        rise = float(seg.max() - seg.min())
        if rise > max_step:
            c = float(coord[k])
            return (f"the step at {axis} = {c:.2f} m is {100 * rise:.0f} cm high, higher than the robot's "
                    f"limit of {100 * max_step:.0f} cm")
    return None
