"""The test courses of Winkler et al. (Table I) and a few more, randomised by seed.

``make_terrain(name, seed, robot_cfg)`` returns a :class:`~footfall.sim_backends.terrain.Terrain`
whose ``boxes`` the simulator builds, whose ``true_map`` is the ground with everything on it,
and whose ``planner_map`` is the 1 cm map "made offline": the perceived boxes only, plus
Gaussian perception noise (``NOISE`` m). The seed moves the objects, changes their sizes and
perturbs the start pose; every course has a suggested ``goal``.

- ``flat``: :func:`~footfall.sim_backends.terrain.flat` (no goal: the built-in crawl walks it).
- ``obstacles``: flat ground with random wood planks and stones up to 20 % of the leg length
  high, all unperceived (absent from the planner's map).
- ``stepping-stones``: two pallets 1.2 m apart joined by sparse stones 0.08 m lower than the
  pallets; two stones are removed (``removals``) once the front legs have passed them.
- ``pallet``: one 1.2 x 0.8 x 0.15 m pallet across the course; the goal is beyond it.
- ``two-pallets``: a second pallet stacked on the first, offset 0.4 m along the course (two
  0.15 m steps); the goal is on the top pallet.
- ``stairs``: steps of run 0.30 m and rise 0.08 m up to a landing (the goal).

The pallet courses are corridors just wide enough that the body path must cross the pallet
rather than walk round it (beyond the map the simulator's ground plane continues).

``load_terrain_file(path, resolution=None, origin=None, scale=None)`` reads a user's height map:
``.npy`` (heights in m, with ``resolution`` and ``origin`` given or in a sidecar ``.json``), ``.npz``
(arrays ``heights``, ``resolution``, optional ``origin``) or a grey-scale ``.png`` (``scale`` m for
white, ``resolution`` from the arguments or the sidecar). Anything unusable raises
:class:`TerrainFileError` (a ValueError) with one line naming the file and the field: at most
:data:`MAX_TERRAIN_CELLS` cells (half of what pybullet's height field takes), finite heights
within 1 km, a resolution in [0.1 mm, 1 m], an origin of two finite numbers within 1 km.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from footfall.hal.types import HeightMap

from .terrain import Box, Removal, Terrain, boxes_to_map, flat

SCENARIOS = ("flat", "obstacles", "stepping-stones", "pallet", "two-pallets", "stairs")
RESOLUTION = 0.01
NOISE = 0.003  # perception noise of the offline map, standard deviation [m]
PALLET = (1.2, 0.8, 0.15)  # length along the course, width, height [m]
CORRIDOR = 0.04  # map margin beside the pallets [m]: the course is a walkway

_DEFAULT_LEG = 0.75
_DEFAULT_HALF_WIDTH = 0.33


def _robot_dims(robot_cfg) -> tuple[float, float, float]:
    """(leg length, half stance width, half stance length) of the robot (HyQ's when None)."""
    if robot_cfg is None:
        return _DEFAULT_LEG, _DEFAULT_HALF_WIDTH, 0.3735
    st = np.asarray(robot_cfg.stance, float)
    return float(robot_cfg.leg_length), float(np.max(np.abs(st[:, 1]))), float(np.max(np.abs(st[:, 0])))


def _grid(x0: float, x1: float, half_y: float, res: float = RESOLUTION) -> HeightMap:
    nx = int(round((x1 - x0) / res)) + 1
    ny = int(round(2 * half_y / res)) + 1
    return HeightMap(np.zeros((nx, ny)), res, (x0, -half_y))


def _finish(name: str, base: HeightMap, boxes: list, start, goal, seed: int, rng, removals=()) -> Terrain:
    true_h = boxes_to_map(base, boxes)
    perceived = boxes_to_map(base, boxes, perceived_only=True)
    noisy = perceived + rng.normal(0.0, NOISE, perceived.shape)
    true_map = HeightMap(true_h, base.resolution, base.origin)
    planner_map = HeightMap(noisy, base.resolution, base.origin, variance=np.full(noisy.shape, NOISE ** 2))
    return Terrain(name, true_map, planner_map, boxes=list(boxes), start=np.asarray(start, float),
                   goal=np.asarray(goal, float), removals=list(removals), seed=seed)


def _start(rng, x: float = 0.0, y: float = 0.0) -> np.ndarray:
    return np.array([x + rng.uniform(-0.05, 0.05), y + rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1)])


