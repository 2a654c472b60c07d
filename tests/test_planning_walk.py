"""End to end with the paper's planner: HyQ crosses the Table I courses in simulation.

Early contacts come from the unperceived obstacles (a foot meets a plank or a stone above its
planned foothold), late contacts from the stepping stones removed after the front legs used
them (a hind foot finds no stone where the map has one and probes down). Both are handled:
the run still reaches the goal, and the report counts the events.
"""
import pytest

from footfall.runner import RunOptions, run

DURATION = 150.0


def _walk(scenario, seed):
    # the simulator's truth as the state: these tests are about the plan and its adaptation, not
    # the estimator's drift (which alone can leave the robot > 10 cm from the goal over 3 m)
    r = run(RunOptions(robot="hyq", scenario=scenario, seed=seed, duration=DURATION, progress=False,
                       state="ground-truth"))
    assert r["planner"] == "paper"
    return r


def _check(r):
    assert r["success"], r["reason"]
    assert r["falls"] == 0
    assert r["goal_error_m"] <= 0.10
    assert r["max_roll_pitch_rad"] < 0.5
    assert r["avg_speed_cm_s"] >= 3.4


@pytest.mark.slow
def test_hyq_crosses_the_pallet():
    r = _walk("pallet", 0)
    _check(r)
    assert r["distance_m"] > 3.0
    assert r["base_height_min_m"] > 0.3


@pytest.mark.slow
def test_early_contacts_on_unperceived_obstacles():
    r = _walk("obstacles", 0)
    _check(r)
    assert r["events"]["early_contacts"] > 0
    assert r["events"]["replans"] >= r["events"]["early_contacts"]


@pytest.mark.slow
def test_late_contacts_where_stepping_stones_were_removed():
    r = _walk("stepping-stones", 0)
    _check(r)
    assert r["events"]["late_contacts"] > 0
    assert r["events"]["probes"] > 0
