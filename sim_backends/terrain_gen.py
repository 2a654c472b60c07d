"""Generated height maps for campaigns, in the manner of legged_gym's terrain curriculum.

``generate(kind, difficulty, seed)`` returns a :class:`GeneratedTerrain`: a 1 cm height grid
indexed ``[i, j]`` = world ``(x, y) = origin + (i, j) * resolution`` (axis 0 is x, the walking
direction; axis 1 is y), its origin (the world position of cell ``[0, 0]``), a start and a goal
on flat ground 0.6 m inside the low-x and high-x edges, and the facts of the course (``meta``).
``save(terrain, path)`` writes it as ``path`` (``.npy``) plus the sidecar ``path`` with the suffix
``.json`` (``resolution``, ``origin``, ``start``, ``goal``, ``kind``, ``difficulty``, ``seed``,
``meta``): the format ``--terrain FILE`` reads (:func:`footfall.sim_backends.scenarios.load_terrain_file`).

Every course is 2 m wide, starts and ends with 1.2 m of flat ground and is deterministic per
``(kind, difficulty, seed)``. ``difficulty`` D in [0, 1] scales (the seed draws the rest):

- ``rough``: smooth undulation of amplitude ``0.005 + 0.03 D`` m (peak to mean) and blocks
  (0.1-0.3 m across) up to ``0.02 + 0.08 D`` m high, ``2 + 8 D`` blocks per m^2.
- ``stairs``: 4 steps up, a 1.4 m landing, 4 steps down; rise ``0.04 + 0.12 D`` m (10 cm at
  D = 0.5, 16 cm at 1), run 0.30 m.
- ``gaps``: 3 trenches 0.5 m deep across the whole course, 1.0-1.2 m apart; width
  ``0.04 + 0.16 D`` m (12 cm at D = 0.5, 20 cm at 1).
- ``stones``: a pit (about 1.8 m) 0.5 m deep crossed on rows of square stones; gaps between stones
  ``0.02 + 0.08 D`` m, stone side ``0.30 - 0.10 D`` m, stone heights jittered by +-``0.04 D`` m.
- ``ramps``: up a ramp, a 1.4 m plateau, down a ramp; slope ``4 + 16 D`` degrees (20 at D = 1),
  each ramp 1.2 m long, shorter where it would rise more than 0.35 m.
- ``mixed``: one section each of rough (1.2 m), stairs (3 up, 1.2 m landing, 3 down), a gap and
  ramps (1.0 m plateau), in a seeded order, all at D (about 10 m).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("rough", "stairs", "gaps", "stones", "ramps", "mixed")
RESOLUTION = 0.01
WIDTH = 2.0  # across the course [m]
LEAD = 1.2  # flat ground at each end [m]
PIT = 0.5  # depth of trenches and pits [m]
RUN = 0.30  # stair run [m]


@dataclass
class GeneratedTerrain:
    kind: str
    difficulty: float
    seed: int
    heights: np.ndarray  # (nx, ny), axis 0 = x
    resolution: float
    origin: tuple  # world (x, y) of cell [0, 0]
    start: tuple  # (x, y, yaw)
    goal: tuple  # (x, y)
    meta: dict = field(default_factory=dict)

    def sidecar(self) -> dict:
        return {"resolution": self.resolution, "origin": list(self.origin), "start": list(self.start),
                "goal": list(self.goal), "kind": self.kind, "difficulty": self.difficulty, "seed": self.seed,
                "meta": self.meta}


def rise_of(difficulty: float) -> float:
    return 0.04 + 0.12 * difficulty


def gap_width_of(difficulty: float) -> float:
    return 0.04 + 0.16 * difficulty


def slope_of(difficulty: float) -> float:
    """Ramp slope [deg]."""
    return 4.0 + 16.0 * difficulty


def describe(kind: str, difficulty: float) -> str:
    """What ``difficulty`` means for ``kind``, in a few words ("rise 10 cm")."""
    d = float(difficulty)
    if kind == "rough":
        return f"blocks <= {100 * (0.02 + 0.08 * d):.0f} cm, undulation {100 * (0.005 + 0.03 * d):.1f} cm"
    if kind == "stairs":
        return f"4 x {100 * rise_of(d):.0f} cm up and down"
    if kind == "gaps":
        return f"3 trenches {100 * gap_width_of(d):.0f} cm wide"
    if kind == "stones":
        return f"stones {100 * (0.30 - 0.10 * d):.0f} cm, gaps {100 * (0.02 + 0.08 * d):.0f} cm"
    if kind == "ramps":
        return f"{slope_of(d):.0f} deg up and down"
    if kind == "mixed":
        return f"rough, stairs {100 * rise_of(d):.0f} cm, gap {100 * gap_width_of(d):.0f} cm, {slope_of(d):.0f} deg"
    raise ValueError(f"unknown terrain kind '{kind}'")


# ------------------------------------------------------------------ sections: (profile, meta)
# Each section builder returns heights (n, ny) starting at height 0 relative to the course so far,
# and facts; sections are laid one after another along x.

def _ny() -> int:
    return int(round(WIDTH / RESOLUTION)) + 1


def _cells(length: float) -> int:
    return max(1, int(round(length / RESOLUTION)))


def _rough(d: float, rng, length: float = 2.0):
    from scipy import ndimage

    n, ny = _cells(length), _ny()
    amp = 0.005 + 0.03 * d
    noise = ndimage.gaussian_filter(rng.normal(0.0, 1.0, (n, ny)), sigma=0.15 / RESOLUTION, mode="wrap")
    h = amp * noise / max(float(np.abs(noise).max()), 1e-9)
    hmax = 0.02 + 0.08 * d
    count = int(round((2 + 8 * d) * length * WIDTH))
    xs = np.arange(n)[:, None] * RESOLUTION
    ys = np.arange(ny)[None, :] * RESOLUTION
    blocks = np.zeros((n, ny))  # overlapping blocks: the higher one (they do not stack)
    for _ in range(count):
        cx, cy = rng.uniform(0.0, length), rng.uniform(0.0, WIDTH)
        a, b = rng.uniform(0.05, 0.15, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        c, s = math.cos(yaw), math.sin(yaw)
        lx = c * (xs - cx) + s * (ys - cy)
        ly = -s * (xs - cx) + c * (ys - cy)
        inside = (np.abs(lx) <= a) & (np.abs(ly) <= b)
        blocks = np.where(inside, np.maximum(blocks, rng.uniform(0.3, 1.0) * hmax), blocks)
    h = h + blocks
    # ease in and out so the section meets the flat ground at the same level
    ramp = np.clip(np.minimum(np.arange(n), n - 1 - np.arange(n)) * RESOLUTION / 0.1, 0.0, 1.0)[:, None]
    return h * ramp, {"undulation_m": round(amp, 4), "block_height_max_m": round(hmax, 4), "blocks": count}


def _stairs(d: float, rng, steps: int = 4, landing: float = 1.4):
    rise = rise_of(d)
    ny = _ny()
    prof = []
    for k in range(steps):
        prof += [(k + 1) * rise] * _cells(RUN)
    prof += [steps * rise] * _cells(landing - RUN)
    for k in range(steps):
        prof += [(steps - 1 - k) * rise] * _cells(RUN)
    h = np.repeat(np.array(prof)[:, None], ny, axis=1)
    return h, {"rise_m": round(rise, 4), "run_m": RUN, "steps_up": steps, "steps_down": steps}


def _gap(d: float, rng, after: float = 1.3):
    w = gap_width_of(d)
    ny = _ny()
    nw = _cells(w)
    h = np.zeros((nw + _cells(after), ny))
    h[:nw] = -PIT
    return h, {"width_m": round(nw * RESOLUTION, 4), "depth_m": PIT}


def _stones(d: float, rng, length: float = 1.8):
    gap = 0.02 + 0.08 * d
    side = 0.30 - 0.10 * d
    jitter = 0.04 * d
    pitch = side + gap
    rows = max(1, int((length - gap) / pitch))
    ny = _ny()
    h = np.full((_cells(gap + rows * pitch), ny), -PIT)
    for r in range(rows):
        i0, i1 = _cells(gap + r * pitch), _cells(gap + r * pitch + side)
        y = rng.uniform(-1.0, 0.0) * pitch
        while y < WIDTH:
            j0, j1 = max(0, int(round(y / RESOLUTION))), min(ny, int(round((y + side) / RESOLUTION)))
            if j1 > j0:
                h[i0:i1, j0:j1] = rng.uniform(-jitter, jitter)
            y += pitch + rng.uniform(-0.3, 0.3) * gap
    return h, {"gap_m": round(gap, 4), "stone_m": round(side, 4), "jitter_m": round(jitter, 4), "rows": rows,
               "pit_m": round(len(h) * RESOLUTION, 3), "depth_m": PIT}


def _ramps(d: float, rng, plateau: float = 1.4):
    slope = slope_of(d)
    t = math.tan(math.radians(slope))
    length = min(1.2, 0.35 / t)
    n, ny = _cells(length), _ny()
    up = (np.arange(1, n + 1) * RESOLUTION) * t
    top = up[-1]
    prof = np.concatenate([up, np.full(_cells(plateau), top), top - up])
    return np.repeat(prof[:, None], ny, axis=1), {"slope_deg": round(slope, 3), "height_m": round(float(top), 4),
                                                  "length_m": round(length, 4)}


def generate(kind: str, difficulty: float, seed: int = 0) -> GeneratedTerrain:
    """The course ``kind`` at ``difficulty`` (0-1), drawn from ``seed``."""
    if kind not in KINDS:
        raise ValueError(f"unknown terrain kind '{kind}'; valid kinds: {', '.join(KINDS)}")
    d = float(difficulty)
    if not (math.isfinite(d) and 0.0 <= d <= 1.0):
        raise ValueError(f"difficulty must be a number in [0, 1], got {difficulty!r}")
    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    ny = _ny()
    parts, meta = [np.zeros((_cells(LEAD), ny))], {"sections": []}
    if kind == "gaps":
        order = ["gaps"] * 3
    elif kind == "mixed":
        order = list(rng.permutation(["rough", "stairs", "gaps", "ramps"]))
    else:
        order = [kind]
    x = LEAD
    for name in order:
        short = kind == "mixed"
        if name == "gaps":
            sec, facts = _gap(d, rng, after=rng.uniform(1.0, 1.2))
        elif name == "stairs":
            sec, facts = _stairs(d, rng, steps=3 if short else 4, landing=1.2 if short else 1.4)
        elif name == "rough":
            sec, facts = _rough(d, rng, length=1.2 if short else 2.0)
        elif name == "ramps":
            sec, facts = _ramps(d, rng, plateau=1.0 if short else 1.4)
        else:
            sec, facts = _stones(d, rng)
        facts = {"kind": str(name), "x_m": round(x, 3), **facts}
        meta["sections"].append(facts)
        parts.append(sec)
        x += len(sec) * RESOLUTION
    parts.append(np.zeros((_cells(LEAD), ny)))
    h = np.concatenate(parts, axis=0)
    nx = h.shape[0]
    origin = (0.0, -(ny - 1) * RESOLUTION / 2)
    length = (nx - 1) * RESOLUTION
    stairs = [s for s in meta["sections"] if s["kind"] == "stairs"]
    if stairs:
        meta["rise_m"] = stairs[0]["rise_m"]
        meta["steps_up"] = sum(s["steps_up"] for s in stairs)
        meta["steps_down"] = sum(s["steps_down"] for s in stairs)
    return GeneratedTerrain(kind, d, int(seed), np.round(h, 6), RESOLUTION, origin,
                            (0.6, 0.0, 0.0), (round(length - 0.6, 4), 0.0), meta)


def save(t: GeneratedTerrain, path, overwrite: bool = False) -> tuple[Path, Path]:
    """Write ``path`` (.npy heights) and its sidecar ``.json``; refuse existing files unless
    ``overwrite``. Returns both paths."""
    p = Path(path)
    if p.suffix.lower() != ".npy":
        raise ValueError(f"{p}: the output must be a .npy file (its sidecar .json is written beside it)")
    side = p.with_suffix(".json")
    for q in (p, side):
        if q.exists() and not overwrite:
            raise ValueError(f"{q} exists; pass --overwrite to replace it")
    np.save(p, t.heights)
    side.write_text(json.dumps(t.sidecar(), indent=1) + "\n")
    return p, side
