"""What a simulated world is made of, as the pybullet backend and the planner see it.

A :class:`Terrain` carries two height maps: ``true_map`` is the ground as the simulator has it,
``planner_map`` is what the robot was given "offline" (perception noise, no unperceived
objects). The simulator builds ``boxes`` (static boxes, sharp edges) on top of a ground plane,
or the ``true_map`` as a height field when ``use_heightfield`` is set. ``removals`` are
scripted changes during the run (the stepping stones taken away after the front legs used them).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from footfall.hal.types import HeightMap


@dataclass
class Box:
    center: np.ndarray  # (3,) world
    half_extents: np.ndarray  # (3,)
    yaw: float = 0.0
    perceived: bool = True  # False: in the simulator, not in the planner's map
    name: str = ""


@dataclass
class Removal:
    """Remove box ``box`` once the base has passed ``after_x`` (and front feet have used it)."""

    box: int
    after_x: float


@dataclass
class Terrain:
    name: str
    true_map: HeightMap
    planner_map: HeightMap
    boxes: list = field(default_factory=list)
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))  # x, y, yaw
    goal: np.ndarray | None = None  # x, y suggested by the scenario
    removals: list = field(default_factory=list)
    use_heightfield: bool = False
    seed: int = 0
    meta: dict = field(default_factory=dict)  # course facts for the report (stairs: rise, steps)

    def ground_height(self, x: float, y: float) -> float:
        return float(self.true_map.height(x, y))


def flat(size_x: float = 6.0, size_y: float = 3.0, resolution: float = 0.01, x0: float = -1.0,
         seed: int = 0) -> Terrain:
    nx, ny = int(round(size_x / resolution)) + 1, int(round(size_y / resolution)) + 1
    hm = HeightMap(np.zeros((nx, ny)), resolution, (x0, -size_y / 2))
    return Terrain("flat", hm, HeightMap(hm.heights.copy(), resolution, hm.origin), seed=seed)


def boxes_to_map(base: HeightMap, boxes, perceived_only: bool = False) -> np.ndarray:
    """Rasterise axis-aligned (yaw 0) or rotated boxes onto a copy of ``base`` heights."""
    h = base.heights.copy()
    nx, ny = h.shape
    xs = base.origin[0] + np.arange(nx) * base.resolution
    ys = base.origin[1] + np.arange(ny) * base.resolution
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    for b in boxes:
        if perceived_only and not b.perceived:
            continue
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        dx, dy = X - b.center[0], Y - b.center[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        inside = (np.abs(lx) <= b.half_extents[0]) & (np.abs(ly) <= b.half_extents[1])
        top = b.center[2] + b.half_extents[2]
        h[inside] = np.maximum(h[inside], top)
    return h
