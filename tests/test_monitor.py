"""The walk's 250 Hz monitor: a fall ends the run (unless the HAL has latched), heights and tilt
are tracked on the truth."""
import math
from types import SimpleNamespace

import numpy as np

from footfall.hal.types import RobotState
from footfall.monitor import FALL_ANGLE, WalkMonitor


def _quat_roll(a):
    return np.array([math.sin(a / 2), 0.0, 0.0, math.cos(a / 2)])


def _rig(latched=False, trunk=False):
    terrain = SimpleNamespace(meta={}, ground_height=lambda x, y: 0.1)
    traj = SimpleNamespace(k=0, current=SimpleNamespace(swing_leg=None))
    backend = SimpleNamespace(truth=lambda feet=True: None, trunk_contact=lambda: trunk)
    hal = SimpleNamespace(has_error=latched)
    truth = RobotState(position=np.array([0.0, 0.0, 0.6]))
    return WalkMonitor(backend, hal, terrain, SimpleNamespace(traj=traj), np.zeros(3), truth)


def test_upright_walk_goes_on_and_tracks_height_and_tilt():
    m = _rig()
    for a, z in ((0.1, 0.6), (-0.2, 0.5), (0.05, 0.55)):
        assert m(0, None, RobotState(position=np.array([0.0, 0.0, z]), orientation=_quat_roll(a))) is False
    assert m.falls == 0 and abs(m.rp_max - 0.2) < 1e-9 and abs(m.h_min - 0.4) < 1e-9


def test_a_tilt_past_the_fall_angle_ends_the_run_once():
    m = _rig()
    s = RobotState(position=np.array([0.0, 0.0, 0.3]), orientation=_quat_roll(FALL_ANGLE + 0.1))
    assert m(2_000_000_000, None, s) is True
    assert m.falls == 1 and m.fall_t == 2.0 and "roll/pitch" in m.fall_reason
    assert m(2_004_000_000, None, s) is False  # counted once


def test_trunk_contact_is_a_fall_and_a_latched_robot_runs_on_its_own_clock():
    m = _rig(latched=True, trunk=True)
    assert m(0, None, RobotState(position=np.array([0.0, 0.0, 0.3]))) is False  # latched: stop() ends it
    assert m.falls == 1 and m.fall_reason == "fell: trunk touched the ground"
