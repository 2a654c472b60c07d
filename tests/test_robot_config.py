"""Robot descriptions: load_robot gives the URDF's joint limits and mass itself (no model has to
be built first), the same values pinocchio reads, and building a model changes no config."""
import numpy as np
import pytest

from footfall.robots import load_robot
from footfall.robots.model import RobotModel


@pytest.mark.parametrize("robot", ["hyq", "pegasus"])
def test_load_robot_has_the_urdf_limits_pinocchio_reads(robot):
    cfg = load_robot(robot)
    before = (cfg.q_min.copy(), cfg.q_max.copy(), cfg.dq_max.copy(), cfg.mass)
    model = RobotModel(cfg)
    assert np.array_equal(cfg.q_min, model.q_min) and np.array_equal(cfg.q_max, model.q_max)
    assert np.array_equal(cfg.dq_max, model.dq_max)
    assert cfg.mass == pytest.approx(model.mass, rel=1e-12)
    after = (cfg.q_min, cfg.q_max, cfg.dq_max, cfg.mass)
    assert all(np.array_equal(a, b) for a, b in zip(before, after))  # the model wrote nothing back


def test_two_loads_do_not_share_arrays():
    a, b = load_robot("hyq"), load_robot("hyq")
    a.q_min[0] = 99.0
    assert b.q_min[0] != 99.0
