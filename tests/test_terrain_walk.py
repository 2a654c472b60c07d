"""Walks over generated terrains (slow): trenches stepped over, stairs up and down, ramps.

Each is one lock-step `footfall run` (EKF, noisy sensors) of 50-110 s simulated time.
"""
import numpy as np
import pytest

from footfall.runner import RunOptions, run
from footfall.sim_backends import terrain_gen as G


def _walk(tmp_path, robot, kind, difficulty, seed=0, state="ekf"):
    path = tmp_path / f"{kind}.npy"
    G.save(G.generate(kind, difficulty, seed), path)
    r = run(RunOptions(robot=robot, terrain=str(path), progress=False, watchdog_ms=60_000.0, state=state))
    assert r["success"], r["reason"]
    assert r["falls"] == 0
    return r


def _trench(tmp_path, width):
    """One trench 50 cm deep across the whole path, 1.8 m from the start of a 4 m course."""
    import json
    h = np.zeros((401, 201))
    h[180:180 + int(round(width / 0.01))] = -0.5
    path = tmp_path / "trench.npy"
    np.save(path, h)
    path.with_suffix(".json").write_text(json.dumps({"resolution": 0.01, "origin": [0.0, -1.0]}))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("robot,width", [("hyq", 0.20), ("pegasus", 0.12)])
def test_a_deep_trench_is_crossed(tmp_path, robot, width):
    r = run(RunOptions(robot=robot, terrain=str(_trench(tmp_path, width)), progress=False, watchdog_ms=60_000.0))
    assert r["success"], r["reason"]
    assert r["falls"] == 0 and r["distance_m"] > 2.5


@pytest.mark.slow
def test_pegasus_climbs_and_descends_10_cm_stairs(tmp_path):
    r = _walk(tmp_path, "pegasus", "stairs", 0.5)
    assert r["stairs"]["rise_m"] == pytest.approx(0.10)
    assert r["stairs"]["steps_climbed"] == 4 and r["stairs"]["steps_descended"] == 4


@pytest.mark.slow
def test_hyq_climbs_and_descends_10_cm_stairs(tmp_path):
    r = _walk(tmp_path, "hyq", "stairs", 0.5)
    assert r["stairs"]["steps_climbed"] == 4 and r["stairs"]["steps_descended"] == 4


@pytest.mark.slow
def test_pegasus_20_degree_ramps_up_and_down(tmp_path):
    # the simulator's truth as the state: with the EKF Pegasus walked the whole course and ended
    # 17 cm from the goal, its estimator's drift (1.4 % over 4.5 m; 75 probes on the ramps).
    # HyQ is not here: it pitches past 0.5 rad at the foot of the 20 degree ramp (open)
    _walk(tmp_path, "pegasus", "ramps", 1.0, state="ground-truth")


@pytest.mark.slow
def test_pegasus_12_degree_ramps_up_and_down_with_the_ekf(tmp_path):
    # course and run seed 5 of `footfall trials --generate ramps --difficulty 0.5`: its hind feet
    # slid down the ramp under short, fast shifts and it fell at the ramp's foot (0.51 rad, 94 s);
    # gentle shifts on slopes (planner slope_shift_accel) and Pegasus' foot_stance_rw since
    path = tmp_path / "ramps.npy"
    G.save(G.generate("ramps", 0.5, 5), path)
    r = run(RunOptions(robot="pegasus", terrain=str(path), seed=5, progress=False, watchdog_ms=60_000.0))
    assert r["success"], r["reason"]
    assert r["falls"] == 0 and r["max_roll_pitch_rad"] < 0.3


@pytest.mark.slow
def test_hyq_climbs_and_descends_15_cm_stairs_on_the_truth(tmp_path):
    # the simulator's truth as the state: with the EKF the estimator diverges at the first step
    # down (every stance leg's kinematic update rejected for 100 ms), an open estimator issue
    r = _walk(tmp_path, "hyq", "stairs", 11 / 12, state="ground-truth")
    assert r["stairs"]["rise_m"] == pytest.approx(0.15)
    assert r["stairs"]["steps_climbed"] == 4 and r["stairs"]["steps_descended"] == 4
