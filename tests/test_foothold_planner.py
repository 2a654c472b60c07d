"""Foothold selectors in the planner (Pegasus paper) and the stance comparison of footfall trials."""
import math

import numpy as np
import pytest

from footfall.planning.foothold_dataset import OFFSETS, SUB_COLS, SUB_ROWS
from footfall.planning.planner import plan_with_info
from footfall.planning.stance import apply_stance
from footfall.robots import load_robot
from footfall.sim_backends.scenarios import make_terrain
from footfall.trials import PAPER_COT, plot_cot_cycles, stance_table


class FixedOffset:
    """A selector that always picks the same cell offset (dx, dy) for every leg."""

    name = "fixed"

    def __init__(self, dx, dy):
        self.off = np.array([dx, dy])
        self.calls = 0

    def select(self, submaps):
        assert np.asarray(submaps).shape == (4, SUB_ROWS, SUB_COLS)
        self.calls += 1
        return np.tile(self.off, (4, 1))


@pytest.fixture(scope="module")
def pegasus_stairs():
    cfg = apply_stance(load_robot("pegasus"), "efficient")
    return cfg, make_terrain("stairs", 0, cfg)


def _swing_targets(plan):
    out = []
    for s in plan.states[1:]:
        if s.swing_leg is not None:
            out.append((s.swing_leg, s.stance[s.swing_leg].copy()))
    return out


def test_selector_picks_become_the_footholds(pegasus_stairs):
    cfg, t = pegasus_stairs
    sel = FixedOffset(-0.05, 0.0)  # 5 cm behind each nominal foothold
    plan, info = plan_with_info(t.planner_map, cfg, t.start, t.goal, {"foothold": sel})
    f = info["foothold"]
    assert sel.calls > 0 and f["selector"] == "fixed"
    assert f["picks"] > 0 and f["picks"] + f["fallbacks"] >= len(info["steps"])
    # each picked foothold is the nominal one of its virtual CoG moved by the selector's offset
    # (a fallback is the planner's own cell); count the steps that match
    stance = np.asarray(cfg.stance, float)
    matched = 0
    for st in info["steps"]:
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        R = np.array([[c, -s], [s, c]])
        want = st.cog + R @ stance[st.leg] + R @ sel.off
        if np.hypot(*(st.target[:2] - want)) <= 0.011:  # one cell
            matched += 1
    assert matched == f["picks"]
    assert plan.states[-1].stance[:, 2].min() > 0.3  # all feet up on the landing


def test_cnn_and_heuristic_selectors_plan_the_stairs(pegasus_stairs):
    cfg, t = pegasus_stairs
    top = (t.meta["steps"]) * t.meta["rise"]
    for kind in ("heuristic", "cnn"):
        plan, info = plan_with_info(t.planner_map, cfg, t.start, t.goal, {"foothold": kind})
        f = info["foothold"]
        assert f["selector"] == kind and f["picks"] > f["fallbacks"]
        assert abs(plan.states[-1].stance[:, 2].min() - cfg.foot_radius - top) < 0.02
        # no foothold on a riser: each foot's ground is one of the step levels
        for _, foot in _swing_targets(plan):
            level = (foot[2] - cfg.foot_radius) / t.meta["rise"]
            assert abs(level - round(level)) < 0.15, foot


def test_unknown_selector_is_a_clear_error(pegasus_stairs):
    cfg, t = pegasus_stairs
    with pytest.raises(ValueError, match="unknown foothold selector 'magic'"):
        plan_with_info(t.planner_map, cfg, t.start, t.goal, {"foothold": "magic"})


def test_offsets_table_is_the_search_region():
    assert OFFSETS.shape == (SUB_ROWS * SUB_COLS, 2)
    assert np.allclose(OFFSETS[4 * 30 + 15], 0.0)


def _fake(stance, cot, per_cycle, climbed):
    return {"trials": len(climbed), "successes": sum(c >= 5 for c in climbed),
            "stairs": {"steps_climbed": climbed, "min_steps": 4, "climbed_min_steps": sum(c >= 4 for c in climbed)},
            "cot": {"average": cot, "per_trial": [cot] * len(climbed), "per_cycle": per_cycle}}


def test_stance_table_and_fig9_plot(tmp_path):
    cmp = {"robot": "pegasus", "scenario": "stairs", "trials": 2,
           "efficient": _fake("efficient", 9.0, [[9.1, 8.9], [9.0, 9.0, 9.2]], [5, 4]),
           "baseline": _fake("baseline", 10.0, [[10.2, 9.8], [10.0]], [5, 3]),
           "cot": {"efficient": 9.0, "baseline": 10.0, "reduction_pct": 10.0}, "paper": PAPER_COT}
    table = stance_table(cmp)
    assert "| efficient | 2/2 | 1/2 | 8.947 | 9.000 |" in table
    assert "| baseline | 1/2 | 1/2 | 9.561 | 10.000 |" in table
    assert "6.42 %" in table and "10.00 %" in table
    out = tmp_path / "cot.png"
    plot_cot_cycles(cmp, out)
    assert out.stat().st_size > 5000 and out.read_bytes()[:4] == b"\x89PNG"