def _slab(name: str, x0: float, x1: float, y0: float, y1: float, z0: float, z1: float, yaw: float = 0.0,
          perceived: bool = True) -> Box:
    return Box(np.array([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2]),
               np.array([(x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2]), yaw, perceived, name)


# --------------------------------------------------------------------------- courses
def obstacles(seed: int = 0, robot_cfg=None) -> Terrain:
    rng = np.random.default_rng(seed)
    leg, hw, _ = _robot_dims(robot_cfg)
    base = _grid(-1.0, 4.5, max(1.25, hw + 0.9))
    start = _start(rng)
    goal = np.array([3.0 + rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)])
    boxes = []
    for n in range(int(rng.integers(8, 15))):
        h = rng.uniform(0.02, 0.20 * leg)
        if rng.random() < 0.5:  # a wood plank
            half = np.array([rng.uniform(0.05, 0.25), rng.uniform(0.03, 0.10), h / 2])
            kind = "wood"
        else:  # a stone
            a = rng.uniform(0.03, 0.08)
            half = np.array([a, a * rng.uniform(0.7, 1.3), h / 2])
            kind = "stone"
        c = np.array([rng.uniform(0.7, 2.8), rng.uniform(-0.6, 0.6), h / 2])
        boxes.append(Box(c, half, float(rng.uniform(-np.pi, np.pi)), perceived=False, name=f"{kind}{n}"))
    return _finish("obstacles", base, boxes, start, goal, seed, rng)


def pallet(seed: int = 0, robot_cfg=None) -> Terrain:
    rng = np.random.default_rng(seed)
    _, hw, _ = _robot_dims(robot_cfg)
    L, W, H = PALLET
    half_y = W / 2 + CORRIDOR
    x0 = 1.0 + rng.uniform(-0.1, 0.1)
    y0 = rng.uniform(-0.04, 0.04)
    base = _grid(-1.0, x0 + L + 1.8, half_y)
    p = Box(np.array([x0 + L / 2, y0, H / 2]), np.array([L / 2, W / 2, H / 2]), float(rng.uniform(-0.03, 0.03)),
            name="pallet")
    goal = np.array([x0 + L + 1.0, y0])
    return _finish("pallet", base, [p], _start(rng), goal, seed, rng)


def two_pallets(seed: int = 0, robot_cfg=None) -> Terrain:
    rng = np.random.default_rng(seed)
    _, hw, hl = _robot_dims(robot_cfg)
    L, W, H = PALLET
    half_y = W / 2 + CORRIDOR
    x0 = 1.0 + rng.uniform(-0.1, 0.1)
    y0 = rng.uniform(-0.04, 0.04)
    off = 0.4
    base = _grid(-1.0, x0 + off + L + 1.0, half_y)
    bottom = Box(np.array([x0 + L / 2, y0, H / 2]), np.array([L / 2, W / 2, H / 2]), name="pallet")
    top = Box(np.array([x0 + off + L / 2, y0, 1.5 * H]), np.array([L / 2, W / 2, H / 2]), name="pallet-top")
    # on the top pallet, all four feet on it
    goal = np.array([x0 + off + L / 2 + min(0.1, L / 2 - hl - 0.12), y0])
    return _finish("two-pallets", base, [bottom, top], _start(rng), goal, seed, rng)


