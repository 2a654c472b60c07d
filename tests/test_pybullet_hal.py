"""The pybullet backend implements the HAL: it reads back what it was set to."""
import numpy as np
import pytest

from footfall.hal import grid
from footfall.hal.types import CommandMode, JointCommand


@pytest.fixture()
def sim(hyq):
    from footfall.sim_backends.pybullet_backend import PybulletRobot
    from footfall.sim_backends.terrain import flat
    r = PybulletRobot(hyq.cfg, flat(), q0=hyq.nominal_q())
    yield r
    r.close()


def test_reads_back_the_pose_it_was_set_to(sim, hyq):
    q = hyq.nominal_q() + 0.05
    sim.reset_pose(q, position=[0.3, -0.2, 1.0], orientation=(0, 0, np.sin(0.2), np.cos(0.2)))
    frame = sim.read()
    # (on the frame grid: within half a step)
    assert np.allclose(frame.joints.q, q, atol=grid.ANGLE / 2)
    assert np.allclose(frame.imu.orientation, [0, 0, np.sin(0.2), np.cos(0.2)], atol=grid.QUATERNION / 2)
    truth = sim.ground_truth()
    assert np.allclose(truth.position, [0.3, -0.2, 1.0])


def test_applied_torque_is_the_hybrid_law_clamped(sim, hyq):
    frame = sim.read()
    cmd = JointCommand(q_des=frame.joints.q + 0.1, kp=np.full(12, 100.0), kd=np.zeros(12),
                       tau_ff=np.full(12, 1.0))
    cmd.tau_ff[0] = 1e4  # far beyond the 150 N m limit: the HAL clamps it
    sim.write(cmd)
    tau = sim.read().joints.tau
    assert tau[0] == pytest.approx(150.0)
    assert np.allclose(tau[1:], 1.0 + 100.0 * 0.1, atol=1e-6)


def test_one_write_is_one_millisecond(sim):
    t0 = sim.read().stamp_ns
    for _ in range(5):
        sim.write(JointCommand(mode=CommandMode.DAMPING))
    assert sim.read().stamp_ns - t0 == 5_000_000


def test_stands_and_feels_its_weight(sim, hyq):
    q0 = hyq.nominal_q()
    cmd = JointCommand(q_des=q0.copy(), kp=np.full(12, 300.0), kd=np.full(12, 10.0))
    for _ in range(1500):
        sim.read()
        sim.write(cmd.copy())
    f = sim.read()
    assert not sim.trunk_contact()
    assert f.load_cells.values.sum() == pytest.approx(hyq.mass * 9.81, rel=0.15)
    assert f.imu.linear_acceleration[2] == pytest.approx(9.81, abs=0.3)
    assert sim.ground_truth().contacts.all()


def test_joint_far_outside_its_limits_latches_damping(sim, hyq):
    q = hyq.nominal_q()
    q[2] = hyq.q_max[2] + 0.5
    sim.reset_pose(q, position=[0, 0, 1.0])
    sim.read()
    assert sim.has_error and "joint 2" in sim.fault_reasons[0]
    sim.write(JointCommand(q_des=q, kp=np.full(12, 300.0)))
    # damping: torque opposes velocity only, here zero velocity -> zero torque
    assert np.allclose(sim.read().joints.tau, 0.0)


def test_the_accelerometer_sees_the_motion_when_the_truth_is_read_first(hyq):
    """Over can-udp the simulator publishes its truth to another process after every step, then
    the emulator reads the HAL frame: that second read of the same instant must still carry the
    step's acceleration (it used to difference the velocity against itself: gravity only)."""
    from footfall.sim_backends.pybullet_backend import PybulletRobot, SimOptions
    from footfall.sim_backends.terrain import flat

    a, b = (PybulletRobot(hyq.cfg, flat(), SimOptions(noise=False), q0=hyq.nominal_q()) for _ in range(2))
    try:
        a.reset_pose(hyq.nominal_q(), position=[0.0, 0.0, 1.5])  # in the air: it falls
        b.reset_pose(hyq.nominal_q(), position=[0.0, 0.0, 1.5])
        cmd = JointCommand(q_des=hyq.nominal_q(), kp=np.full(12, 100.0), kd=np.full(12, 2.0))
        for _ in range(20):
            a.write(cmd.copy())
            b.write(cmd.copy())
            b.ground_truth()
            fa, fb = a.read(), b.read()
            assert np.allclose(fa.imu.linear_acceleration, fb.imu.linear_acceleration, atol=1e-9)
        assert abs(fa.imu.linear_acceleration[2]) < 1.0  # free fall: no specific force
    finally:
        a.close()
        b.close()


def test_drive_torque_is_hybrid_torque_bit_for_bit():
    """The backend's compiled drive law (a NORMAL command in one call) against hal.types.hybrid_torque,
    byte for byte, NaN, infinite limits and signed zeros included; other modes and other dtypes go
    through hybrid_torque itself."""
    from footfall.hal.types import CommandMode, JointCommand, hybrid_torque
    from footfall.sim_backends.pybullet_backend import drive_torque
    rng = np.random.default_rng(7)
    for k in range(3000):
        c = JointCommand(*(rng.standard_normal((5, 12)) * rng.choice([1e-3, 1.0, 100.0, 1e6], size=(5, 12))))
        q, dq = 3.0 * rng.standard_normal(12), 30.0 * rng.standard_normal(12)
        tau_max = 50.0 * np.abs(rng.standard_normal(12))
        if k % 7 == 0:
            q[k % 12] = np.nan
        if k % 11 == 0:
            c.kp[:] = 0.0
            c.kd[:] = 0.0
            c.tau_ff[k % 12] = -0.0
        if k % 13 == 0:
            tau_max[3] = np.inf
        if k % 17 == 0:
            c.mode = CommandMode.DAMPING if k % 2 else CommandMode.OFF
        assert drive_torque(c, q, dq, tau_max).tobytes() == hybrid_torque(c, q, dq, tau_max).tobytes(), k
    c = JointCommand(q_des=np.zeros(12, dtype=np.float32))  # not float64: numpy's way, same result
    assert np.array_equal(drive_torque(c, np.ones(12), np.ones(12), np.full(12, 5.0)),
                          hybrid_torque(c, np.ones(12), np.ones(12), np.full(12, 5.0)))
