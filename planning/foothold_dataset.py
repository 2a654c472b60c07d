"""Self-supervised foothold dataset (Chen et al., section IV.A) and the heuristic labeller.

**Submaps.** Each foot's search region is a narrow rectangle centred on its nominal foothold:
30 cells forward by 8 cells across at 1 cm (the forward workspace matters more than the
lateral one). A submap is stored as an (8, 30) array, row = lateral offset, column = forward
offset in the robot's heading frame::

    dy = (row - 4) * 0.01 m      dx = (col - 15) * 0.01 m      nominal cell = (4, 15)

Four submaps (leg order LF, RF, LH, RH) are an array (4, 8, 30); class ``row * 30 + col`` in
0..239 names a cell. :func:`stitch` stacks them into the (32, 30) map and pads one column each
side to the CNN's 32 x 32 input, heights relative to the mean of the four submaps.

**Labels** (:func:`label_submaps`), from the submaps alone so that the label is a function of
the CNN's input:

1. traversability of every cell from three features over the foot's 5 x 5 cell footprint:
   roughness (residual standard deviation of a fitted plane), slope (of that plane) and step
   height (largest height difference to a cell of the footprint). A cell is *valid* when each
   feature is below its critical value; its score is 1 minus the weighted mean of the
   feature/critical ratios.
2. the energy-efficient stance: a plane through the four submaps' median heights at the
   nominal footholds of :data:`~footfall.planning.stance.EFFICIENT` is the ground the body
   keeps its COG height over; a cell is *stance-feasible* when its height lies within
   ``[-below, +above]`` of that plane, so that the leg stays near the efficient, nearly
   stretched posture instead of over-stretching into a hole or folding onto a high step.
3. the feasibility score ``F = 1 - omega * d / D``: ``d`` the Manhattan distance (cells) to the
   nominal cell, ``D = (30 + 8) / 2 = 19`` cells, half the sum of the region's length and width
   (the paper's normaliser; it is the largest ``d`` in the region, so ``F`` is in [0, 1] for
   ``omega = 1``). The label is the valid, stance-feasible cell of highest ``F``; ties go to
   the cell not ahead of the nominal one (the paper's ``omega`` penalises forward distance),
   then not to its left, then the lowest index. With no such cell the label is the cell of
   best traversability score and the leg is flagged ``valid = False``.

**Terrains.** Samples come from :mod:`~footfall.planning.foothold_terrain` (course-like
kinds rasterised as the simulator's courses build them, and procedural ones; mirrored, tilted,
offset and perceived with Gaussian or lidar-like noise). COG poses are sampled along each map,
heading within +-0.15 rad, and the submaps are read around the efficient stance's nominal
footholds; all poses of a map are labelled in one vectorised pass.

:func:`build_dataset` writes ``foothold_dataset.npz`` and ``manifest.json`` (counts, seed,
parameters, the npz's SHA-256); :func:`load_dataset` checks both and raises ``ValueError`` with
one clear message on anything missing, unreadable or inconsistent.
"""
from __future__ import annotations

import hashlib
import json
import math
import sys
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from footfall.hal.types import HeightMap

from .foothold_terrain import TERRAIN_KINDS, TERRAIN_WEIGHTS, make_sample_terrain, terrain_seed
from .stance import EFFICIENT, NominalStance

RES = 0.01
SUB_ROWS, SUB_COLS = 8, 30  # lateral x forward cells
NOM_ROW, NOM_COL = 4, 15
N_CLASSES = SUB_ROWS * SUB_COLS  # 240
INPUT = 32
D_NORM = (SUB_ROWS + SUB_COLS) / 2.0  # 19 cells
HEIGHT_SCALE = 0.1  # input heights in units of 10 cm
HEIGHT_CLIP = 10.0  # +-1 m (at +-0.3 m, 7 % of the benchmark ramps' legs had clipped cells)
NOMINAL_CLASS = NOM_ROW * SUB_COLS + NOM_COL
KEEP_EASY = 0.1  # fraction of the easy poses kept in a dataset
EASY_RADIUS = 0.02 + 1e-9  # easy: every leg's label within 2 cm of its nominal foothold [m]
DATASET_FILE = "foothold_dataset.npz"
MANIFEST_FILE = "manifest.json"
FORMAT = "footfall-foothold-dataset/1"

