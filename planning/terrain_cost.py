"""Terrain cost generator (Winkler et al., HyQ, section III.B).

Five features of the height map around every cell, on three scales, give a cost vector
``c_c`` of 15 entries per cell; the terrain cost is ``c_t = w1 . c_c``:

1. standard deviation of the heights around the cell,
2. highest cell in an area in front of the cell (above the cell's own height),
3. highest cell in an area behind the cell (above the cell's own height),
4. slope of a plane fitted by least squares (angle, rad),
5. curvature of a quadric fitted by least squares (Frobenius norm of the Hessian, 1/m).

Everything is vectorised over the whole map with separable ``scipy.ndimage`` filters; there is
no Python loop over cells. "Front" is +x of the world (the courses run along +x); pass
``heading`` = pi to evaluate a course that runs along -x.

Cells whose height is NaN (unknown, or removed from the map) get the cost ``cost_unknown``, and
so do the cells within ``unknown_radius`` of them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from footfall.hal.types import HeightMap

FEATURES = ("std", "front", "behind", "slope", "curvature")


@dataclass
class TerrainCostParams:
    # half-widths of the three square windows [m]
    scales: tuple = (0.02, 0.04, 0.08)
    # a feature equal to its reference value costs 1; costs saturate at ``clip``
    reference: tuple = (0.02, 0.04, 0.04, np.deg2rad(25.0), 8.0)
    clip: float = 2.0
    # w1: one weight per (scale, feature), shape (3, 5); row = scale, column = feature
    weights: np.ndarray = field(default_factory=lambda: np.array([
        [1.0, 1.5, 1.5, 1.0, 0.5],
        [0.7, 1.0, 1.0, 0.7, 0.3],
        [0.4, 0.5, 0.5, 0.4, 0.2],
    ]))
    heading: float = 0.0  # 0: front is +x; pi: front is -x
    cost_unknown: float = 20.0
    unknown_radius: float = 0.03


@dataclass
class CostMap:
    """Per-cell terrain cost on the height map's grid."""

    cost: np.ndarray  # (nx, ny)
    resolution: float
    origin: tuple
    features: np.ndarray | None = None  # (3, 5, nx, ny) raw features, when kept
    unknown: np.ndarray | None = None  # (nx, ny) bool: NaN cells and their neighbourhood

    def at(self, x, y):
        nx, ny = self.cost.shape
        i = np.clip(np.rint((np.asarray(x) - self.origin[0]) / self.resolution), 0, nx - 1).astype(int)
        j = np.clip(np.rint((np.asarray(y) - self.origin[1]) / self.resolution), 0, ny - 1).astype(int)
        return self.cost[i, j]


def _fill_nan(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nan = ~np.isfinite(h)
    if not nan.any():
        return h, nan
    if nan.all():
        return np.zeros_like(h), nan
    # nearest known cell's height
    idx = ndimage.distance_transform_edt(nan, return_distances=False, return_indices=True)
    return h[tuple(idx)], nan


def _box(h: np.ndarray, k: int) -> np.ndarray:
    """Mean over a (2k+1)^2 window."""
    return ndimage.uniform_filter(h, size=2 * k + 1, mode="nearest")


def _corr(h: np.ndarray, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
    """Separable correlation: kernel ``kx`` along axis 0 (x), ``ky`` along axis 1 (y)."""
    t = ndimage.correlate1d(h, kx, axis=0, mode="nearest")
    return ndimage.correlate1d(t, ky, axis=1, mode="nearest")


def _shifted_max(m: np.ndarray, offset: int, axis: int) -> np.ndarray:
    """``out[i] = m[i + offset]`` along ``axis``, clamped at the edges."""
    n = m.shape[axis]
    idx = np.clip(np.arange(n) + offset, 0, n - 1)
    return np.take(m, idx, axis=axis)


def features_at_scale(h: np.ndarray, res: float, half: float, heading: float = 0.0) -> np.ndarray:
    """(5, nx, ny) raw features of a NaN-free height array for one window half-width [m]."""
    k = max(1, int(round(half / res)))
    n = 2 * k + 1
    off = np.arange(-k, k + 1) * res  # cell offsets [m]
    ones = np.full(n, 1.0 / n)
    out = np.empty((5,) + h.shape)
    # centre heights on their mean so E[h^2] - E[h]^2 does not lose precision
    hc = h - float(np.mean(h))
    mean = _box(hc, k)
    var = _box(hc * hc, k) - mean * mean
    out[0] = np.sqrt(np.maximum(var, 0.0))
    # highest cell in front / behind: max over y in the window, then a window of n cells along x
    # starting one cell ahead (behind) of the evaluated cell
    my = ndimage.maximum_filter1d(h, size=n, axis=1, mode="nearest")
    mx = ndimage.maximum_filter1d(my, size=n, axis=0, mode="nearest")  # centred on i
    ahead = _shifted_max(mx, k + 1, 0)  # covers i+1 .. i+2k+1
    back = _shifted_max(mx, -(k + 1), 0)  # covers i-2k-1 .. i-1
    if np.cos(heading) < 0:
        ahead, back = back, ahead
    out[1] = np.maximum(ahead - h, 0.0)
    out[2] = np.maximum(back - h, 0.0)
    # plane fit h = a + bx + cy over the window: with a symmetric window the normal equations
    # decouple, b = sum(x h) / sum(x^2) (per row, averaged over the rows)
    sxx = float(np.sum(off * off))
    b = _corr(hc, off / sxx, ones)
    c = _corr(hc, ones, off / sxx)
    out[3] = np.arctan(np.hypot(b, c))
    # quadric fit h = a + bx + cy + d x^2 + e y^2 + f xy; the x^2 term decouples from the
    # constant after centring x^2 on its window mean
    q = off * off - np.mean(off * off)
    sqq = float(np.sum(q * q))
    d = _corr(hc, q / sqq, ones)
    e = _corr(hc, ones, q / sqq)
    f = _corr(hc, off / sxx, off / sxx)
    out[4] = np.sqrt((2 * d) ** 2 + (2 * e) ** 2 + 2 * f * f)
    return out


def terrain_cost(height_map: HeightMap, params: TerrainCostParams | None = None,
                 keep_features: bool = False) -> CostMap:
    """The weighted 15-feature terrain cost of every cell of ``height_map``."""
    p = params or TerrainCostParams()
    h, nan = _fill_nan(np.asarray(height_map.heights, dtype=float))
    res = float(height_map.resolution)
    w = np.asarray(p.weights, dtype=float).reshape(len(p.scales), len(FEATURES))
    ref = np.asarray(p.reference, dtype=float)
    cost = np.zeros(h.shape)
    feats = np.empty((len(p.scales), len(FEATURES)) + h.shape) if keep_features else None
    for s, half in enumerate(p.scales):
        f = features_at_scale(h, res, half, p.heading)
        if feats is not None:
            feats[s] = f
        for j in range(len(FEATURES)):
            if w[s, j] != 0.0:
                cost += w[s, j] * np.minimum(f[j] / ref[j], p.clip)
    unknown = None
    if nan.any():
        r = max(0, int(round(p.unknown_radius / res)))
        unknown = ndimage.binary_dilation(nan, structure=np.ones((2 * r + 1, 2 * r + 1), bool)) if r else nan
        cost[unknown] = p.cost_unknown
    return CostMap(cost, res, tuple(height_map.origin), feats, unknown)
