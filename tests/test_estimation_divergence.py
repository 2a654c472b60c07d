"""EKF divergence detection (``Ekf.fault``): gross sensor faults trip it, normal walks do not,
and the compiled tick and its pure-Python form latch the same fault at the same tick."""
import numpy as np
import pytest

from footfall.estimation.ekf import Ekf, EkfParams
from footfall.estimation.synthetic import standing_truth, synthetic_walk
from footfall.hal.types import ImuSample, JointStates, LoadCellSample, SensorFrame
from footfall.sim_backends.sensors import SensorNoise

K0 = 1600  # fault onset (tick; 1 ms each). The synthetic crawl touches down at 0.8 + 0.35 i s
GATE_MSG = "estimator diverged: kinematic updates of all stance legs rejected for 100 ms"


@pytest.fixture(scope="module")
def walk(hyq):
    return synthetic_walk(hyq, duration=2.5)


@pytest.fixture(scope="module")
def stand(hyq):
    return standing_truth(hyq, duration=2.0)


@pytest.fixture(scope="module")
def run(play_filter):
    def run(model, truth, corrupt=None, robot="hyq", **over):
        noise = SensorNoise.for_robot(robot)
        params = EkfParams.from_sensors(noise, rolling_foot=False, **over)  # synthetic feet do not roll
        return play_filter(model, truth, noise, params, seed=1, nees_every=0, corrupt=corrupt).ekf
    return run


def _gyro(value, axis=0, start=K0, ticks=200):
    def corrupt(k, frame):
        if start <= k < start + ticks:
            frame.imu.angular_velocity[axis] = value
    return corrupt


def _joint_offset(delta, start=K0):
    def corrupt(k, frame):
        if k >= start:
            frame.joints.q += delta
    return corrupt


def _slip_and_bad_samples(k, frame):
    """What a walk may see without the filter having lost track: NaN / out-of-range samples
    (held), and one knee reading 0.15 rad off for 0.3 s (that leg gated, then re-anchored)."""
    if k % 97 == 0:
        frame.imu.angular_velocity[1] = np.nan
    if k % 113 == 0:
        frame.joints.q[4] = np.nan
    if k % 173 == 0:
        frame.joints.q[9] = 40.0
    if 800 <= k < 1100:
        frame.joints.q[5] += 0.15


def test_walk_with_a_slipping_leg_and_bad_samples_does_not_trip(hyq, walk, run):
    ekf = run(hyq, walk, _slip_and_bad_samples)
    c = ekf.counters
    assert c.gated > 0 and c.reanchored > 0 and c.imu_rejected > 0 and c.joints_rejected > 0
    assert ekf.fault is None and c.diverged == 0
    rep = ekf.report()
    assert rep["fault"] is None and rep["diverged"] == 0
    assert rep["rejected_run_max_s"] == 0.0  # the other legs carried every tick


@pytest.mark.parametrize("truth_name", ["walk", "stand"])
def test_gyro_held_wrong_for_200_ms_trips_and_latches(hyq, walk, stand, run, truth_name):
    truth = walk if truth_name == "walk" else stand
    ekf = run(hyq, truth, _gyro(5.0))  # 5 rad/s: inside HyQ's 8.55 rad/s gyro range
    assert ekf.fault is not None and ekf.fault.startswith(GATE_MSG), ekf.fault
    t = ekf.fault_stamp_ns * 1e-9
    assert K0 * 1e-3 + 0.1 <= t <= K0 * 1e-3 + 0.12, t  # 100 ms of rejections and a few to see it
    assert f"at t={t:.3f} s" in ekf.fault
    # latched: the fault ended at K0 + 200 and the walk went on to 2.5 s
    assert ekf.counters.diverged == 1 and ekf.report()["fault"] == ekf.fault
    ekf.reset(truth.state(0))
    assert ekf.fault is None and ekf.fault_stamp_ns is None and ekf.counters.diverged == 0
    assert ekf.report()["rejected_run_max_s"] == 0.0


def test_gyro_at_30_rad_s(hyq, pegasus, run):
    """In range for Pegasus' MEMS gyro (34.9 rad/s): the filter diverges and says so. Beyond
    HyQ's (8.55 rad/s) the sample is rejected at the input and the last good one held."""
    ekf = run(pegasus, standing_truth(pegasus, duration=2.0), _gyro(30.0, axis=1), robot="pegasus")
    assert ekf.fault is not None and ekf.fault.startswith(GATE_MSG), ekf.fault
    assert ekf.counters.imu_rejected == 0
    ekf = run(hyq, standing_truth(hyq, duration=2.0), _gyro(30.0, axis=1))
    assert ekf.fault is None and ekf.counters.imu_rejected == 200


