"""Stepping over stones: no leg is left behind, and every step is one a body reaches.

Pegasus on the generated stones course at difficulty 1 (stones 20 cm square, gaps 10 cm, a
0.5 m deep pit): a foot whose every step across a gap was longer than a gap step may be stayed on
its stone while the body went on (the course of seed 1: the left front foot 1.3 m behind), and
the cheapest cell across a gap was often out of reach of every body inside the support triangle;
the stretched leg then missed the next stone and the robot fell.
"""
import numpy as np
import pytest

from footfall.hal.types import HeightMap
from footfall.planning.footsteps import FootholdSearch, FootstepParams, _catch_up
from footfall.planning.gaps import GapParams, find_gaps
from footfall.planning.kinematics import leg_kinematics
from footfall.planning.planner import plan_with_info
from footfall.planning.terrain_cost import terrain_cost
from footfall.robots import load_robot
from footfall.sim_backends import terrain_gen as G


def _course(seed: int):
    t = G.generate("stones", 1.0, seed)
    return t, HeightMap(t.heights, t.resolution, t.origin)


@pytest.fixture(scope="module")
def pegasus_stones():
    cfg = load_robot("pegasus")
    out = []
    for seed in (1, 3):
        t, hm = _course(seed)
        p, info = plan_with_info(hm, cfg, t.start, t.goal)
        out.append((t, hm, p, info))
    return cfg, out


def test_every_leg_crosses_the_stones_and_keeps_up(pegasus_stones):
    cfg, plans = pegasus_stones
    stance_len = float(np.ptp(np.asarray(cfg.stance)[:, 0]))
    for t, hm, p, info in plans:
        sec = t.meta["sections"][0]
        pit_end = sec["x_m"] + sec["pit_m"]
        last = p.states[-1].stance
        assert np.all(last[:, 0] > pit_end), (t.seed, last)  # every foot beyond the pit
        for s in p.states:
            f = s.stance
            # no foot falls behind: front and hind feet of a side stay within 1.5 stance lengths
            # (the left-behind front foot of seed 1 was 0.3 m behind its hind foot's nominal)
            assert np.all(f[[0, 1], 0] - f[[2, 3], 0] < 1.5 * stance_len), (t.seed, f)
            assert np.all(f[[0, 1], 0] - f[[2, 3], 0] > 0.2 * stance_len), (t.seed, f)


def test_footholds_on_the_stones_keep_clear_of_their_edges_and_are_reached(pegasus_stones):
    cfg, plans = pegasus_stones
    lk = leg_kinematics(cfg)
    clearance = GapParams().clearance
    for t, hm, p, info in plans:
        pit = hm.heights < -0.2
        out_of_reach = 0
        for s in p.states:
            if s.swing_leg is None:
                continue
            f = s.stance[s.swing_leg]
            i, j = hm.index(f[0], f[1])
            r = int(round(clearance / hm.resolution))
            assert not pit[i - r:i + r + 1, j - r:j + r + 1].any(), (t.seed, f)  # 5 cm clear of the rim
            jm = lk.joint_margin(s.stance[None], s.body.position[None], s.body.rpy[None])[0]
            out_of_reach += int(jm.min() < 0.0)
        assert out_of_reach <= 1, (t.seed, out_of_reach)  # 32 (seed 1) and 20 (seed 3) before


def test_a_foot_left_behind_on_a_stone_catches_up_in_shorter_steps():
    """A foot on a stone whose nominal foothold lies two rows ahead: no step across a gap from the
    foot reaches the search area around the nominal (each longer than a gap step may be), so the
    foot steps to the next row's stone instead of staying behind."""
    cfg = load_robot("pegasus")
    res, side, gap = 0.01, 0.20, 0.10
    h = np.full((400, 200), -0.5)  # x 0-4 m, y -1..1 m
    h[:100] = 0.0  # ground before the pit (x < 1.0)
    rows = [1.0 + gap + k * (side + gap) for k in range(8)]  # row k: x rows[k] .. rows[k] + side
    cols = [-1.0 + 0.05 + k * (side + gap) for k in range(6)]
    for x0 in rows:
        for y0 in cols:
            i0, j0 = round(x0 / res), round((y0 + 1.0) / res)
            h[i0:i0 + 20, j0:j0 + 20] = 0.0
    hm = HeightMap(h, res, (0.0, -1.0))
    gaps = find_gaps(hm, cfg.leg_length)
    search = FootholdSearch(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, cfg.foot_radius,
                            FootstepParams(), gaps)
    r = cfg.foot_radius
    x, y = rows[0] + side / 2, cols[3] + side / 2  # the centre of a stone in the first row
    feet = np.array([[x, y, r], [x, y - 0.3, r], [0.5, y, r], [0.5, y - 0.3, r]])
    nominal = np.array([rows[2] + side / 2, y])  # two rows ahead
    f, _ = search.gap_step(0, nominal, feet, 1)
    assert f is None  # nothing within a gap step of the foot around the nominal foothold
    f, c = _catch_up(search, 0, nominal, feet, 1)
    assert f is not None and np.isfinite(c)
    assert rows[1] + gaps.clearance - 1e-9 <= f[0] <= rows[1] + side - gaps.clearance + 1e-9  # the next row
    assert np.hypot(*(f[:2] - feet[0, :2])) <= search.gap_stride + 1e-9


def test_a_foot_keeps_to_its_own_side_of_the_other_foot_of_its_pair():
    """min_width: the left hind foot's search centred 14 cm to the left of the right hind foot
    takes no cell closer than half the nominal width (20 cm) to its left, nor the cell under it."""
    cfg = load_robot("pegasus")
    hm = HeightMap(np.zeros((300, 200)), 0.01, (0.0, -1.0))
    feet = np.zeros((4, 3))
    feet[:, :2] = np.array([1.5, 0.0]) + np.asarray(cfg.stance)
    feet[:, 2] = cfg.foot_radius
    width = float(np.ptp(np.asarray(cfg.stance)[:, 1]))
    for mw, ok in ((None, False), (0.5, True)):
        search = FootholdSearch(hm, terrain_cost(hm), cfg.stance, cfg.leg_length, cfg.foot_radius,
                                FootstepParams(min_width=mw))
        f, _ = search.best(2, feet[3, :2] + np.array([0.0, 0.14]), feet, 1)
        assert (f[1] - feet[3, 1] >= 0.5 * width - 1e-9) == ok, (mw, f)
        assert (search.at(2, feet[3, :2], feet, np.inf) is None) == ok


def test_the_robot_files_set_the_footstep_rules():
    from footfall.planning.planner import PlannerOptions, _robot_slope_tilt
    peg = _robot_slope_tilt(PlannerOptions(), load_robot("pegasus")).footsteps
    assert peg.reach_check and peg.min_width == 0.5
    hyq = _robot_slope_tilt(PlannerOptions(), load_robot("hyq")).footsteps
    assert not hyq.reach_check and hyq.min_width is None
    # options a caller sets win over the robot's
    own = _robot_slope_tilt(PlannerOptions.from_dict({"footsteps": {"min_width": 0.3}}), load_robot("pegasus"))
    assert own.footsteps.min_width == 0.3
