"""Height maps the foothold data and benchmark are drawn from: one call per (kind, seed).

``make_sample_terrain(kind, seed) -> (HeightMap, x range, y range)`` gives a 1 cm map of a
terrain kind (the map the selector reads, perception noise included) and the ranges the COG is
sampled over. Nothing here imports the runtime or the simulator: the course-like kinds are
rasterised here from the same shapes as ``sim_backends.scenarios`` builds for Pegasus.

Kinds (:data:`TERRAIN_KINDS`):

- course-like: ``stairs`` (run 0.30 m, rise 0.08 m, 4-6 steps up to a landing), ``pallet``
  (1.2 x 0.8 x 0.15 m), ``two-pallets`` (a second pallet on the first, 0.4 m on),
  ``stepping-stones`` (two pallets joined by sparse stones 8 cm lower), ``obstacles`` (planks
  and stones up to 15 cm on flat ground, yawed), ``flat``;
- procedural: ``p-stairs`` (random run 0.2-0.4 m, rise 3-15 cm, up or down), ``p-blocks``
  (yawed blocks 2-15 cm), ``p-ditch`` (1-3 trenches 3-15 cm wide, 5-30 cm deep), ``p-ramp``
  (5-35 deg), ``p-rubble`` (smooth undulation 3-20 mm).

Variation on every map (the augmentation of the data, applied before labelling so every label
is the labeller's on exactly the map the CNN reads): a mirror image across the course's centre
line (half the maps), a tilt of up to 4 deg and a height offset of up to +-0.5 m, and perception
noise: plain Gaussian (0-4 mm) or, on 40 % of the maps, like the lidar map of
``estimation/``: heights averaged over 2 cm cells (a yawed edge's cell holds a mix of both
levels), 2-6 mm of noise and a few cells (0-0.5 %) with outliers of up to 5 cm.

Seeds: :func:`terrain_seed` draws a kind and a terrain seed from a generator; training sets
draw terrain seeds below ``2**30``, the benchmark's at or above it (:data:`BENCHMARK_SEED_BASE`),
so no benchmark terrain is one the training data used.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from footfall.hal.types import HeightMap

RES = 0.01
HALF_W, HALF_L = 0.2, 0.45  # Pegasus' efficient stance: half width, half length (with skew) [m]
BENCHMARK_SEED_BASE = 2 ** 30
PROCEDURAL = ("p-stairs", "p-blocks", "p-ditch", "p-ramp", "p-rubble")
COURSE_KINDS = ("stairs", "pallet", "two-pallets", "stepping-stones", "obstacles", "flat")
TERRAIN_KINDS = COURSE_KINDS + PROCEDURAL
# training weights: mostly stairs and step-like ground, some flat
TERRAIN_WEIGHTS = {"stairs": 3, "pallet": 1, "two-pallets": 1, "stepping-stones": 1.5, "obstacles": 1.5,
                   "flat": 0.5, "p-stairs": 3, "p-blocks": 2.5, "p-ditch": 1, "p-ramp": 1.5, "p-rubble": 1}


def _grid(x0, x1, half_y):
    nx = int(round((x1 - x0) / RES)) + 1
    ny = int(round(2 * half_y / RES)) + 1
    return np.meshgrid(x0 + np.arange(nx) * RES, -half_y + np.arange(ny) * RES, indexing="ij")


def _box(h, X, Y, cx, cy, ax, ay, top, yaw=0.0):
    """Raise the cells inside a (yawed) rectangle to at least ``top``."""
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly = c * (X - cx) + s * (Y - cy), -s * (X - cx) + c * (Y - cy)
    inside = (np.abs(lx) <= ax) & (np.abs(ly) <= ay)
    h[inside] = np.maximum(h[inside], top)


def _course(kind: str, rng) -> tuple:
    """(heights, X, Y, x range, y range) of a course-like kind."""
    L, W, H = 1.2, 0.8, 0.15
    if kind == "stairs":
        run, rise, n = 0.30, 0.08, int(rng.integers(4, 7))
        x0 = 0.8 + rng.uniform(-0.1, 0.1)
        landing = max(1.5, 2 * HALF_L + 0.6)
        X, Y = _grid(-1.0, x0 + n * run + landing + 0.3, HALF_W + 0.5)
        k = np.clip(np.floor((X - x0) / run) + 1, 0, n)
        h = np.where(np.abs(Y) <= HALF_W + 0.3, k * rise, 0.0)
        return h, X, Y, (-0.1, x0 + (n - 1) * run + landing / 2 + 0.1), (-0.1, 0.1)
    if kind in ("pallet", "two-pallets"):
        x0, y0 = 1.0 + rng.uniform(-0.1, 0.1), rng.uniform(-0.04, 0.04)
        X, Y = _grid(-1.0, x0 + L + 1.8, W / 2 + 0.04)
        h = np.zeros_like(X)
        yaw = rng.uniform(-0.03, 0.03) if kind == "pallet" else 0.0
        _box(h, X, Y, x0 + L / 2, y0, L / 2, W / 2, H, yaw)
        if kind == "two-pallets":
            _box(h, X, Y, x0 + 0.4 + L / 2, y0, L / 2, W / 2, 2 * H)
            return h, X, Y, (-0.1, x0 + 0.4 + L / 2 + 0.2), (-0.1, 0.1)
        return h, X, Y, (-0.1, x0 + L + 1.1), (-0.1, 0.1)
    if kind == "stepping-stones":
        xa, gap, top = -L / 2, 1.2, H - 0.08
        xb = xa + L + gap
        X, Y = _grid(-1.0, xb + L + 0.4, W / 2 + 0.04)
        h = np.zeros_like(X)
        _box(h, X, Y, xa + L / 2, 0.0, L / 2, W / 2, H)
        _box(h, X, Y, xb + L / 2, 0.0, L / 2, W / 2, H)
        for side in (1.0, -1.0):
            x = xa + L + rng.uniform(0.06, 0.12)
            while x < xb - 0.08:
                a = rng.uniform(0.06, 0.085)
                if x + 2 * a > xb - 0.02:
                    break
                cy = side * min(HALF_W + rng.uniform(-0.05, 0.03), W / 2 + 0.04 - a)
                if rng.random() > 0.15:  # now and then a stone is missing
                    _box(h, X, Y, x + a, cy, a, a, top, rng.uniform(-0.3, 0.3))
                x += 2 * a + rng.uniform(0.05, 0.11)
        for _ in range(int(rng.integers(2, 5))):
            a = rng.uniform(0.05, 0.08)
            _box(h, X, Y, rng.uniform(xa + L + 0.1, xb - 0.1), rng.uniform(-HALF_W + 0.12, HALF_W - 0.12), a, a, top,
                 rng.uniform(-0.5, 0.5))
        return h, X, Y, (0.0, xb + L / 2 + 0.1), (-0.1, 0.1)
    if kind == "obstacles":
        X, Y = _grid(-1.0, 4.5, 1.25)
        h = np.zeros_like(X)
        for _ in range(int(rng.integers(8, 15))):
            top = rng.uniform(0.02, 0.15)
            if rng.random() < 0.5:  # a plank
                ax, ay = rng.uniform(0.05, 0.25), rng.uniform(0.03, 0.10)
            else:  # a stone
                ax = rng.uniform(0.03, 0.08)
                ay = ax * rng.uniform(0.7, 1.3)
            _box(h, X, Y, rng.uniform(0.7, 2.8), rng.uniform(-0.6, 0.6), ax, ay, top, rng.uniform(-np.pi, np.pi))
        return h, X, Y, (-0.1, 3.2), (-0.25, 0.25)
    if kind == "flat":
        X, Y = _grid(-1.0, 5.0, 1.5)
        return np.zeros_like(X), X, Y, (-0.1, 3.1), (-0.3, 0.3)
    raise ValueError(f"unknown terrain kind '{kind}'; valid: {', '.join(TERRAIN_KINDS)}")


def _procedural(kind: str, rng) -> tuple:
    X, Y = _grid(-1.0, 4.0, 1.0)
    h = np.zeros_like(X)
    if kind == "p-stairs":
        run, rise = rng.uniform(0.2, 0.4), rng.uniform(0.03, 0.15) * rng.choice([1, 1, -1])
        k = np.floor((X - rng.uniform(0.3, 1.0)) / run) + 1
        h = np.clip(k, 0, int(rng.integers(3, 8))) * rise
        h -= h.min()
    elif kind == "p-blocks":
        for _ in range(int(rng.integers(10, 30))):
            _box(h, X, Y, rng.uniform(-0.5, 3.5), rng.uniform(-0.8, 0.8), rng.uniform(0.04, 0.3),
                 rng.uniform(0.04, 0.3), rng.uniform(0.02, 0.15), rng.uniform(-0.5, 0.5))
    elif kind == "p-ditch":
        for _ in range(int(rng.integers(1, 4))):
            x0, w = rng.uniform(0.0, 3.0), rng.uniform(0.03, 0.15)
            h[(X >= x0) & (X <= x0 + w)] = -rng.uniform(0.05, 0.3)
    elif kind == "p-ramp":
        x0, length = rng.uniform(0.3, 1.0), rng.uniform(0.4, 1.5)
        h = np.clip(X - x0, 0.0, length) * math.tan(math.radians(rng.uniform(5.0, 35.0)))
    elif kind == "p-rubble":
        sm = ndimage.gaussian_filter(rng.normal(0.0, 1.0, X.shape), rng.uniform(2.0, 6.0))
        h = sm / max(sm.std(), 1e-9) * rng.uniform(0.003, 0.02)
    else:
        raise ValueError(f"unknown terrain kind '{kind}'; valid: {', '.join(TERRAIN_KINDS)}")
    return h, X, Y, (-0.3, 3.3), (-0.25, 0.25)


def lidar_like(h: np.ndarray, rng) -> np.ndarray:
    """Heights as a 2 cm lidar map gives them back at 1 cm: 2 x 2 cell means (random phase),
    2-6 mm of noise and a few outliers."""
    i0, j0 = int(rng.integers(0, 2)), int(rng.integers(0, 2))
    p = np.pad(h, ((i0, 2), (j0, 2)), mode="edge")
    nx, ny = (p.shape[0] // 2) * 2, (p.shape[1] // 2) * 2
    m = p[:nx, :ny].reshape(nx // 2, 2, ny // 2, 2).mean(axis=(1, 3))
    up = np.repeat(np.repeat(m, 2, axis=0), 2, axis=1)[i0:i0 + h.shape[0], j0:j0 + h.shape[1]]
    out = up + rng.normal(0.0, rng.uniform(0.002, 0.006), h.shape)
    bad = rng.random(h.shape) < rng.uniform(0.0, 0.005)
    out[bad] += rng.uniform(-0.05, 0.05, int(bad.sum()))
    return out


def make_sample_terrain(kind: str, seed: int, vary: bool = True) -> tuple:
    """(HeightMap as perceived, COG x range, COG y range) of terrain ``kind`` drawn from ``seed``."""
    rng = np.random.default_rng(int(seed))
    h, X, Y, xr, yr = (_procedural if kind in PROCEDURAL else _course)(kind, rng)
    if vary:
        if rng.random() < 0.5:  # mirror image across the centre line (the grids are symmetric in y)
            h = h[:, ::-1].copy()
        slope = math.tan(math.radians(rng.uniform(0.0, 4.0)))
        az = rng.uniform(-np.pi, np.pi)
        h = h + slope * (math.cos(az) * X + math.sin(az) * Y) + rng.uniform(-0.5, 0.5)
        if rng.random() < 0.4:
            h = lidar_like(h, rng)
        else:
            h = h + rng.normal(0.0, rng.uniform(0.0, 0.004), h.shape)
    return HeightMap(np.asarray(h, float), RES, (float(X[0, 0]), float(Y[0, 0]))), xr, yr


def terrain_seed(rng, kinds, weights=None, benchmark: bool = False) -> tuple:
    """(kind, terrain seed) drawn from ``rng``: training seeds in [0, 2**30), benchmark seeds above."""
    kinds = list(kinds)
    w = np.array([(weights or {}).get(k, 1.0) for k in kinds], float)
    kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
    s = int(rng.integers(0, BENCHMARK_SEED_BASE))
    return kind, s + (BENCHMARK_SEED_BASE if benchmark else 0)
