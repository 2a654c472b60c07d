"""Terrain input as users expect: the sidecar's start and goal, --start, one meaning of --scale."""

import json

import numpy as np
import pytest

from footfall.cli import build_parser, main
from footfall.sim_backends.scenarios import TerrainFileError, load_terrain_file


def _file(tmp_path, **side):
    p = tmp_path / "t.npy"
    np.save(p, np.zeros((301, 101)))
    p.with_suffix(".json").write_text(json.dumps({"resolution": 0.01, "origin": [0.0, -0.5], **side}))
    return p


def test_sidecar_start_and_goal_are_honoured(tmp_path):
    t = load_terrain_file(_file(tmp_path, start=[0.5, 0.1, 0.2], goal=[2.5, -0.1]))
    assert t.start.tolist() == [0.5, 0.1, 0.2] and t.goal.tolist() == [2.5, -0.1]
    t = load_terrain_file(_file(tmp_path, start=[0.5, 0.1]))
    assert t.start.tolist() == [0.5, 0.1, 0.0] and t.goal.tolist() == [2.4, 0.0]
    # axis 0 is x: 301 cells of 1 cm from origin x 0; axis 1 is y from -0.5
    assert t.true_map.extent == pytest.approx((0.0, 3.0, -0.5, 0.5))


@pytest.mark.parametrize("side,needle", [({"start": [0.5]}, '"start" must be'), ({"goal": [9.0, 0.0]}, "outside the map"),
                                         ({"start": [0.5, "a"]}, '"start" must be'),
                                         ({"goal": [1.0, 0.0, 0.0]}, '"goal" must be [x, y]')])
def test_bad_sidecar_poses_are_one_line(tmp_path, side, needle):
    with pytest.raises(TerrainFileError, match=None) as e:
        load_terrain_file(_file(tmp_path, **side))
    assert needle in str(e.value) and "terrain sidecar" in str(e.value)


def test_start_flag_overrides_and_is_checked(tmp_path, capsys):
    p = _file(tmp_path, start=[0.5, 0.1])
    out = tmp_path / "plan.json"
    assert main(["plan", "--robot", "hyq", "--terrain", str(p), "--start", "0.7", "0.0", "0.1", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    first = doc["states"][0]
    assert doc["start"][:2] == [0.7, 0.0] and first["body_rpy"][2] == pytest.approx(0.1, abs=1e-6)
    # the plan starts as footfall run's does: from the centre of mass over the robot as it stands there
    assert first["body_position"] == doc["start_body"] and abs(first["body_position"][0] - 0.7) < 0.06
    assert main(["plan", "--robot", "hyq", "--terrain", str(p), "--start", "5", "0"]) == 2
    assert "start (5.00, 0.00) is outside the terrain" in capsys.readouterr().err
    assert main(["plan", "--robot", "hyq", "--terrain", str(p), "--start", "1"]) == 2


def test_scale_means_one_thing():
    ap = build_parser()
    helps = {}
    for name in ("run", "plan"):
        sub = ap._subparsers._group_actions[0].choices[name]
        helps[name] = next(a.help for a in sub._actions if "--scale" in a.option_strings)
    assert helps["run"] == helps["plan"]


@pytest.mark.slow
def test_plan_is_the_plan_run_walks(tmp_path):
    """footfall plan and footfall run plan from the same start and give the same plan (issue 17)."""
    import numpy as np

    from footfall.hal.log.reader import decoded
    from footfall.hal.log.records import plan_from_dict, plan_from_message
    out, log = tmp_path / "plan.json", tmp_path / "run.mcap"
    assert main(["plan", "--robot", "hyq", "--scenario", "pallet", "--seed", "2", "--out", str(out)]) == 0
    main(["run", "--robot", "hyq", "--scenario", "pallet", "--seed", "2", "--duration", "0.2", "--quiet",
          "--log", str(log)])
    planned = plan_from_dict(json.loads(out.read_text()))
    walked = next(plan_from_message(m) for _t, _lt, m in decoded(str(log), {"/planning/plan"}))
    walked.states.pop(1)  # the run's stand while the gains ramp up
    assert len(planned.states) == len(walked.states)
    for a, b in zip(planned.states, walked.states):
        assert a.swing_leg == b.swing_leg and a.duration == b.duration
        np.testing.assert_array_equal(a.stance, b.stance)
        np.testing.assert_array_equal(a.body.position, b.body.position)