@pytest.mark.parametrize("start", [K0, 1500])  # 1500: the fault begins as a foot touches down
@pytest.mark.parametrize("delta", [0.5, -0.5])
def test_all_joints_offset_by_half_a_radian_trips_while_walking(hyq, walk, run, start, delta):
    ekf = run(hyq, walk, _joint_offset(delta, start))
    assert ekf.fault is not None and ekf.fault.startswith(GATE_MSG), ekf.fault
    # every stance foot gated for reanchor_after (50) ticks, re-anchored, and no foot it had
    # before agreed again: 100 ms after the onset
    assert ekf.fault_stamp_ns == (start + 99) * 1_000_000
    assert ekf.counters.joints_rejected == 0  # in range: only the innovation gate sees it


def test_joints_frozen_at_an_offset_trip_while_standing(hyq, stand, run):
    frozen = {}

    def corrupt(k, frame):
        if k == K0:
            frozen["q"] = frame.joints.q + 0.5
        if k >= K0:
            frame.joints.q[:] = frozen["q"]
    ekf = run(hyq, stand, corrupt)
    assert ekf.fault is not None and ekf.fault.startswith(GATE_MSG), ekf.fault


def test_detection_can_be_switched_off(hyq, walk, run):
    ekf = run(hyq, walk, _joint_offset(0.5), detect_divergence=False)
    assert ekf.fault is None and ekf.counters.reanchored > 0


def test_the_python_form_latches_the_same_fault_at_the_same_tick(hyq, walk):
    """From 20 ms before a gyro fault on, the compiled filter and a copy of it run as plain
    Python: the same fault, latched at the same tick, the same divergence-test state."""
    from footfall.estimation.synthetic import frames
    from footfall.sim_backends.sensors import SensorSuite
    params = EkfParams.from_sensors(SensorNoise.tactical(), rolling_foot=False)
    fast = Ekf(hyq, params)
    fast.reset(walk.state(0))
    stream = frames(walk, SensorSuite(SensorNoise.tactical(), 1), _gyro(2.0, axis=2))
    for k, frame in stream:
        fast.update(frame, walk.contacts[k])
        if k == K0 - 20:
            break
    slow = Ekf(hyq, params, compiled=False)
    slow.reset(walk.state(0))
    slow._F[:], slow._N[:], slow._stamp = fast._F, fast._N, fast._stamp
    for k, frame in stream:
        fast.update(frame, walk.contacts[k])
        slow.update(frame, walk.contacts[k])
        if k == K0 + 110:
            break
    assert fast.fault is not None and fast.fault.startswith(GATE_MSG), fast.fault
    assert slow.fault == fast.fault and slow.fault_stamp_ns == fast.fault_stamp_ns
    np.testing.assert_array_equal(slow._N, fast._N)


def _frames(model, truth, n, contacts):
    frame = SensorFrame(stamp_ns=0, joints=JointStates(), imu=ImuSample(), load_cells=LoadCellSample())
    for k in range(1, n + 1):
        frame.stamp_ns = k * 1_000_000
        frame.imu.linear_acceleration[:] = truth.f_b[0]
        frame.joints.q[:] = truth.q[0]
        yield frame, truth.contacts[0] if k < 200 else contacts


def test_velocity_std_above_its_bound_trips(hyq, stand):
    """The robot lifted off the ground: no foot in stance, the IMU alone, the velocity's
    uncertainty grows (HyQ's default bound of 1 m/s is reached after ~25 s, Pegasus' after ~9 s)."""
    ekf = Ekf(hyq, EkfParams.from_sensors(SensorNoise.tactical(), rolling_foot=False, diverge_velocity_std=0.06))
    ekf.reset(stand.state(0))
    for frame, contacts in _frames(hyq, stand, 10_000, np.zeros(4, dtype=bool)):
        ekf.update(frame, contacts)
        if ekf.fault:
            break
    assert ekf.fault is not None and "velocity" in ekf.fault and "above its 0.06 m/s bound" in ekf.fault, ekf.fault
    assert ekf.fault.startswith("estimator diverged: velocity ")
    assert 1.0 < ekf.fault_stamp_ns * 1e-9 < 10.0


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("what", ["covariance", "state"])
def test_non_finite_covariance_or_state_trips(hyq, stand, what):
    ekf = Ekf(hyq)
    ekf.reset(stand.state(0))
    frames = _frames(hyq, stand, 20, stand.contacts[0])
    for _ in range(10):
        ekf.update(*next(frames))
    assert ekf.fault is None
    if what == "covariance":
        ekf.P[22, 22] = np.inf  # gyro bias y
    else:
        ekf.v[0] = np.nan
    ekf.update(*next(frames))
    assert ekf.fault is not None and "t=0.011 s" in ekf.fault, ekf.fault
    # the gyro bias' inf reaches the attitude's variance in the prediction, a NaN velocity the
    # position; S is then not finite, so not positive definite: the update is skipped (counted)
    expect = ("non-finite covariance (P[6, 6], attitude about world x)" if what == "covariance"
              else "non-finite state (position x)")
    assert ekf.fault.startswith("estimator diverged: " + expect), ekf.fault
    assert ekf.counters.not_positive_definite == 1
