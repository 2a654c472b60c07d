"""``--map lidar``: the robot stands for one lidar rotation and maps the terrain ahead itself."""
from __future__ import annotations

import sys

import numpy as np

from .scheduler import SteppedClock
from .session import Session


def lidar_survey(opt, model, backend, est, terrain, truth, start_body):
    """Stand still for one lidar rotation and fuse every scan into a height map at the estimated pose.

    Returns the map for the planner (small holes filled) and its accuracy against the terrain.
    """
    from footfall.estimation.elevation_map import ElevationMapParams, ElevationMapper
    from footfall.hal.types import Plan, State

    sim = backend.sim
    lidar = sim.enable_lidar(seed=opt.seed)
    stand = Plan([State(truth.feet.copy(), start_body.copy(), None, 0.0),
                  State(truth.feet.copy(), start_body.copy(), None, lidar.params.spin_period_s + 0.1)])
    session = Session(model, opt.vmc, stand, est)
    mapper = ElevationMapper.like(terrain.true_map, ElevationMapParams(resolution=terrain.true_map.resolution))
    points = [0]

    def on_tick(t, frame, state, cmd):
        for scan in frame.scans:
            points[0] += mapper.add_scan(scan, base_pose=(state.position, state.orientation),
                                         base_cov=state.covariance)

    session.scheduler(backend.hal, SteppedClock(), on_tick=on_tick).run(lidar.params.spin_period_s + 0.1)
    raw = mapper.height_map()
    hm = mapper.height_map(fill_holes=3)
    info = {"source": "lidar", "scans": lidar.n_scans, "points": int(points[0]),
            **map_accuracy(raw, terrain.true_map.heights, start_body.position[0], planner=hm),
            "cast_time_ms_per_scan": round(1e3 * lidar.cast_time_s / max(lidar.n_scans, 1), 2)}
    if opt.progress:
        sys.stderr.write(f"[footfall] lidar map: {info['scans']} scans, coverage {info['coverage']:.0%}, "
                         f"RMS height error {info['rms_height_error_m']} m\n")
    return hm, info


def standing_survey(cfg, terrain, seed: int = 0, params=None):
    """The lidar map of one rotation from the robot standing still at the terrain's start, its
    pose the simulator's truth (the mapping alone, without the estimator or the walk's settling):
    ``(mapper, start x)``. ``footfall map-check`` and the map tests use it."""
    from footfall.estimation.elevation_map import ElevationMapParams, ElevationMapper
    from footfall.robots.model import RobotModel
    from footfall.sim_backends.pybullet_backend import PybulletRobot, SimOptions

    sim = PybulletRobot(cfg, terrain, SimOptions(noise=False, seed=seed), q0=RobotModel(cfg).nominal_q())
    try:
        lidar = sim.enable_lidar(seed=seed)
        truth = sim.ground_truth(feet=False)
        p = params or ElevationMapParams()
        p.resolution = terrain.true_map.resolution
        mapper = ElevationMapper.like(terrain.true_map, p)
        for scan in lidar.rotation():
            mapper.add_scan(scan, base_pose=(truth.position, truth.orientation))
        return mapper, float(truth.position[0])
    finally:
        sim.close()


def map_accuracy(raw, true_heights, x_start: float, planner=None) -> dict:
    """The report's map figures: coverage, and the RMS height error everywhere, in the 3 m ahead
    of ``x_start``, off the terrain's edges and on them; with the map's marks, the share of the
    observed cells marked, the RMS error on the unmarked and the marked ones and, given the
    ``planner``'s map (holes filled), the share of its known cells marked."""
    from scipy import ndimage

    def rms(mask):
        e = raw.heights[mask] - true_heights[mask]
        return round(float(np.sqrt(np.mean(e ** 2))), 5) if e.size else None

    seen = np.isfinite(raw.heights)
    xs = raw.origin[0] + np.arange(raw.heights.shape[0]) * raw.resolution
    near = seen & ((xs > x_start) & (xs < x_start + 3.0))[:, None]  # the region the robot will walk
    th = true_heights
    edge = ndimage.binary_dilation(np.abs(ndimage.sobel(th, 0)) + np.abs(ndimage.sobel(th, 1)) > 0.01, iterations=2)
    out = {"observed_cells": int(seen.sum()), "coverage": round(float(seen.mean()), 4),
           "rms_height_error_m": rms(seen), "rms_height_error_ahead_m": rms(near),
           "rms_height_error_off_edges_m": rms(seen & ~edge), "rms_height_error_at_edges_m": rms(seen & edge)}
    if raw.marked is not None:
        marked = seen & raw.marked
        out.update({"marked_cells": int(marked.sum()),
                    "marked_fraction": round(float(marked.sum() / max(seen.sum(), 1)), 4),
                    "rms_height_error_unmarked_m": rms(seen & ~marked),
                    "rms_height_error_marked_m": rms(marked),
                    "edge_cells_unmarked": int((seen & edge & ~marked).sum())})
    if planner is not None and planner.marked is not None:
        known = np.isfinite(planner.heights)
        out["marked_fraction_planner_map"] = round(float((planner.marked & known).sum() / max(known.sum(), 1)), 4)
    return out
