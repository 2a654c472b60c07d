"""The chained planner: static stability during every swing, re-planning, plots, bench."""

import numpy as np
import pytest

from footfall.hal.types import HeightMap, Plan
from footfall.planning.body_path import PlanningError
from footfall.planning.body_pose import BodyPoseParams, edge_distances, shift_target, support_margin
from footfall.planning.planner import PlannerOptions, plan, plan_with_info, replan_from
from footfall.sim_backends.scenarios import make_terrain


@pytest.fixture(scope="module")
def pallet_plans(cfg):
    out = []
    for seed in range(3):
        t = make_terrain("pallet", seed, cfg)
        out.append((t, *plan_with_info(t.planner_map, cfg, t.start, t.goal)))
    return out


def _tri(stance, leg):
    return stance[[m for m in range(4) if m != leg], :2]


def test_cog_inside_shrunk_triangle_during_every_swing(cfg, pallet_plans):
    margin = cfg.gait.stability_margin
    for t, p, info in pallet_plans:
        assert info["margin_violations"] == 0
        swings = 0
        for i, s in enumerate(p.states):
            if s.swing_leg is None:
                continue
            swings += 1
            prev = p.states[i - 1]
            # a body shift comes first; the body holds still during the swing
            assert prev.swing_leg is None
            assert np.allclose(prev.body.position, s.body.position)
            # the three stance feet during the swing are the previous stance's
            keep = [m for m in range(4) if m != s.swing_leg]
            assert np.allclose(prev.stance[keep], s.stance[keep])
            assert support_margin(_tri(prev.stance, s.swing_leg), s.body.position[:2]) >= margin - 1e-9
        assert swings >= 16


def test_pallet_plan_reaches_goal_and_climbs(cfg, pallet_plans):
    for t, p, info in pallet_plans:
        assert isinstance(p, Plan)
        assert np.hypot(*(p.states[-1].body.position[:2] - t.goal)) < 0.08
        assert np.allclose(p.body_path[0], t.start[:2]) and np.allclose(p.body_path[-1], t.goal)
        feet_z = np.array([s.stance[:, 2] for s in p.states])
        assert feet_z.max() == pytest.approx(0.15 + cfg.foot_radius, abs=0.015)  # on the pallet
        for i, s in enumerate(p.states[1:], 1):
            assert s.duration > 0
            if s.swing_leg is not None:
                prev = p.states[i - 1].stance[s.swing_leg]
                d = np.linalg.norm(s.stance[s.swing_leg] - prev)
                assert d >= 0.05 - 1e-9  # short steps were skipped
                assert s.duration == pytest.approx(cfg.gait.swing_time_min + d / cfg.gait.swing_speed)
                assert s.clearance == cfg.gait.swing_height
                rise = s.stance[s.swing_leg, 2] - prev[2]
                assert s.outward == (0.08 if rise > 0.1 * cfg.leg_length else 0.0)
            # body height and attitude follow the feet of the stance the next swing leads to
            if s.swing_leg is None:
                z = s.stance[:, 2].mean()
                if i + 1 < len(p.states):
                    z = min(z, p.states[i + 1].stance[:, 2].mean())
                # (or one of the reach check's height variants where a joint would be at its limit)
                dz = s.body.position[2] - (z + cfg.body_height)
                assert min(abs(dz - h) for h in BodyPoseParams().height_steps) < 1e-9
        ups = [s for s in p.states if s.outward > 0]
        assert len(ups) >= 2  # the front legs step up with the outward swing
        pitches = np.array([s.body.rpy[1] for s in p.states])
        assert pitches.min() < -0.05 and pitches.max() > 0.05  # nose up to climb, down to descend
        assert info["times"]["total"] < 5.0


def test_astar_option_gives_a_plan(cfg):
    t = make_terrain("pallet", 0, cfg)
    p = plan(t.planner_map, cfg, t.start, t.goal, {"algorithm": "astar"})
    assert np.hypot(*(p.states[-1].body.position[:2] - t.goal)) < 0.08
    with pytest.raises(ValueError, match="unknown planner option"):
        PlannerOptions.from_dict({"nope": 1})


def test_shift_target_conservative():
    stance = np.array([[0.4, 0.3, 0], [0.4, -0.3, 0], [-0.4, 0.3, 0], [-0.4, -0.3, 0]], float)
    nxt = stance.copy()
    nxt[:, 0] += 2.0  # far ahead: the half-way point falls outside, alpha must shrink
    q, m, fits = shift_target(stance, 3, nxt, 0.04)
    assert fits and m >= 0.04
    assert (edge_distances(_tri(stance, 3), q) >= 0.04 - 1e-12).all()


def test_replan_after_early_contact(cfg, pallet_plans):
    t, p, _ = pallet_plans[0]
    margin = cfg.gait.stability_margin
    i = next(k for k, s in enumerate(p.states) if s.swing_leg == 2 and k > 10)
    leg = 2
    before = [s.stance.copy() for s in p.states]
    sensed = p.states[i].stance[leg].copy()
    sensed[2] += 0.04  # touched down 4 cm early
    q = replan_from(p, i, leg, sensed, cfg)  # (its speed: footfall bench plan)
    assert all(np.allclose(a, s.stance) for a, s in zip(before, p.states))  # input unchanged
    nxt = next(k for k in range(i + 1, len(q.states)) if q.states[k].swing_leg == leg)
    for k in range(i, nxt):
        assert np.allclose(q.states[k].stance[leg], sensed)
    assert np.allclose(q.states[nxt].stance[leg], p.states[nxt].stance[leg])
    for k in range(nxt + 1, len(q.states) - 1):
        assert q.states[k] is p.states[k]
    # the bodies in between were recomputed from the sensed foothold and stay stable
    for k in range(i + 1, nxt + 1):
        s = q.states[k]
        if s.swing_leg is not None:
            assert support_margin(_tri(q.states[k - 1].stance, s.swing_leg), s.body.position[:2]) >= margin - 1e-9
        else:
            z = min(s.stance[:, 2].mean(), q.states[k + 1].stance[:, 2].mean())
            assert s.body.position[2] == pytest.approx(z + cfg.body_height)
    # a height only also works
    q2 = replan_from(p, i, leg, float(sensed[2]), cfg)
    assert np.allclose(q2.states[i].stance[leg], sensed)