_rows = np.arange(SUB_ROWS)[:, None] - NOM_ROW
_cols = np.arange(SUB_COLS)[None, :] - NOM_COL
DIST = (np.abs(_rows) + np.abs(_cols)).astype(float)  # (8, 30) Manhattan distance in cells
OFFSETS = np.stack(np.broadcast_arrays(_cols * RES, _rows * RES), axis=-1).reshape(N_CLASSES, 2)  # (dx, dy)
DIST_M = np.hypot(OFFSETS[:, 0], OFFSETS[:, 1])  # (240,) Euclidean distance to the nominal cell [m]
# tie-breaks: not ahead of the nominal cell, then not to its left
_TIE = -1e-3 * (_cols > 0) - 1e-4 * (_rows > 0)


@dataclass
class LabelParams:
    footprint: int = 2  # half side of the foot's window [cells]
    rough_crit: float = 0.012  # residual std of the plane [m]
    slope_crit: float = math.radians(20.0)
    step_crit: float = 0.03  # height difference inside the footprint [m]
    w_rough: float = 1.0
    w_slope: float = 1.0
    w_step: float = 1.0
    below: float = 0.03  # a foothold this far under the stance plane over-stretches the leg [m]
    above: float = 0.04  # ... this far over it folds the leg out of the efficient posture [m]
    omega: float = 1.0


# --------------------------------------------------------------------------- submaps
def cell_offsets(cls) -> np.ndarray:
    """(..., 2) forward/lateral offsets [m] of class indices from the nominal foothold."""
    return OFFSETS[np.asarray(cls, int)]


def extract_submaps(height_map: HeightMap, nominal_xy, yaw: float = 0.0) -> np.ndarray:
    """(4, 8, 30) heights around the four nominal footholds (world (4, 2)), heading ``yaw``.

    Nearest-cell sampling of the map on the rotated search grid; cells off the map are NaN.
    """
    nominal_xy = np.asarray(nominal_xy, float).reshape(4, 2)
    c, s = math.cos(yaw), math.sin(yaw)
    dx = OFFSETS[:, 0].reshape(SUB_ROWS, SUB_COLS)
    dy = OFFSETS[:, 1].reshape(SUB_ROWS, SUB_COLS)
    X = nominal_xy[:, 0, None, None] + c * dx - s * dy
    Y = nominal_xy[:, 1, None, None] + s * dx + c * dy
    h = np.asarray(height_map.heights)
    nx, ny = h.shape
    fi = (X - height_map.origin[0]) / height_map.resolution
    fj = (Y - height_map.origin[1]) / height_map.resolution
    i = np.rint(fi).astype(int)
    j = np.rint(fj).astype(int)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    out = np.full(X.shape, np.nan)
    out[inside] = h[i[inside], j[inside]]
    return out


def reference_height(submaps: np.ndarray) -> float:
    """Mean height of the four submaps (NaN cells ignored): the zero of the CNN input."""
    a = np.asarray(submaps, float)
    v = float(np.nanmean(a)) if np.isfinite(a).any() else 0.0
    return v


