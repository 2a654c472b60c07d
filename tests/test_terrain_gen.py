"""The terrain generator: deterministic per seed, difficulty scales what the README says, files
that --terrain reads; and the planner on its stairs and ramps."""

import json

import numpy as np
import pytest

from footfall.cli import main
from footfall.hal.types import HeightMap
from footfall.planning.planner import plan_with_info
from footfall.robots import load_robot
from footfall.sim_backends import terrain_gen as G
from footfall.sim_backends.scenarios import load_terrain_file


@pytest.mark.parametrize("kind", G.KINDS)
def test_deterministic_per_seed(kind):
    a, b, c = G.generate(kind, 0.6, 7), G.generate(kind, 0.6, 7), G.generate(kind, 0.6, 8)
    assert np.array_equal(a.heights, b.heights) and a.meta == b.meta
    if kind in ("rough", "stones", "gaps", "mixed"):  # the seed draws something
        assert a.heights.shape != c.heights.shape or not np.array_equal(a.heights, c.heights)


def _centre(t):
    return t.heights[:, t.heights.shape[1] // 2]


@pytest.mark.parametrize("d", [0.0, 0.5, 1.0])
def test_difficulty_scales_the_documented_quantity(d):
    z = _centre(G.generate("stairs", d, 0))
    rises = np.diff(z)[np.abs(np.diff(z)) > 1e-6]
    assert np.allclose(np.abs(rises), 0.04 + 0.12 * d) and len(rises) == 8
    z = _centre(G.generate("gaps", d, 0))
    low = z < -0.4
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], low.astype(int), [0]]))))[::2]
    assert len(runs) == 3 and np.allclose(runs * G.RESOLUTION, 0.04 + 0.16 * d)
    z = _centre(G.generate("ramps", d, 0))
    slope = np.degrees(np.arctan(np.max(np.diff(z)) / G.RESOLUTION))
    assert slope == pytest.approx(4.0 + 16.0 * d, abs=0.01)
    t = G.generate("stones", d, 0)
    assert t.meta["sections"][0]["gap_m"] == pytest.approx(0.02 + 0.08 * d)
    r = G.generate("rough", d, 0)
    assert r.heights.max() <= 0.005 + 0.03 * d + 0.02 + 0.08 * d + 1e-9


def test_rough_grows_with_difficulty():
    s = [np.std(G.generate("rough", d, 3).heights) for d in (0.0, 0.5, 1.0)]
    assert s[0] < s[1] < s[2]


