"""Foothold adaptation events on a hand-made swing (no simulator)."""
import numpy as np
import pytest

from footfall.control.adaptation import FootholdAdaptation
from footfall.control.controller import com_offset
from footfall.control.trajectory import TrajectoryGenerator
from footfall.hal.types import BodyPose, ImuSample, JointStates, LoadCellSample, Plan, SensorFrame, State


@pytest.fixture()
def swing(hyq):
    """One RF swing 0.3 m forward on flat ground, 1 s long, started on the generator."""
    feet = np.array([[0.37, 0.33, 0.02], [0.37, -0.33, 0.02], [-0.37, 0.33, 0.02], [-0.37, -0.33, 0.02]])
    body = BodyPose(np.array([0.0, 0.0, hyq.cfg.body_height]), np.zeros(3))
    target = feet.copy()
    target[1] += [0.3, 0.0, 0.0]
    plan = Plan([State(feet, body), State(target, body.copy(), swing_leg=1, duration=1.0, clearance=0.07)])
    tr = TrajectoryGenerator(hyq, com_offset(hyq))
    tr.set_plan(plan, hyq.nominal_q())
    ad = FootholdAdaptation(tr, hyq, hyq.mass * 9.81)
    return tr, ad, feet


def _frame(force_rf):
    return SensorFrame(0, JointStates(), ImuSample(), LoadCellSample(values=np.array([200.0, force_rf, 200.0, 200.0])))


def _run_to(tr, phase):
    while tr.seg_t < phase * tr.current.duration:
        tr.update(0)


def test_a_blocked_swing_foot_is_raised_over_what_it_hit(swing):
    tr, ad, feet = swing
    _run_to(tr, 0.45)
    foot = feet.copy()
    foot[1] = [0.40, -0.33, 0.06]  # stuck against a face, well behind the reference
    ad.update(_frame(300.0), foot, 0)
    assert ad.events["trips"] == 1 and ad.events["early_contacts"] == 0
    assert tr.current.clearance == pytest.approx(0.06 + 0.12 - 0.02)  # apex 12 cm above the contact
    assert ad.log[-1]["kind"] == "trip" and ad.log[-1]["leg"] == 1
    assert tr.seg_t < 0.40  # wound back: the foot lifts where it is before moving on
    ad.update(_frame(300.0), foot, 0)  # still touching during the cool-down: not a foothold
    assert ad.events["early_contacts"] == 0 and ad.events["trips"] == 1


def test_a_foot_on_its_reference_meeting_ground_is_an_early_contact_not_a_trip(swing):
    tr, ad, feet = swing
    _run_to(tr, 0.9)
    foot = tr.ref.feet.copy()
    foot[1][2] = 0.07  # where the reference is, 5 cm above the target: an unperceived top
    ad.update(_frame(300.0), foot, 0)
    assert ad.events["trips"] == 0 and ad.events["early_contacts"] == 1


def test_trips_are_bounded_per_swing(swing):
    tr, ad, feet = swing
    _run_to(tr, 0.5)
    foot = feet.copy()
    for z in (0.04, 0.10, 0.16, 0.22):
        foot[1] = [0.38, -0.33, z]
        ad.update(_frame(300.0), foot, 0)
        for _ in range(40):  # past the cool-down, no force
            ad.update(_frame(0.0), foot, 0)
        _run_to(tr, 0.5)
    assert ad.events["trips"] == ad.p.trip_max