def stitch(submaps: np.ndarray) -> np.ndarray:
    """(32, 32) float32 CNN input from (4, 8, 30) heights (or (N, 4, 8, 30) -> (N, 32, 32)).

    Heights relative to the mean of the four submaps, in units of 10 cm, clipped to
    +-``HEIGHT_CLIP`` (+-1 m; unknown cells: -1 m, a hole); the submaps stacked LF, RF, LH, RH
    into 32 rows x 30 columns and one zero column padded on each side.
    """
    a = np.asarray(submaps, np.float32)
    batched = a.ndim == 4
    if not batched:
        a = a[None]
    if a.shape[1:] != (4, SUB_ROWS, SUB_COLS):
        raise ValueError(f"submaps must be (4, {SUB_ROWS}, {SUB_COLS}), got {a.shape[1:]}")
    flat = a.reshape(len(a), -1)
    if np.isfinite(a).all():
        ref = flat.mean(axis=1)
    else:
        with np.errstate(all="ignore"):
            ref = np.nanmean(np.where(np.isfinite(flat), flat, np.nan), axis=1)
        ref = np.where(np.isfinite(ref), ref, 0.0)
    rel = (a - ref[:, None, None, None]) / HEIGHT_SCALE
    rel = np.nan_to_num(rel, nan=-HEIGHT_CLIP, posinf=HEIGHT_CLIP, neginf=-HEIGHT_CLIP)
    np.clip(rel, -HEIGHT_CLIP, HEIGHT_CLIP, out=rel)
    out = np.zeros((len(a), INPUT, INPUT), np.float32)
    pad = (INPUT - SUB_COLS) // 2
    out[:, :, pad:pad + SUB_COLS] = rel.reshape(len(a), 4 * SUB_ROWS, SUB_COLS)
    return out if batched else out[0]


# --------------------------------------------------------------------------- labeller
def traversability(submaps: np.ndarray, p: LabelParams | None = None) -> dict:
    """Roughness, slope, step height, score and validity of every cell of (4, 8, 30) submaps
    (or a batch (N, 4, 8, 30): every map the same shape as the input)."""
    p = p or LabelParams()
    h = np.asarray(submaps, float)
    single = h.ndim == 3
    if single:
        h = h[None]
    unknown = ~np.isfinite(h)
    if unknown.any():  # unknown cells: the lowest known height of their sample, then not valid
        with np.errstate(all="ignore"):
            low = np.nanmin(np.where(unknown, np.nan, h).reshape(len(h), -1), axis=1)
        low = np.where(np.isfinite(low), low, 0.0)
        h = np.where(unknown, low[:, None, None, None], h)
    k = p.footprint
    n = 2 * k + 1
    size = (1, 1, n, n)
    step = np.maximum(ndimage.maximum_filter(h, size=size, mode="nearest") - h,
                      h - ndimage.minimum_filter(h, size=size, mode="nearest"))
    off = np.arange(-k, k + 1) * RES
    sxx = float(np.sum(off * off))
    ones = np.full(n, 1.0 / n)
    hc = h - np.mean(h, axis=(2, 3), keepdims=True)

    def corr(a, kr, kc):
        t = ndimage.correlate1d(a, kr, axis=2, mode="nearest")
        return ndimage.correlate1d(t, kc, axis=3, mode="nearest")

    mean = ndimage.uniform_filter(hc, size=size, mode="nearest")
    var = ndimage.uniform_filter(hc * hc, size=size, mode="nearest") - mean * mean
    gy = corr(hc, off / sxx, ones)  # along rows (lateral)
    gx = corr(hc, ones, off / sxx)  # along columns (forward)
    slope = np.arctan(np.hypot(gx, gy))
    vx = sxx / n  # mean square offset
    rough = np.sqrt(np.maximum(var - (gx * gx + gy * gy) * vx, 0.0))
    ratios = (p.w_rough * rough / p.rough_crit + p.w_slope * slope / p.slope_crit
              + p.w_step * step / p.step_crit) / (p.w_rough + p.w_slope + p.w_step)
    valid = (rough < p.rough_crit) & (slope < p.slope_crit) & (step < p.step_crit)
    if unknown.any():
        valid &= ~ndimage.binary_dilation(unknown, structure=np.ones(size, bool))
    out = {"rough": rough, "slope": slope, "step": step, "score": np.clip(1.0 - ratios, 0.0, 1.0),
           "valid": valid, "heights": h}
    return {key: v[0] for key, v in out.items()} if single else out


