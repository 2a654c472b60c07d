"""``footfall plan``: the paper's initial plan for a terrain, as JSON and as a picture (Fig. 3-4)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def plan_main(args) -> int:
    from footfall.planning.planner import PlanningError, UnreachableError, plan_with_info
    from footfall.robots import load_robot
    from footfall.runner import UserError, make_terrain, start_pose

    from footfall.hal.log.records import plan_to_dict

    cfg = load_robot(args.robot)
    if getattr(args, "stance", None):
        from footfall.planning.stance import apply_stance
        cfg = apply_stance(cfg, args.stance)
    if args.terrain:
        from footfall.sim_backends.scenarios import load_terrain_file
        try:
            terrain = load_terrain_file(args.terrain, resolution=args.resolution, scale=args.scale)
        except ValueError as e:
            raise UserError(str(e)) from None
    else:
        terrain = make_terrain(args.scenario, args.seed, cfg)
    if getattr(args, "start", None):
        terrain.start = start_pose(terrain, args.start)
    goal = np.asarray(args.goal if args.goal else
                      (terrain.goal if terrain.goal is not None else terrain.start[:2] + [1.5, 0.0]), dtype=float)
    try:
        plan, info = plan_with_info(terrain.planner_map, cfg, terrain.start, goal, {"algorithm": args.algorithm,
                                                                                  "foothold": args.foothold})
    except UnreachableError as e:  # valid input, no plan: exit 1
        print(f"footfall plan: no plan: {e}", file=sys.stderr)
        return 1
    except (PlanningError, ValueError) as e:
        raise UserError(str(e)) from None
    swings = sum(1 for s in plan.states if s.swing_leg is not None)
    timing = {k: round(float(v), 4) for k, v in info.get("times", {}).items() if np.isscalar(v)}
    print(f"{cfg.name} on {args.terrain or args.scenario}: {len(plan.states)} states, {swings} steps, "
          f"{plan.duration:.1f} s planned; " + ", ".join(f"{k} {v}" for k, v in timing.items()))
    if "foothold" in info:
        f = info["foothold"]
        print(f"  footholds by the {f['selector']} selector: {f['picks']} picked, {f['fallbacks']} left to "
              f"the planner's search (unusable picks), {1e3 * f['select_time_s']:.1f} ms selecting")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        doc = {"robot": cfg.name, "scenario": args.scenario if not args.terrain else None,
               "terrain_file": args.terrain, "seed": args.seed, "algorithm": args.algorithm,
               "start": np.asarray(terrain.start, dtype=float).tolist(), "goal": goal.tolist(),
               "timing_s": timing, **plan_to_dict(plan)}
        out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"  plan written to {out}")
    if args.plot:
        from footfall.planning.plot import plot_plan
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_plan(terrain.planner_map, info.get("cost_map"), plan, args.plot,
                  title=f"{cfg.name} - {args.terrain or args.scenario} (seed {args.seed})")
        print(f"  picture written to {args.plot}")
    return 0
