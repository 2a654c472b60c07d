"""End to end: the robots walk 1.5 m on flat ground through the real layers."""
import pytest

from footfall.runner import RunOptions, run


def _check(r):
    assert r["success"], r["reason"]
    assert r["falls"] == 0
    assert r["distance_m"] >= 1.4
    assert r["goal_error_m"] <= 0.10
    assert r["max_roll_pitch_rad"] < 0.5
    assert r["control"]["ticks_250hz"] * 4 == pytest.approx(r["control"]["ticks_1khz"], abs=4)


def test_hyq_walks_with_lstsq_vmc():
    r = run(RunOptions(robot="hyq", vmc="lstsq", duration=45, progress=False))
    _check(r)
    assert r["avg_speed_cm_s"] >= 4.0


@pytest.mark.slow
@pytest.mark.parametrize("robot,vmc", [("hyq", "qp"), ("pegasus", "lstsq"), ("pegasus", "qp")])
def test_walks_flat(robot, vmc):
    _check(run(RunOptions(robot=robot, vmc=vmc, duration=60, progress=False)))