def stance_plane(submaps: np.ndarray, stance: NominalStance = EFFICIENT) -> np.ndarray:
    """Height of the plane the efficient stance keeps its COG height over, per cell: a plane
    through the four submaps' median heights at the nominal footholds ((4, 8, 30) or batched)."""
    a = np.asarray(submaps, float)
    single = a.ndim == 3
    a = a.reshape(-1, 4, SUB_ROWS * SUB_COLS)
    if np.isfinite(a).all():
        med = np.median(a, axis=2)
    else:
        with np.errstate(all="ignore"):
            med = np.nanmedian(a, axis=2)
            fill = np.nanmean(med, axis=1, keepdims=True)
        med = np.where(np.isfinite(med), med, np.where(np.isfinite(fill), fill, 0.0))
    xy = stance.footholds()
    coef = med @ np.linalg.pinv(np.column_stack([np.ones(4), xy])).T  # (N, 3)
    dx = OFFSETS[:, 0].reshape(SUB_ROWS, SUB_COLS)
    dy = OFFSETS[:, 1].reshape(SUB_ROWS, SUB_COLS)
    gx = (xy[:, 0, None, None] + dx)[None]
    gy = (xy[:, 1, None, None] + dy)[None]
    plane = coef[:, 0, None, None, None] + coef[:, 1, None, None, None] * gx + coef[:, 2, None, None, None] * gy
    return plane[0] if single else plane


def feasibility_score(omega: float = 1.0) -> np.ndarray:
    """(8, 30) ``F = 1 - omega d / D``."""
    return 1.0 - omega * DIST / D_NORM


def label_submaps(submaps: np.ndarray, params: LabelParams | None = None,
                  stance: NominalStance = EFFICIENT) -> dict:
    """Labels of four submaps: ``{"labels": (4,) int, "valid": (4,) bool, ...maps}``; a batch
    (N, 4, 8, 30) gives (N, 4) labels and validity (one vectorised pass)."""
    p = params or LabelParams()
    t = traversability(submaps, p)
    plane = stance_plane(submaps, stance)
    dz = t["heights"] - plane
    feasible = (dz >= -p.below) & (dz <= p.above)
    ok = t["valid"] & feasible
    lead = ok.shape[:-2]
    key = np.where(ok, feasibility_score(p.omega) + _TIE, -np.inf).reshape(*lead, -1)
    labels = np.argmax(key, axis=-1)
    valid = np.isfinite(np.take_along_axis(key, labels[..., None], axis=-1)[..., 0])
    if not valid.all():
        fallback = np.argmax((t["score"] - 1e-3 * DIST).reshape(*lead, -1), axis=-1)
        labels = np.where(valid, labels, fallback)
    return {"labels": labels.astype(np.int64), "valid": valid, "ok": ok, "feasible": feasible,
            "traversable": t["valid"], "score": t["score"], "plane": plane}


class HeuristicFootholdSelector:
    """The labeller as a selector: ``select(submaps (4, 8, 30)) -> (4, 2)`` offsets [m] (dx, dy)
    from the nominal footholds in the heading frame (the same interface as the CNN's)."""

    name = "heuristic"

    def __init__(self, params: LabelParams | None = None, stance: NominalStance = EFFICIENT):
        self.params = params or LabelParams()
        self.stance = stance

    def select_classes(self, submaps) -> np.ndarray:
        return label_submaps(submaps, self.params, self.stance)["labels"]

    def select(self, submaps) -> np.ndarray:
        return OFFSETS[self.select_classes(submaps)]


def select_footholds(height_map: HeightMap, cog_xy, yaw: float, selector,
                     stance: NominalStance = EFFICIENT) -> np.ndarray:
    """(4, 3) world footholds (x, y, ground z) the selector picks around the stance at a COG pose."""
    nominal = stance.world_footholds(cog_xy, yaw)
    sub = extract_submaps(height_map, nominal, yaw)
    off = np.asarray(selector.select(sub), float)
    c, s = math.cos(yaw), math.sin(yaw)
    xy = nominal + off @ np.array([[c, -s], [s, c]]).T
    i, j = height_map.index(xy[:, 0], xy[:, 1])
    return np.column_stack([xy, np.asarray(height_map.heights)[i, j]])


# --------------------------------------------------------------------------- sets
def sample_poses(rng, xr, yr, n: int) -> np.ndarray:
    """(n, 3) COG x, y, yaw: x across the range, y within it, heading +-0.15 rad."""
    return np.column_stack([rng.uniform(*xr, n), rng.uniform(*yr, n), rng.uniform(-0.15, 0.15, n)])


