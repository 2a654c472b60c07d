"""Cell maps the foothold search reads, computed once per height map: the height a foot sphere
rests at, the cells near marks and near high step edges; and the support triangles' inscribed
radius."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from footfall.hal.types import HeightMap

from .terrain_cost import _fill_nan


def inradius(a, b, c):
    """Inscribed-circle radius of triangles (broadcast over leading axes of (…, 2) points)."""
    ab, bc, ca = b - a, c - b, a - c
    area = 0.5 * np.abs(ab[..., 0] * (-ca[..., 1]) - ab[..., 1] * (-ca[..., 0]))
    per = np.linalg.norm(ab, axis=-1) + np.linalg.norm(bc, axis=-1) + np.linalg.norm(ca, axis=-1)
    return 2.0 * area / np.maximum(per, 1e-9)


def contact_heights(height_map: HeightMap, foot_radius: float) -> np.ndarray:
    """Height a foot sphere rests at: the highest cell under its footprint."""
    h, _ = _fill_nan(np.asarray(height_map.heights, float))
    r = int(round(foot_radius / height_map.resolution))
    if r < 1:
        return h
    g = np.arange(-r, r + 1)
    disk = (g[:, None] ** 2 + g[None, :] ** 2) <= r * r
    return ndimage.maximum_filter(h, footprint=disk, mode="nearest")


def marked_footprints(height_map: HeightMap, clearance: float) -> np.ndarray | None:
    """(nx, ny) bool: marked cells and the cells within ``clearance`` of one; None: no marks."""
    if not height_map.any_marked:
        return None
    m = np.asarray(height_map.marked, dtype=bool)
    r = int(round(clearance / height_map.resolution))
    if r < 1:
        return m.copy()
    g = np.arange(-r, r + 1)
    return ndimage.binary_dilation(m, structure=(g[:, None] ** 2 + g[None, :] ** 2) <= r * r)


def near_edges(height_map: HeightMap, clearance: float, height: float) -> np.ndarray:
    """(nx, ny) bool: cells within ``clearance`` of a height change larger than ``height``."""
    h, _ = _fill_nan(np.asarray(height_map.heights, float))
    r = int(round(clearance / height_map.resolution))
    if r < 1 or not np.isfinite(height):
        return np.zeros(h.shape, dtype=bool)
    g = np.arange(-r, r + 1)
    disk = (g[:, None] ** 2 + g[None, :] ** 2) <= r * r
    hi = ndimage.maximum_filter(h, footprint=disk, mode="nearest")
    lo = ndimage.minimum_filter(h, footprint=disk, mode="nearest")
    return (hi - lo) > height