def stepping_stones(seed: int = 0, robot_cfg=None) -> Terrain:
    rng = np.random.default_rng(seed)
    _, hw, hl = _robot_dims(robot_cfg)
    L, W, H = PALLET
    gap = 1.2
    drop = 0.08
    xa = -L / 2  # the robot starts in the middle of the first pallet
    xb = xa + L + gap
    half_y = W / 2 + CORRIDOR  # just past the pallets: the floor beside the stones is no walkway
    base = _grid(-1.0, xb + L + 0.4, half_y)
    boxes = [_slab("pallet-a", xa, xa + L, -W / 2, W / 2, 0.0, H),
             _slab("pallet-b", xb, xb + L, -W / 2, W / 2, 0.0, H)]
    top = H - drop
    stones = []
    # two sparse rows under the feet's tracks, plus a few strays
    for side in (1.0, -1.0):
        x = xa + L + rng.uniform(0.06, 0.12)
        while x < xb - 0.08:
            a = rng.uniform(0.06, 0.085)
            cx = x + a
            if cx + a > xb - 0.02:
                break
            cy = side * min(hw + rng.uniform(-0.05, 0.03), half_y - a)
            stones.append(_slab("stone", cx - a, cx + a, cy - a, cy + a, 0.0, top,
                                float(rng.uniform(-0.3, 0.3))))
            x = cx + a + rng.uniform(0.05, 0.11)
    for _ in range(int(rng.integers(2, 5))):
        a = rng.uniform(0.05, 0.08)
        cx, cy = rng.uniform(xa + L + 0.1, xb - 0.1), rng.uniform(-hw + 0.12, hw - 0.12)
        stones.append(_slab("stone", cx - a, cx + a, cy - a, cy + a, 0.0, top, float(rng.uniform(-0.5, 0.5))))
    for n, s in enumerate(stones):
        s.name = f"stone{n}"
    boxes += stones
    # remove one stone of each row among the first ones, after the front feet passed them
    removals = []
    for side in (1.0, -1.0):
        row = [k for k, b in enumerate(boxes) if b.name.startswith("stone") and b.center[1] * side > hw / 2]
        row.sort(key=lambda k: boxes[k].center[0])
        if len(row) >= 3:
            k = row[1 + int(rng.integers(0, min(2, len(row) - 2)))]
            removals.append(Removal(box=k, after_x=float(boxes[k].center[0] - hl + 0.12)))
    start = _start(rng, x=xa + L / 2)
    goal = np.array([xb + L / 2, rng.uniform(-0.05, 0.05)])
    return _finish("stepping-stones", base, boxes, start, goal, seed, rng, removals)


def stairs(seed: int = 0, robot_cfg=None) -> Terrain:
    rng = np.random.default_rng(seed)
    _, hw, hl = _robot_dims(robot_cfg)
    run, rise = 0.30, 0.08
    n = int(rng.integers(4, 7))
    x0 = 0.8 + rng.uniform(-0.1, 0.1)
    width = 2 * (hw + 0.3)
    landing = max(1.5, 2 * hl + 0.6)
    half_y = width / 2 + 0.2
    base = _grid(-1.0, x0 + n * run + landing + 0.3, half_y)
    boxes = []
    for k in range(n):
        x1 = x0 + (k + 1) * run if k < n - 1 else x0 + k * run + landing
        boxes.append(_slab(f"step{k}", x0 + k * run, x1, -width / 2, width / 2, 0.0, (k + 1) * rise))
    goal = np.array([x0 + (n - 1) * run + landing / 2, rng.uniform(-0.05, 0.05)])
    t = _finish("stairs", base, boxes, _start(rng), goal, seed, rng)
    t.meta = {"rise": rise, "run": run, "steps": n, "x0": x0}
    return t


_BUILDERS = {"obstacles": obstacles, "stepping-stones": stepping_stones, "pallet": pallet,
             "two-pallets": two_pallets, "stairs": stairs}