def _progress(done: int, total: int, t0: float, what: str) -> None:
    frac = done / max(total, 1)
    bar = "#" * int(30 * frac)
    el = time.perf_counter() - t0
    eta = el / frac - el if frac > 0 else 0.0
    sys.stderr.write(f"\r{what} [{bar:<30}] {100 * frac:5.1f}% {done}/{total} {el:5.1f}s eta {eta:4.0f}s")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def terrain_samples(hm: HeightMap, xr, yr, rng, m: int, params: LabelParams | None = None,
                    stance: NominalStance = EFFICIENT, keep_easy: float = KEEP_EASY) -> tuple:
    """Up to ``m`` labelled samples on one map: (submaps (k, 4, 8, 30), labels, valid, poses).

    A pose where every leg's label lies within 2 cm of its nominal foothold (the nominal
    foothold itself would pass the 2 cm metric) is kept with probability ``keep_easy`` only.
    """
    poses = sample_poses(rng, xr, yr, 6 * m)
    sub = np.stack([extract_submaps(hm, stance.world_footholds((x, y), yaw), yaw) for x, y, yaw in poses])
    if not np.isfinite(sub).all():  # off the map: keep the sample's lowest known height
        with np.errstate(all="ignore"):
            low = np.nanmin(sub.reshape(len(sub), -1), axis=1)
        sub = np.where(np.isfinite(sub), sub, np.where(np.isfinite(low), low, 0.0)[:, None, None, None])
    sub = sub.astype(np.float32)  # the label is the labeller's on exactly the stored input
    lab = label_submaps(sub, params, stance)
    easy = np.all(DIST_M[lab["labels"]] <= EASY_RADIUS, axis=1)
    keep = np.flatnonzero(~easy | (rng.random(len(sub)) < keep_easy))[:m]
    return sub[keep], lab["labels"][keep], lab["valid"][keep], poses[keep]


def generate(samples: int, seed: int, per_terrain: int = 40, params: LabelParams | None = None,
             stance: NominalStance = EFFICIENT, progress: bool = False, kinds=None,
             keep_easy: float = KEEP_EASY, benchmark: bool = False, weights=None) -> dict:
    """Arrays of a set (not saved): submaps, labels, valid, kind, group, pose.

    Terrains come from :mod:`~footfall.planning.foothold_terrain` (kinds drawn with ``weights``,
    the training mix by default); ``benchmark=True`` draws terrain seeds from the benchmark's
    half of the seed space, which training sets never use.
    """
    if samples < 1:
        raise ValueError("samples must be at least 1")
    p = params or LabelParams()
    kinds = list(kinds or TERRAIN_KINDS)
    unknown = [k for k in kinds if k not in TERRAIN_KINDS]
    if unknown:
        raise ValueError(f"unknown terrain kind '{unknown[0]}'; valid: {', '.join(TERRAIN_KINDS)}")
    ss = np.random.SeedSequence(int(seed))
    sub = np.zeros((samples, 4, SUB_ROWS, SUB_COLS), np.float32)
    labels = np.zeros((samples, 4), np.int16)
    valid = np.zeros((samples, 4), bool)
    kind_idx = np.zeros(samples, np.int8)
    group = np.zeros(samples, np.int32)
    pose = np.zeros((samples, 3), np.float32)
    t0 = time.perf_counter()
    n, g = 0, 0
    last = -1.0
    while n < samples:
        rng = np.random.default_rng(ss.spawn(1)[0])
        kind, tseed = terrain_seed(rng, kinds, TERRAIN_WEIGHTS if weights is None else weights, benchmark)
        hm, xr, yr = make_sample_terrain(kind, tseed)
        s, lab, val, ps = terrain_samples(hm, xr, yr, rng, min(per_terrain, samples - n), p, stance, keep_easy)
        k = len(s)
        sub[n:n + k], labels[n:n + k], valid[n:n + k], pose[n:n + k] = s, lab, val, ps
        kind_idx[n:n + k], group[n:n + k] = kinds.index(kind), g
        n += k
        g += 1
        if progress and (time.perf_counter() - last > 0.2 or n >= samples):
            last = time.perf_counter()
            _progress(n, samples, t0, "dataset")
    return {"submaps": sub, "labels": labels, "valid": valid, "kind": kind_idx, "group": group,
            "pose": pose, "kinds": kinds}


