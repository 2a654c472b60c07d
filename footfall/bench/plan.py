"""``footfall bench plan``: time the initial plan of the pallet course and a local re-plan.

Targets (issue 3): a full initial plan of the pallet course at 1 cm resolution < 1 s; a re-plan
after a contact event < 4 ms (one 250 Hz tick).
"""
from __future__ import annotations

import time

import numpy as np

PLAN_TARGET_S = 1.0
REPLAN_TARGET_S = 0.004


def run_bench(robot: str = "hyq", scenario: str = "pallet", seed: int = 0, repeats: int = 3,
              replans: int = 200, verbose: bool = True) -> dict:
    """Median wall time of ``plan`` and of ``replan_from``; printed, and returned as a dict."""
    from footfall.robots import load_robot
    from footfall.sim_backends.scenarios import make_terrain

    from footfall.planning.planner import plan_with_info, replan_from

    cfg = load_robot(robot)
    terrain = make_terrain(scenario, seed, cfg)
    hm = terrain.planner_map
    t_plan, info, plan = [], None, None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        plan, info = plan_with_info(hm, cfg, terrain.start, terrain.goal)
        t_plan.append(time.perf_counter() - t0)
    swings = [i for i, s in enumerate(plan.states) if s.swing_leg is not None]
    rng = np.random.default_rng(seed)
    t_re = []
    for _ in range(max(1, replans)):
        i = swings[int(rng.integers(0, len(swings)))]
        leg = plan.states[i].swing_leg
        z = float(plan.states[i].stance[leg, 2] + rng.uniform(-0.03, 0.03))
        t0 = time.perf_counter()
        replan_from(plan, i, leg, z, cfg)
        t_re.append(time.perf_counter() - t0)
    res = {
        "robot": robot, "scenario": scenario, "seed": seed,
        "map_cells": int(np.prod(hm.shape)), "resolution_m": hm.resolution,
        "states": len(plan.states), "swings": len(swings),
        "plan_s": float(np.median(t_plan)), "plan_stages_s": {k: float(v) for k, v in info["times"].items()},
        "replan_s": float(np.median(t_re)), "replan_p99_s": float(np.percentile(t_re, 99)),
        "replan_max_s": float(np.max(t_re)),
        "plan_target_s": PLAN_TARGET_S, "replan_target_s": REPLAN_TARGET_S,
    }
    res["ok"] = res["plan_s"] < PLAN_TARGET_S and res["replan_s"] < REPLAN_TARGET_S
    if verbose:
        st = res["plan_stages_s"]
        print(f"initial plan, {scenario} course, {hm.shape[0]}x{hm.shape[1]} cells at "
              f"{hm.resolution * 100:.0f} cm: {res['plan_s'] * 1e3:.0f} ms (target < {PLAN_TARGET_S * 1e3:.0f} ms)"
              f"  [terrain cost {st['terrain_cost'] * 1e3:.0f}, body path {st['body_path'] * 1e3:.0f}, "
              f"footsteps {st['footsteps'] * 1e3:.0f}, body poses {st['body_pose'] * 1e3:.0f} ms; "
              f"{res['states']} states]")
        print(f"re-plan after a contact event ({len(t_re)} at random swings): median {res['replan_s'] * 1e3:.2f} ms, "
              f"p99 {res['replan_p99_s'] * 1e3:.2f} ms, max {res['replan_max_s'] * 1e3:.2f} ms "
              f"(target < {REPLAN_TARGET_S * 1e3:.0f} ms)")
        print("OK" if res["ok"] else "TARGET MISSED")
    return res


if __name__ == "__main__":
    run_bench()