def make_terrain(name: str, seed: int = 0, robot_cfg=None) -> Terrain:
    """The course ``name`` (one of :data:`SCENARIOS`) randomised by ``seed``."""
    key = name.lower().replace("_", "-")
    if key == "flat":
        t = flat(seed=seed)
        t.planner_map = HeightMap(t.planner_map.heights + np.random.default_rng(seed).normal(
            0.0, NOISE, t.planner_map.heights.shape), t.planner_map.resolution, t.planner_map.origin)
        return t
    if key not in _BUILDERS:
        raise ValueError(f"unknown scenario '{name}'; valid scenarios: {', '.join(SCENARIOS)}")
    return _BUILDERS[key](seed, robot_cfg)


# --------------------------------------------------------------------------- user files
# pybullet hands a height field to its physics server through one command-stream buffer
# (SHARED_MEMORY_MAX_STREAM_CHUNK_SIZE: 8 MiB, 1 MiB on macOS), 4 bytes a cell. A bigger field
# is cut off and the rest read from beyond the buffer: measured with pybullet 3.2.7 on Linux,
# 1448 x 1448 (2 096 704 cells) is built right, 1449 x 1449 (2 099 601) and 100 x 20 973 come out
# as garbage (the robot falls through the ground, no error), and from about 2800 x 2800 in
# `footfall run` (4000 x 4000 in a bare process) pybullet segfaults. Files are refused at half
# that limit, which also bounds the planner's memory (about 4 GB at 1448 x 1448).
PYBULLET_HEIGHTFIELD_CELLS = (1 if sys.platform == "darwin" else 8) * 1024 * 1024 // 4
MAX_TERRAIN_CELLS = PYBULLET_HEIGHTFIELD_CELLS // 2  # 1 048 576: e.g. 1024 x 1024
RESOLUTION_RANGE = (1e-4, 1.0)  # cell size [m]
MAX_COORDINATE = 1000.0  # |origin| and |height| [m]
MAX_SCALE = 100.0  # PNG: metres for white


class TerrainFileError(ValueError):
    """A height-map file (or its sidecar) that cannot be used: one line naming the file."""


def _sidecar(path: Path) -> tuple[dict, Path | None]:
    for cand in (path.with_suffix(".json"), path.with_name(path.name + ".json")):
        if cand.exists():
            try:
                d = json.loads(cand.read_bytes().decode("utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
                raise TerrainFileError(f"terrain sidecar {cand}: not valid JSON ({_one_line(e)})") from None
            if not isinstance(d, dict):
                raise TerrainFileError(f"terrain sidecar {cand}: expected a JSON object, got {type(d).__name__}")
            return d, cand
    return {}, None


def _one_line(e) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def _show(v) -> str:
    text = repr(v.tolist() if isinstance(v, np.ndarray) else v)
    return text if len(text) <= 60 else text[:57] + "..."


def _number(value, field: str, where: str, lo: float, hi: float, unit: str) -> float:
    """``value`` (a JSON number, a float argument or a one-element numeric array) in [lo, hi]."""
    v = value
    if isinstance(v, np.ndarray):
        v = v.reshape(-1)[0] if v.size == 1 and v.dtype.kind in "iuf" else None
    ok = v is not None and not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, float, np.integer, np.floating))
    if ok:
        v = float(v)
        ok = bool(np.isfinite(v)) and lo <= v <= hi
    if not ok:
        raise TerrainFileError(f"{where}: {field} must be one number in [{lo:g}, {hi:g}] {unit}, got {_show(value)}")
    return v


def _origin(value, field: str, where: str) -> tuple:
    a = value
    if isinstance(a, np.ndarray):
        a = a.reshape(-1).tolist() if a.dtype.kind in "iuf" else None
    ok = isinstance(a, (list, tuple)) and len(a) == 2 and all(
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) for v in a)
    if ok:
        a = (float(a[0]), float(a[1]))
        ok = all(np.isfinite(v) and abs(v) <= MAX_COORDINATE for v in a)
    if not ok:
        raise TerrainFileError(f"{where}: {field} must be two finite numbers [x, y] within +-{MAX_COORDINATE:g} m, "
                               f"got {_show(value)}")
    return a


