"""How good the lidar map is: python tools/lidar_map_check.py [--robot hyq] [--seed N] COURSE ...

COURSE: a built-in scenario (pallet, two-pallets, ...) or a height-map file (``footfall terrain
generate --kind stairs --difficulty 0.5 --seed 0 --out st.npy``, then ``st.npy``). For each, the
robot stands at the course's start and maps one lidar rotation at its true pose
(``footfall.survey.standing_survey``); printed per course: observed cells, the RMS height error
off the terrain's edges and on them (``map_accuracy``'s edge band: 2 cells around a height change
over 1 cm), the share of the observed cells marked and of the planner's map (holes filled), the
RMS error on the unmarked and on the marked cells, and whether issue 17's criterion holds
(unmarked RMS < 1 cm, marked <= 5 % of the mapped cells). The same figures are in a run's report
(``footfall run --map lidar --report R.json``: ``map``), there at the estimated pose.
"""
import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("courses", nargs="+")
    ap.add_argument("--robot", default="hyq")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    from footfall.courses import make_terrain
    from footfall.robots import load_robot
    from footfall.sim_backends.scenarios import load_terrain_file
    from footfall.survey import map_accuracy, standing_survey
    cfg = load_robot(a.robot)
    cm = lambda v: "-" if v is None else f"{100 * v:.2f}"
    print("| course | observed cells | RMS off edges cm | RMS at edges cm | marked % (observed) | "
          "marked % (planner map) | RMS unmarked cm | RMS marked cm | criterion |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for c in a.courses:
        try:
            t = load_terrain_file(c) if c.endswith((".npy", ".npz", ".png")) else make_terrain(c, a.seed, cfg)
        except (ValueError, OSError, KeyError) as e:
            sys.stderr.write(f"lidar_map_check: {c}: {e}\n")
            return 2
        mapper, x0 = standing_survey(cfg, t, a.seed)
        r = map_accuracy(mapper.height_map(), t.true_map.heights, x0, planner=mapper.height_map(fill_holes=3))
        ok = r["rms_height_error_unmarked_m"] < 0.01 and r["marked_fraction"] <= 0.05
        print(f"| {c} | {r['observed_cells']} | {cm(r['rms_height_error_off_edges_m'])} | "
              f"{cm(r['rms_height_error_at_edges_m'])} | {100 * r['marked_fraction']:.1f} | "
              f"{100 * r['marked_fraction_planner_map']:.1f} | {cm(r['rms_height_error_unmarked_m'])} | "
              f"{cm(r['rms_height_error_marked_m'])} | {'met' if ok else 'not met'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
