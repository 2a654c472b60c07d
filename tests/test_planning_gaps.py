"""Gaps: a trench narrower than the robot's limit is stepped over, one too wide is refused."""

import numpy as np
import pytest

from footfall.hal.types import HeightMap
from footfall.planning.body_path import PlanningError
from footfall.planning.gaps import GapParams, find_gaps
from footfall.planning.planner import plan_with_info
from footfall.robots import load_robot
from footfall.sim_backends.scenarios import make_terrain

X0 = 1.8  # trench starts here [m]


def trench(width, depth=0.5, length=4.0, res=0.01, half_y=1.0):
    nx, ny = int(round(length / res)) + 1, int(round(2 * half_y / res)) + 1
    h = np.zeros((nx, ny))
    i0 = int(round(X0 / res))
    h[i0:i0 + int(round(width / res))] = -depth
    return HeightMap(h, res, (0.0, -half_y))


@pytest.mark.parametrize("robot,width", [("hyq", 0.20), ("pegasus", 0.12)])
def test_a_deep_trench_of_the_robots_width_is_stepped_over_clear_of_its_edges(robot, width):
    cfg = load_robot(robot)
    hm = trench(width)
    p, info = plan_with_info(hm, cfg, (0.6, 0.0, 0.0), (3.4, 0.0))
    g = info["gaps"]
    assert g.widths == [pytest.approx(width, abs=0.011)]
    assert g.max_gap >= width
    feet = np.array([s.stance for s in p.states]).reshape(-1, 3)
    clearance = GapParams().clearance
    # every foothold: on the banks (z at the ground), clear of the trench by the clearance
    assert np.all(feet[:, 2] > -0.01)
    dist = np.maximum(X0 - feet[:, 0], feet[:, 0] - (X0 + width - hm.resolution))
    assert dist.min() >= clearance - 1e-9
    # both banks used by every leg: the robot crossed
    last = p.states[-1].stance
    assert np.all(last[:, 0] > X0 + width) and np.all(p.states[0].stance[:, 0] < X0)
    assert info.get("unreachable_steps", 0) == 0


@pytest.mark.parametrize("robot,width,limit", [("hyq", 0.22, 21), ("pegasus", 0.16, 15)])
def test_a_gap_too_wide_is_refused_with_its_width_and_the_limit(robot, width, limit):
    cfg = load_robot(robot)
    with pytest.raises(PlanningError) as e:
        plan_with_info(trench(width), cfg, (0.6, 0.0, 0.0), (3.4, 0.0))
    msg = str(e.value)
    assert f"x = {X0:.2f}-{X0 + width - 0.01:.2f} m" in msg
    assert f"{round(100 * width)} cm wide" in msg
    assert f"limit of {limit} cm" in msg


def test_shallow_dips_and_the_standard_courses_hold_no_gaps():
    cfg = load_robot("hyq")
    assert not find_gaps(trench(0.20, depth=0.08), cfg.leg_length).any
    for name in ("stepping-stones", "pallet", "two-pallets", "stairs", "obstacles"):
        t = make_terrain(name, 0, cfg)
        assert not find_gaps(t.planner_map, cfg.leg_length).any, name


def test_a_trench_wider_than_the_limit_is_not_half_filled():
    """Its middle lies within the limit of both banks; the whole depression decides."""
    cfg = load_robot("hyq")
    g = find_gaps(trench(0.35), cfg.leg_length)
    assert not g.any


def test_a_planning_failure_is_a_report_and_exit_1(tmp_path):
    """Valid input the planner cannot cross: the run's report says why (rule and place), exit 1;
    footfall plan says the same and exits 1."""
    import json

    from footfall.cli import main

    terrain = tmp_path / "trench.npy"
    hm = trench(0.25)
    np.save(terrain, hm.heights)
    terrain.with_suffix(".json").write_text(json.dumps({"resolution": hm.resolution, "origin": list(hm.origin)}))
    report = tmp_path / "r.json"
    assert main(["run", "--robot", "hyq", "--terrain", str(terrain), "--quiet", "--report", str(report)]) == 1
    r = json.loads(report.read_text())
    assert r["success"] is False and r["steps"] == 0 and r["distance_m"] == 0.0
    assert r["reason"].startswith("no plan: ") and "no passable body path" in r["reason"]
    assert "the gap at x = 1.80-2.04 m is 25 cm wide" in r["reason"] and "limit of 21 cm" in r["reason"]
    assert main(["plan", "--robot", "hyq", "--terrain", str(terrain)]) == 1