def _pose(value, field: str, where: str, hm: HeightMap, yaw: bool) -> np.ndarray:
    """A sidecar's start ([x, y] or [x, y, yaw]) or goal ([x, y]): finite, on the map."""
    shape = "[x, y] or [x, y, yaw]" if yaw else "[x, y]"
    ok = isinstance(value, (list, tuple)) and len(value) in ((2, 3) if yaw else (2,)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value)
    if not ok:
        raise TerrainFileError(f"{where}: {field} must be {shape} (finite numbers, m and rad), got {_show(value)}")
    x0, x1, y0, y1 = hm.extent
    if not (x0 <= value[0] <= x1 and y0 <= value[1] <= y1):
        raise TerrainFileError(f"{where}: {field} ({value[0]:g}, {value[1]:g}) is outside the map "
                               f"(x {x0:.2f}..{x1:.2f} m, y {y0:.2f}..{y1:.2f} m)")
    v = [float(a) for a in value]
    return np.array(v + [0.0] * (yaw and len(v) == 2))


def _check_shape(p: Path, shape, dtype, max_cells: int) -> None:
    """Before the heights are read: a 2-D grid of numbers, at least 2 x 2, at most ``max_cells``."""
    if dtype is not None and (dtype.kind not in "biuf" or dtype.hasobject):
        raise TerrainFileError(f"terrain file {p}: heights must be numbers, found an array of {dtype}")
    shape = tuple(int(n) for n in shape)
    if len(shape) != 2 or min(shape) < 2:
        raise TerrainFileError(f"terrain file {p}: expected a 2-D height grid of at least 2 x 2 cells, "
                               f"got shape {shape}")
    cells = shape[0] * shape[1]
    if cells > max_cells:
        raise TerrainFileError(
            f"terrain file {p}: {shape[0]} x {shape[1]} = {cells} cells is too large; at most {max_cells} "
            f"cells (e.g. 1024 x 1024; pybullet's height field breaks above {PYBULLET_HEIGHTFIELD_CELLS}): "
            "use a coarser resolution or crop it")


def _npy_header(f):
    """(shape, dtype) from an open .npy stream, without reading the data."""
    version = np.lib.format.read_magic(f)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = read(f)
    return shape, dtype