def _sha256(path: Path) -> str:
    hsh = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            hsh.update(chunk)
    return hsh.hexdigest()


def build_dataset(samples: int, seed: int, out_dir, progress: bool = True, per_terrain: int = 40,
                  params: LabelParams | None = None) -> dict:
    """Generate ``samples`` labelled samples reproducibly from ``seed`` into ``out_dir``.

    Writes ``foothold_dataset.npz`` and ``manifest.json``; returns the manifest.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p = params or LabelParams()
    t0 = time.perf_counter()
    d = generate(int(samples), int(seed), per_terrain, p, progress=progress)
    npz = out / DATASET_FILE
    np.savez_compressed(npz, submaps=d["submaps"], labels=d["labels"], valid=d["valid"], kind=d["kind"],
                        group=d["group"], pose=d["pose"])
    nominal = NOMINAL_CLASS
    counts = {k: int(np.sum(d["kind"] == i)) for i, k in enumerate(d["kinds"])}
    manifest = {
        "format": FORMAT, "samples": int(samples), "seed": int(seed), "per_terrain": int(per_terrain),
        "groups": int(d["group"].max()) + 1, "kinds": d["kinds"], "samples_per_kind": counts,
        "submap": [SUB_ROWS, SUB_COLS], "resolution": RES, "nominal_cell": [NOM_ROW, NOM_COL],
        "stance": asdict(EFFICIENT), "label_params": asdict(p),
        "legs_displaced": float(np.mean(d["labels"] != nominal)),
        "legs_beyond_2cm": float(np.mean(DIST_M[d["labels"]] > EASY_RADIUS)),
        "legs_without_valid_cell": float(np.mean(~d["valid"])),
        "file": DATASET_FILE, "sha256": _sha256(npz), "seconds": round(time.perf_counter() - t0, 2),
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def load_dataset(path) -> dict:
    """Arrays and manifest of a dataset directory (or its .npz); ``ValueError`` if anything is off."""
    p = Path(path)
    if p.is_dir():
        folder, npz = p, p / DATASET_FILE
    else:
        folder, npz = p.parent, p
    if not npz.is_file():
        raise ValueError(f"foothold dataset {npz}: not found (make one with `footfall foothold dataset`)")
    manifest = None
    mpath = folder / MANIFEST_FILE
    if mpath.is_file():
        try:
            manifest = json.loads(mpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"foothold dataset manifest {mpath}: not valid JSON ({e})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise ValueError(f"foothold dataset manifest {mpath}: not a {FORMAT} manifest")
        want = manifest.get("sha256")
        if want and _sha256(npz) != want:
            raise ValueError(f"foothold dataset {npz}: checksum does not match the manifest "
                             "(file corrupt or replaced)")
    try:
        with np.load(npz, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, KeyError) as e:
        raise ValueError(f"foothold dataset {npz}: cannot read it ({e})") from None
    missing = [k for k in ("submaps", "labels") if k not in data]
    if missing:
        raise ValueError(f"foothold dataset {npz}: missing arrays {', '.join(missing)}")
    s, lab = data["submaps"], data["labels"]
    if s.ndim != 4 or s.shape[1:] != (4, SUB_ROWS, SUB_COLS):
        raise ValueError(f"foothold dataset {npz}: submaps must be (N, 4, {SUB_ROWS}, {SUB_COLS}), got {s.shape}")
    if lab.shape != (len(s), 4) or (lab.size and (lab.min() < 0 or lab.max() >= N_CLASSES)):
        raise ValueError(f"foothold dataset {npz}: labels must be (N, 4) classes in 0..{N_CLASSES - 1}")
    if not np.isfinite(s).all():
        raise ValueError(f"foothold dataset {npz}: submaps contain NaN or infinite heights")
    data.setdefault("valid", np.ones(lab.shape, bool))
    data.setdefault("group", np.arange(len(s)))
    data["manifest"] = manifest or {}
    return data
