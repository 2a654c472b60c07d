"""``footfall plan``: the paper's initial plan for a terrain, the one ``footfall run`` walks (same
start, same map), as JSON and as a picture (Fig. 3-4)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def plan_main(args) -> int:
    """Plan as ``footfall run`` does (the same options, the same start: where the simulator has put
    the robot on the terrain), print a summary, write the plan (``--out``) and its picture."""
    from footfall.hal.log.records import plan_to_dict
    from footfall.planning.planner import PlanningError, UnreachableError
    from footfall.runner import RunOptions, UserError, plan_as_run

    opt = RunOptions(robot=args.robot, scenario="flat" if args.terrain else args.scenario, terrain=args.terrain,
                     terrain_resolution=args.resolution, terrain_scale=args.scale, seed=args.seed,
                     goal=tuple(args.goal) if args.goal else None, start=getattr(args, "start", None),
                     stance=getattr(args, "stance", None), foothold=args.foothold, planner="paper",
                     planner_options={"algorithm": args.algorithm}, progress=False)
    try:
        walk, plan, start_body = plan_as_run(opt)
    except UnreachableError as e:  # valid input, no plan: exit 1
        print(f"footfall plan: no plan: {e}", file=sys.stderr)
        return 1
    except (PlanningError, ValueError) as e:
        raise UserError(str(e)) from None
    cfg, terrain, goal, info = walk.cfg, walk.terrain, walk.goal, walk.planner_details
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
               "start": np.asarray(terrain.start, dtype=float).tolist(),
               "start_body": np.asarray(start_body.position, dtype=float).tolist(), "goal": goal.tolist(),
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