def _png_size(p: Path) -> tuple[int, int]:
    """(height, width) from a PNG's IHDR chunk, without decoding the image."""
    with open(p, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise TerrainFileError(f"terrain file {p}: cannot read it (not a PNG file)")
    return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")


def load_terrain_file(path, resolution: float | None = None, origin=None, scale: float | None = None,
                      max_cells: int = MAX_TERRAIN_CELLS) -> Terrain:
    """A :class:`Terrain` from a height-map file (see the module doc for the formats).

    The map is both the simulator's ground (``use_heightfield``) and the planner's map. Heights
    are indexed ``[i, j]``: axis 0 is world x, axis 1 world y, and cell ``[i, j]`` is centred at
    ``origin + (i, j) * resolution`` (``origin`` is cell ``[0, 0]``'s centre; default: x 0, the map
    centred on y 0). A PNG's rows run from +y (top) to -y, its columns along +x. The start is the
    sidecar's ``start`` ([x, y] or [x, y, yaw]), else 0.6 m inside the low-x edge; the goal the
    sidecar's ``goal``, else 0.6 m inside the high-x edge; both centred in y by default.
    Every problem (unreadable file or sidecar, a grid that is not 2-D or larger than
    ``max_cells``, non-numeric, non-finite or absurd heights, resolution, origin or scale) raises
    :class:`TerrainFileError` (a ValueError) with one line naming the file and the field, before
    the heights are read where the file's header tells the size.
    """
    p = Path(path)
    if not p.is_file():
        raise TerrainFileError(f"terrain file {p}: not found" if not p.exists() else f"terrain file {p}: not a file")
    side, side_path = _sidecar(p)
    in_side = f"terrain sidecar {side_path}" if side_path else ""
    in_args = f"terrain file {p}"
    suffix = p.suffix.lower()
    res_from = (in_args, "resolution")
    origin_from = (in_args, "origin")
    try:
        if suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                if "heights" not in z.files:
                    raise TerrainFileError(f"terrain file {p}: an .npz needs an array 'heights' "
                                           f"(found {', '.join(z.files) or 'nothing'})")
                small = {}
                for key in ("heights", "resolution", "origin"):
                    if key in z.files:
                        with z.zip.open(key + ".npy") as f:
                            small[key] = _npy_header(f)
                _check_shape(p, *small["heights"], max_cells)
                for key in ("resolution", "origin"):
                    if key in small and int(np.prod(small[key][0])) > 16:
                        raise TerrainFileError(f"terrain file {p}: '{key}' must be a number or a pair, "
                                               f"got an array of shape {tuple(small[key][0])}")
                heights = np.asarray(z["heights"], float)
                if resolution is None and "resolution" in z.files:
                    resolution, res_from = z["resolution"], (in_args, "array 'resolution'")
                if origin is None and "origin" in z.files:
                    origin, origin_from = z["origin"], (in_args, "array 'origin'")
        elif suffix == ".npy":
            with open(p, "rb") as f:
                _check_shape(p, *_npy_header(f), max_cells)
            heights = np.asarray(np.load(p, allow_pickle=False), float)
        elif suffix == ".png":
            _check_shape(p, _png_size(p), None, max_cells)
            if scale is None and "scale" in side:
                scale = _number(side["scale"], '"scale"', in_side, 1e-6, MAX_SCALE, "m")
            elif scale is not None:
                scale = _number(scale, "scale", in_args, 1e-6, MAX_SCALE, "m")
            if scale is None:
                raise TerrainFileError(f"terrain file {p}: a PNG needs a scale (metres for white), "
                                       "as an argument or in a sidecar .json")
            import matplotlib.image as mpimg
            img = np.asarray(mpimg.imread(str(p)), float)
            if img.ndim == 3:  # grey + alpha: the grey; RGB(A): the mean of the colours
                img = img[..., 0] if img.shape[2] <= 2 else img[..., :3].mean(axis=2)
            # image rows run top to bottom = +y to -y; columns = +x: make (x, y) indexing
            heights = img[::-1, :].T * scale
        else:
            raise TerrainFileError(f"terrain file {p}: unsupported format '{p.suffix}' (use .npy, .npz or .png)")
    except TerrainFileError:
        raise
    except MemoryError:
        raise TerrainFileError(f"terrain file {p}: cannot read it (out of memory)") from None
    except Exception as e:  # noqa: BLE001 - only decoding happens above: numpy, zipfile, zlib, PIL
        raise TerrainFileError(f"terrain file {p}: cannot read it ({type(e).__name__}: {_one_line(e)})") from None
    _check_shape(p, heights.shape, heights.dtype, max_cells)  # what was decoded
    if not np.isfinite(heights).all():
        bad = int(np.count_nonzero(~np.isfinite(heights)))
        raise TerrainFileError(f"terrain file {p}: heights contain NaN or infinite values ({bad} cells)")
    if np.abs(heights).max() > MAX_COORDINATE:
        raise TerrainFileError(f"terrain file {p}: heights must lie within +-{MAX_COORDINATE:g} m, "
                               f"found {float(np.abs(heights).max()):g} m")
    if resolution is None and "resolution" in side:
        resolution, res_from = side["resolution"], (in_side, '"resolution"')
    if origin is None and "origin" in side:
        origin, origin_from = side["origin"], (in_side, '"origin"')
    if resolution is None:
        raise TerrainFileError(f"terrain file {p}: resolution unknown: pass it, or store it in the .npz or "
                               "a sidecar .json ({\"resolution\": 0.01, \"origin\": [x, y]})")
    resolution = _number(resolution, res_from[1], res_from[0], *RESOLUTION_RANGE, "m")
    nx, ny = heights.shape
    if origin is None:
        origin = (0.0, -(ny - 1) * resolution / 2)
    else:
        origin = _origin(origin, origin_from[1], origin_from[0])
    hm = HeightMap(heights, resolution, origin)
    x0, x1, y0, y1 = hm.extent
    yc = (y0 + y1) / 2
    inset = min(0.6, (x1 - x0) / 4)
    start = np.array([x0 + inset, yc, 0.0])
    goal = np.array([x1 - inset, yc])
    if "start" in side:
        start = _pose(side["start"], '"start"', in_side, hm, yaw=True)
    if "goal" in side:
        goal = _pose(side["goal"], '"goal"', in_side, hm, yaw=False)
    return Terrain(f"file:{p.name}", hm, HeightMap(heights.copy(), resolution, origin), start=start, goal=goal,
                   use_heightfield=True, meta=_stairs_meta(side.get("meta"), hm, start[:2], goal))


def _stairs_meta(meta, hm: HeightMap, start, goal) -> dict:
    """Stairs facts for the run report (``rise``, ``steps`` up, ``steps_down``): from the sidecar's
    ``meta`` (``rise_m``, ``steps_up``, ``steps_down``, as ``footfall terrain generate`` writes
    them), else found on the straight line from start to goal: flights of three or more rises in
    a row the same way (treads of 15 cm or more), of one size (within 20 %, above 3 cm, each
    within 2 cm of run), counted up and down; {} when there are none."""
    if isinstance(meta, dict) and isinstance(meta.get("rise_m"), (int, float)) and meta["rise_m"] > 0:
        up, down = meta.get("steps_up", 0), meta.get("steps_down", 0)
        if isinstance(up, int) and isinstance(down, int):
            return {"rise": float(meta["rise_m"]), "steps": up, "steps_down": down}
    a, b = np.asarray(start, float), np.asarray(goal, float)
    L = float(np.hypot(*(b - a)))
    if L < 0.1:
        return {}
    s = np.arange(0.0, L, 0.5 * hm.resolution)
    z = np.asarray(hm.height(a[0] + (b[0] - a[0]) * s / L, a[1] + (b[1] - a[1]) * s / L), float)
    k = max(1, int(round(0.02 / (0.5 * hm.resolution))))
    jump = z[k:] - z[:-k]
    from scipy import ndimage
    rises, where = [], []
    for big in (jump > 0.03, jump < -0.03):  # a rise, then a drop 2 cm on, are two
        labels, n = ndimage.label(big)
        for i in range(1, n + 1):
            idx = np.flatnonzero(labels == i)
            rises.append(jump[idx[np.argmax(np.abs(jump[idx]))]])
            where.append(s[idx[0]])
    if not rises:
        return {}
    order = np.argsort(where)
    rises, where, n = np.array(rises)[order], np.array(where)[order], len(rises)
    # flights: three or more rises in a row the same way, treads of 15 cm or more between them
    # (a block or a trench rises and drops; blocks stacked at random seldom make three)
    flight = np.zeros(n, bool)
    start = 0
    for i in range(1, n + 1):
        if (i == n or np.sign(rises[i]) != np.sign(rises[i - 1]) or where[i] - where[i - 1] < 0.15
                or abs(abs(rises[i]) - abs(rises[start])) > 0.2 * abs(rises[start])):
            if i - start >= 3:
                flight[start:i] = True
            start = i
    if not flight.any():
        return {}
    rises = rises[flight]
    size = float(np.median(np.abs(rises)))
    return {"rise": size, "steps": int(np.sum(rises > 0)), "steps_down": int(np.sum(rises < 0))}
