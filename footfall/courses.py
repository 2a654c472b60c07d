"""The ground a run walks on: the scenarios by name, a user's height-map file, the start pose."""
from __future__ import annotations

import math

import numpy as np

from .errors import UserError


def scenario_names() -> tuple:
    try:
        from footfall.sim_backends import scenarios
    except ImportError:
        return ("flat",)
    return ("flat",) + tuple(s for s in scenarios.SCENARIOS if s != "flat")


def make_terrain(name: str, seed: int, cfg):
    from footfall.sim_backends import terrain as T
    if name == "flat":
        return T.flat(seed=seed)
    try:
        from footfall.sim_backends import scenarios
    except ImportError:
        scenarios = None
    valid = ("flat",) + tuple(s for s in getattr(scenarios, "SCENARIOS", ()) if s != "flat")
    if scenarios is None or name not in valid:
        raise UserError(f"unknown scenario '{name}'; valid scenarios: {', '.join(valid)}")
    return scenarios.make_terrain(name, seed, cfg)


def terrain_for(opt, cfg):
    """The run's ground: ``opt.terrain`` (a user's height-map file, read at ``opt.terrain_resolution``
    and ``opt.terrain_scale``) or the scenario ``opt.scenario`` with ``opt.seed`` (a RunOptions)."""
    if not opt.terrain:
        return make_terrain(opt.scenario, opt.seed, cfg)
    if opt.scenario != "flat":
        raise UserError(f"--terrain {opt.terrain} replaces --scenario {opt.scenario}: give one of them")
    from footfall.sim_backends.scenarios import load_terrain_file
    try:
        return load_terrain_file(opt.terrain, resolution=opt.terrain_resolution, scale=opt.terrain_scale)
    except ValueError as e:
        raise UserError(str(e)) from None


def start_pose(terrain, start) -> np.ndarray:
    """``--start X Y [YAW]`` as (x, y, yaw), checked to lie on the terrain."""
    s = [float(v) for v in start]
    if len(s) not in (2, 3) or not all(math.isfinite(v) for v in s):
        raise UserError(f"--start {' '.join(map(str, start))}: expected X Y [YAW], finite numbers")
    if not terrain.true_map.contains(s[0], s[1]):
        x0, x1, y0, y1 = terrain.true_map.extent
        raise UserError(f"start ({s[0]:.2f}, {s[1]:.2f}) is outside the terrain "
                        f"(x in [{x0:.2f}, {x1:.2f}], y in [{y0:.2f}, {y1:.2f}])")
    return np.array(s + [0.0] * (3 - len(s)))