def test_unreachable_and_outside_goals(cfg):
    hm = HeightMap(np.zeros((301, 161)), 0.01, (-0.5, -0.8))
    with pytest.raises(PlanningError, match="outside the map"):
        plan(hm, cfg, (0, 0, 0), (9.0, 0.0))
    hm.heights[100:110, :] = 1.0
    with pytest.raises(PlanningError, match="unreachable"):
        plan(hm, cfg, (0, 0, 0), (1.8, 0.0))


def test_plot_plan(tmp_path, cfg, pallet_plans):
    from footfall.planning.plot import plot_plan

    t, p, info = pallet_plans[0]
    out = tmp_path / "plan.png"
    plot_plan(t.planner_map, info["cost_map"], p, out, title="pallet")
    assert out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_small():
    from footfall.bench.plan import run_bench

    r = run_bench(repeats=1, replans=20, verbose=False)
    assert r["plan_s"] > 0.0 and r["replan_s"] > 0.0  # figures only: speed is the benchmark's job
    assert {"plan_s", "replan_s", "plan_target_s", "replan_target_s", "ok"} <= set(r)


def test_every_swing_target_is_reachable_from_its_body(cfg, pallet_plans):
    from footfall.planning.kinematics import leg_kinematics
    lk = leg_kinematics(cfg)
    for _, p, _ in pallet_plans:
        for s in p.states[1:]:
            if s.swing_leg is not None:
                jm = lk.joint_margin(s.stance[None], s.body.position[None], s.body.rpy[None])[0]
                assert jm[s.swing_leg] >= 0.0, (s.swing_leg, s.stance)


def test_a_stride_no_body_reaches_is_pulled_back(cfg):
    """A front foot asked to step 0.6 m ahead and 0.13 m down off a platform: the target moves back
    along the step to a cell the leg reaches, and stays there in the later stances."""
    from footfall.planning.footsteps import FootholdSearch, FootstepParams
    from footfall.planning.kinematics import leg_kinematics
    from footfall.planning.planner import _shorten_step
    from footfall.planning.terrain_cost import terrain_cost

    h = np.zeros((400, 200))
    h[:200, :] = 0.15  # platform for x < 1.0
    hm = HeightMap(h, 0.01, (-1.0, -1.0))
    r = cfg.foot_radius
    search = FootholdSearch(hm, terrain_cost(hm), np.asarray(cfg.stance, float), cfg.leg_length, r,
                            FootstepParams())
    cur = np.array([[0.8, 0.33, 0.15 + r], [0.9, -0.33, 0.15 + r], [0.3, 0.33, 0.15 + r], [0.4, -0.33, 0.15 + r]])
    nxt = cur.copy()
    nxt[0] = [1.4, 0.33, r]
    later = nxt.copy()
    later[3, 0] += 0.2  # the next swing is RH's; LF keeps its foothold
    stances, legs = [cur, nxt, later], [0, 3]
    info = {}
    o = PlannerOptions()
    q, m, fits, body = _shorten_step(cfg, o, stances, legs, 0, 0.07, search, info)
    assert info.get("shortened_steps") == 1
    new = stances[1][0]
    assert 1.0 <= new[0] < 1.4 and abs(new[2] - r) < 1e-6  # still down on the ground, nearer
    assert np.allclose(stances[2][0], new)  # the later stance stands on the new foothold
    jm = leg_kinematics(cfg).joint_margin(stances[1][None], body.position[None], body.rpy[None])[0, 0]
    assert jm >= 0.0


def test_footholds_keep_clear_of_the_pallet_edges(pallet_plans):
    """No swing target within 6 cm of the pallet's 15 cm edge (a foot there clips the face on the
    way down or slides off the corner), judged on the true terrain."""
    for t, p, _ in pallet_plans:
        hm = t.true_map
        w = int(round(0.06 / hm.resolution))
        for s in p.states:
            if s.swing_leg is None:
                continue
            f = s.stance[s.swing_leg]
            i, j = hm.index(f[0], f[1])
            patch = hm.heights[max(i - w, 0):i + w + 1, max(j - w, 0):j + w + 1]
            assert patch.max() - patch.min() < 0.10, (s.swing_leg, f)


def test_near_edges_marks_both_sides_of_a_high_step_only():
    from footfall.hal.types import HeightMap
    from footfall.planning.footsteps import near_edges

    h = np.zeros((100, 40))
    h[50:, :] = 0.15  # a 15 cm step at x = 0.50 m
    h[:, 30:] += 0.08 * (np.arange(100)[:, None] < 20)  # an 8 cm one at y = 0.30 m, x < 0.20 m
    e = near_edges(HeightMap(h, 0.01, (0.0, 0.0)), 0.06, 0.10)
    assert e[45, 10] and e[55, 10]  # 5 cm either side of the high step
    assert not e[43, 10] and not e[57, 10]  # 7 cm away
    assert not e[10, 30]  # the low step is the terrain cost's business
