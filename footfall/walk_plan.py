"""The walk's first plan: the paper's planner on the map (or the crawl), from where the robot
really stands, beginning with a stand while the joint gains ramp up."""
from __future__ import annotations

import time

import numpy as np

from .errors import UserError

STAND_S = 0.5  # after enabling, the robot stands this long where it is before the plan moves it


def paper_plan(cfg, terrain, truth, start_body, goal, planner_options: dict, foothold: str | None):
    """The paper's planner on ``terrain.planner_map``; the first state is where the robot really
    stands. Returns ``(plan, info)`` (info: the report's ``plan``). Raises UnreachableError (a
    result: no plan) or UserError (bad planner options)."""
    from footfall.planning.planner import UnreachableError, plan_with_info, replan_from

    t0 = time.perf_counter()
    start = np.array([start_body.position[0], start_body.position[1], float(terrain.start[2])])
    options = dict(planner_options)
    if foothold:
        options["foothold"] = foothold
    try:
        plan, pinfo = plan_with_info(terrain.planner_map, cfg, start, goal, options)
    except UnreachableError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None
    # start from where the feet really are: substitute each leg's foothold until its first swing
    # and let the planner recompute the body poses in between
    for leg in range(4):
        plan = replan_from(plan, 0, leg, truth.feet[leg], cfg)
    plan.states[0].body = start_body.copy()
    info = {"plan_time_s": round(time.perf_counter() - t0, 4), "states": len(plan.states)}
    if "foothold" in pinfo:
        f = pinfo["foothold"]
        info["foothold"] = {"selector": f["selector"], "picks": f["picks"], "fallbacks": f["fallbacks"],
                            "select_ms": round(1e3 * f["select_time_s"], 2)}
    return plan, info


def crawl(cfg, truth, start_body, goal, com_offset):
    """The crawl gait straight to the goal (no map), from where the feet are."""
    from footfall.control.crawl import crawl_plan
    return crawl_plan(truth.feet, start_body, goal, cfg.stance - com_offset[:2], cfg.gait, cfg.body_height)


def stand_first(plan) -> None:
    """The plan's first move is a stand where the robot is (the gains ramp meanwhile)."""
    from footfall.hal.types import State
    s0 = plan.states[0]
    plan.states.insert(1, State(s0.stance.copy(), s0.body.copy(), None, STAND_S))