def test_files_read_by_terrain_and_never_overwritten(tmp_path, capsys):
    out = tmp_path / "gaps.npy"
    assert main(["terrain", "generate", "--kind", "gaps", "--difficulty", "1", "--seed", "2", "--out", str(out)]) == 0
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["kind"] == "gaps" and side["difficulty"] == 1.0 and side["seed"] == 2
    t = load_terrain_file(out)
    g = G.generate("gaps", 1.0, 2)
    assert np.array_equal(t.true_map.heights, g.heights) and t.true_map.resolution == g.resolution
    assert tuple(t.true_map.origin) == pytest.approx(g.origin)
    before = out.read_bytes()
    assert main(["terrain", "generate", "--kind", "rough", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["terrain", "generate", "--kind", "rough", "--out", str(out), "--overwrite"]) == 0
    assert out.read_bytes() != before
    assert main(["terrain", "generate", "--kind", "rough", "--difficulty", "2", "--out", str(tmp_path / "x.npy")]) == 2


def test_stairs_facts_for_the_report_from_the_sidecar_or_the_heights(tmp_path):
    out = tmp_path / "s.npy"
    G.save(G.generate("stairs", 0.5, 0), out)
    assert load_terrain_file(out).meta == {"rise": 0.1, "steps": 4, "steps_down": 4}
    bare = tmp_path / "bare.npy"
    np.save(bare, np.load(out))
    bare.with_suffix(".json").write_text(json.dumps({"resolution": 0.01}))
    assert load_terrain_file(bare).meta == {"rise": pytest.approx(0.1), "steps": 4, "steps_down": 4}
    for kind in ("rough", "gaps", "ramps", "stones"):
        np.save(bare, G.generate(kind, 1.0, 0).heights)
        assert load_terrain_file(bare).meta == {}, kind


@pytest.mark.parametrize("robot,kind,d", [("pegasus", "stairs", 0.5), ("hyq", "stairs", 11 / 12),
                                          ("pegasus", "ramps", 1.0), ("hyq", "ramps", 1.0)])
def test_stairs_and_ramps_plan_up_and_down(robot, kind, d):
    """Pegasus 10 cm stairs (its 0.8 m stance spans two or three rises), HyQ 15 cm, 20 degree ramps."""
    cfg = load_robot(robot)
    t = G.generate(kind, d, 0)
    p, info = plan_with_info(HeightMap(t.heights, t.resolution, t.origin), cfg, t.start, t.goal)
    feet = p.states[-1].stance
    assert np.all(feet[:, 0] > t.goal[0] - 0.6) and np.all(np.abs(feet[:, 2] - cfg.foot_radius) < 0.01)
    top = max(s.stance[:, 2].min() for s in p.states)  # all four feet up there at once
    assert top > t.heights.max() - 0.01
    assert info.get("unreachable_steps", 0) == 0 and info["margin_violations"] == 0


def test_the_body_tilts_less_on_a_ramp_than_on_stairs():
    """On sloped ground (a 20 degree ramp) HyQ's body tilts at most its [planning] slope_tilt (it
    tipped over backwards at 0.35 rad); on stairs' level treads the clamp stays max_tilt; a
    re-plan after a touchdown keeps the plan's rule; Pegasus has no such clamp."""
    from footfall.planning.planner import replan_from
    cfg = load_robot("hyq")
    slope_tilt = cfg.planning["slope_tilt"]
    t = G.generate("ramps", 1.0, 0)
    p, info = plan_with_info(HeightMap(t.heights, t.resolution, t.origin), cfg, t.start, t.goal)
    tilt = max(np.abs(s.body.rpy[:2]).max() for s in p.states)
    assert info["slope_states"] > 10 and tilt <= slope_tilt + 1e-9
    off, _ = plan_with_info(HeightMap(t.heights, t.resolution, t.origin), cfg, t.start, t.goal,
                            {"body_pose": {"slope_tilt": 0.35}})
    assert max(np.abs(s.body.rpy[:2]).max() for s in off.states) > 0.3  # the feet slope 0.35 rad
    k = next(i for i, s in enumerate(p.states) if s.swing_leg is not None and abs(s.body.rpy[1]) >= slope_tilt - 1e-9)
    foot = p.states[k].stance[p.states[k].swing_leg].copy()
    foot[2] += 0.01  # an early touchdown
    q = replan_from(p, k, p.states[k].swing_leg, foot, cfg)
    assert max(np.abs(s.body.rpy[:2]).max() for s in q.states) <= slope_tilt + 1e-9
    s = G.generate("stairs", 11 / 12, 0)
    a, ia = plan_with_info(HeightMap(s.heights, s.resolution, s.origin), cfg, s.start, s.goal)
    b, _ = plan_with_info(HeightMap(s.heights, s.resolution, s.origin), cfg, s.start, s.goal,
                          {"body_pose": {"slope_tilt": 0.35}})
    assert ia.get("slope_states", 0) == 0
    assert all(np.array_equal(x.body.rpy, y.body.rpy) and np.array_equal(x.body.position, y.body.position)
               for x, y in zip(a.states, b.states))
    peg = load_robot("pegasus")
    _, ip = plan_with_info(HeightMap(t.heights, t.resolution, t.origin), peg, t.start, t.goal)
    assert ip.get("slope_states", 0) == 0


def _shift_accels(plan, slopes=None):
    """Peak minimum-jerk acceleration of each body shift; with ``slopes`` ((x0, x1), ...) only of
    those with a foot on one (in the stance the shift starts from or the one its swing leads to)."""
    from footfall.planning.planner import MINJERK_ACCEL
    out = []
    s = plan.states
    for i in range(2, len(s) - 1):
        a, b = s[i - 1], s[i]
        if b.swing_leg is not None or b.duration <= 0:
            continue
        x = np.concatenate([b.stance[:, 0], s[i + 1].stance[:, 0]])
        if slopes is None or any(np.any((x > x0 + 0.03) & (x < x1 - 0.03)) for x0, x1 in slopes):
            out.append(MINJERK_ACCEL * np.hypot(*(b.body.position[:2] - a.body.position[:2])) / b.duration ** 2)
    return np.array(out)


def test_shifts_on_a_ramp_are_gentle():
    """On sloped ground a body shift accelerates the CoG at most slope_shift_accel (Pegasus' hind
    feet slid down a 12 degree ramp under the 3.3 m/s^2 of a 7 cm shift in 0.35 s and it fell at
    the ramp's foot); on level treads (stairs) the plan is the same with the limit or without."""
    from footfall.planning.planner import PlannerOptions, shift_duration
    peg = load_robot("pegasus")
    g = peg.gait
    assert shift_duration(g, np.zeros(3), np.array([0.07, 0.0, 0.0]), 0.2) == pytest.approx(g.shift_time)
    t7 = shift_duration(g, np.zeros(3), np.array([0.07, 0.0, 0.0]), 0.2, 1.0)
    assert 10 / np.sqrt(3) * 0.07 / t7 ** 2 == pytest.approx(1.0)
    t = G.generate("ramps", 0.5, 1)
    hm = HeightMap(t.heights, t.resolution, t.origin)
    slopes = ((1.2, 2.4), (3.8, 5.0))  # up 1.2 m, a 1.4 m plateau, down 1.2 m (12 degrees)
    on, _ = plan_with_info(hm, peg, t.start, t.goal)
    off, _ = plan_with_info(hm, peg, t.start, t.goal, PlannerOptions(slope_shift_accel=None))
    limit = PlannerOptions().slope_shift_accel
    assert _shift_accels(off, slopes).max() > 3.0
    assert len(_shift_accels(on, slopes)) > 30 and _shift_accels(on, slopes).max() <= limit + 1e-9
    assert _shift_accels(on).max() > 3.0  # on the level ground before, between and after: as fast as before
    s = G.generate("stairs", 0.5, 0)
    hs = HeightMap(s.heights, s.resolution, s.origin)
    a, _ = plan_with_info(hs, peg, s.start, s.goal)
    b, _ = plan_with_info(hs, peg, s.start, s.goal, PlannerOptions(slope_shift_accel=None))
    assert [x.duration for x in a.states] == [y.duration for y in b.states]
