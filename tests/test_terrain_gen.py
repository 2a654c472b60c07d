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
