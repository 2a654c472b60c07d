"""Safety at the HAL edge: non-finite and implausible values never reach a device (issue 14)."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from footfall.hal.can import mit
from footfall.hal.interface import COMMAND_FIELDS, JOINT_NAMES, JointLimits, RobotInterface
from footfall.hal.plausibility import PlausibilityLimits, PlausibilityMonitor
from footfall.hal.types import (CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample,
                                SensorFrame)

MS = 1_000_000


class Fake(RobotInterface):
    """Twelve joints standing still; ``edit(frame, tick)`` changes the sample before read() sees it."""

    def __init__(self, *args, **kw):
        lim = JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                          dq_max=np.full(12, 10.0))
        super().__init__(lim, *args, **kw)
        self.t = 0
        self.sent: list[JointCommand] = []
        self.edit = None

    def _read(self):
        t = self.t
        f = SensorFrame(stamp_ns=t, joints=JointStates(q=np.full(12, 0.1), stamp_ns=t),
                        imu=ImuSample(angular_velocity=np.array([0.01, -0.02, 0.03]), stamp_ns=t),
                        load_cells=LoadCellSample(stamp_ns=t))
        if self.edit is not None:
            self.edit(f, t // MS)
        return f

    def _write(self, cmd):
        self.sent.append(cmd.copy())
        self.t += MS


def hold(stamp_ns=0):
    return JointCommand(q_des=np.full(12, 0.1), kp=np.full(12, 50.0), kd=np.full(12, 1.0),
                        tau_ff=np.full(12, 2.0), stamp_ns=stamp_ns)


def tick(r):
    """One 1 kHz tick as the scheduler does it: read, then write a command stamped with the frame."""
    f = r.read()
    r.write(hold(f.stamp_ns))
    return f


def run(r, n):
    for _ in range(n):
        tick(r)


# --------------------------------------------------------------------------- commands
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", COMMAND_FIELDS)
def test_non_finite_command_latches_and_the_same_write_sends_damping(field, bad):
    r = Fake()
    run(r, 5)
    cmd = hold(5 * MS)
    getattr(cmd, field)[4] = bad
    r.write(cmd)
    assert r.has_error
    assert r.fault_reasons == [f"non-finite command: {field} of RF_HFE is {float(bad)}"]
    assert len(r.sent) == 6 and r.sent[-1].mode == CommandMode.DAMPING
    assert r.sent[-1].stamp_ns == 5 * MS
    rep = r.safety_report()
    assert rep["latched"] and rep["latched_at_s"] == pytest.approx(0.005)
    assert rep["damping_at_s"] == pytest.approx(0.005) and rep["fault_to_damping_ms"] == 0.0
    # and every later command, however good, is damping
    r.write(hold(6 * MS))
    assert r.sent[-1].mode == CommandMode.DAMPING
    assert r.safety_report()["damping_at_s"] == pytest.approx(0.005)


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_finite_commands_are_clamped_and_pass():
    r = Fake()
    cmd = hold()
    cmd.tau_ff[0] = 1e4
    cmd.kp[1] = -5.0
    cmd.q_des[2] = 1e200  # beyond the dot's range (overflows to inf) but finite: clamped, not a fault
    r.write(cmd)
    assert not r.has_error
    s = r.sent[-1]
    assert s.mode == CommandMode.NORMAL and s.tau_ff[0] == 60.0 and s.kp[1] == 0.0 and s.q_des[2] == 3.0


def test_clamp_never_turns_nan_into_a_limit():
    from footfall.hal.ethercat.robot import EthercatRobot
    r = Fake()
    for clamp in (r.clamp, lambda c: EthercatRobot.clamp(r, c)):
        cmd = hold()
        cmd.tau_ff[3] = np.nan
        cmd.q_des[0] = np.nan
        clamp(cmd)
        assert np.isnan(cmd.tau_ff[3]) and np.isnan(cmd.q_des[0])
        assert np.all(np.isfinite(np.delete(cmd.tau_ff, 3)))


# --------------------------------------------------------------------------- readings
@pytest.mark.parametrize("field", ["q", "dq", "tau"])
def test_non_finite_joint_reading_latches_on_that_read(field):
    r = Fake()
    run(r, 10)

    def edit(f, k):
        if k == 10:
            getattr(f.joints, field)[2] = np.nan
    r.edit = edit
    f = r.read()
    assert r.has_error and r.fault_reasons == [f"non-finite joint reading: {field} of LF_KFE is nan"]
    assert r.latched_at_ns == f.stamp_ns == 10 * MS
    r.write(hold(f.stamp_ns))
    assert r.sent[-1].mode == CommandMode.DAMPING
    assert r.safety_report()["fault_to_damping_ms"] == 0.0


@pytest.mark.parametrize("field", ["orientation", "angular_velocity", "linear_acceleration"])
def test_non_finite_imu_reading_latches_on_that_read(field):
    r = Fake()
    run(r, 3)
    r.edit = lambda f, k: getattr(f.imu, field).__setitem__(1, np.inf)
    r.read()
    assert r.fault_reasons == [f"non-finite IMU reading: {field}[1] is inf"]


def _hold_from(onset_ms, duration_ms, fn):
    def edit(f, k):
        if onset_ms <= k < onset_ms + duration_ms:
            fn(f)
    return edit


def test_gyro_jump_to_30_rad_s_latches_within_a_few_ms():
    r = Fake()
    onset = 50
    r.edit = _hold_from(onset, 200, lambda f: f.imu.angular_velocity.__setitem__(0, 30.0))
    run(r, 300)
    rep = r.safety_report()
    assert rep["latched"] and "implausible gyro" in rep["reasons"][0], rep
    latency_ms = rep["latched_at_s"] * 1e3 - onset
    assert 0 <= latency_ms <= 3  # n_samples = 3: the third sample at 30 rad/s latches (2 ms)
    assert rep["fault_to_damping_ms"] == 0.0  # damping goes out in the same tick's write
    first_damped = next(i for i, c in enumerate(r.sent) if c.mode == CommandMode.DAMPING)
    assert first_damped == onset + round(latency_ms)
    assert all(c.mode == CommandMode.DAMPING for c in r.sent[first_damped:])


def test_gyro_step_below_the_magnitude_limit_latches_on_its_rate():
    r = Fake()
    r.edit = _hold_from(20, 100, lambda f: f.imu.angular_velocity.__setitem__(2, 8.0))  # < gyro_max
    run(r, 60)
    assert r.has_error and r.fault_reasons[0].startswith("implausible gyro rate"), r.fault_reasons
    assert r.latched_at_ns == 22 * MS


def test_fast_but_possible_gyro_ramp_does_not_latch():
    r = Fake()  # 500 rad/s^2 for 10 ms: a hard impact, not a sensor fault
    r.edit = lambda f, k: f.imu.angular_velocity.__setitem__(1, 0.5 * min(max(k - 20, 0), 10))
    run(r, 60)
    assert not r.has_error, r.fault_reasons


@pytest.mark.parametrize("what,fn", [
    ("gyro", lambda f: f.imu.angular_velocity.__setitem__(0, 30.0)),
    ("dq", lambda f: f.joints.dq.__setitem__(5, 50.0)),
    ("accel", lambda f: f.imu.linear_acceleration.__setitem__(2, 500.0)),
    ("temperature", lambda f: f.joints.temperature.__setitem__(7, 150.0)),
])
@pytest.mark.parametrize("samples", [1, 2])
def test_a_short_glitch_does_not_latch(what, fn, samples):
    r = Fake()
    r.edit = _hold_from(30, samples, fn)
    run(r, 60)
    assert not r.has_error, r.fault_reasons


@pytest.mark.parametrize("what,fn,start", [
    ("joint velocity", lambda f: f.joints.dq.__setitem__(5, -25.0),
     "implausible joint velocity: dq of RF_KFE is -25.00"),
    ("accel", lambda f: f.imu.linear_acceleration.__setitem__(0, 150.0), "implausible accelerometer"),
    ("temperature", lambda f: f.joints.temperature.__setitem__(8, 85.0),
     "over-temperature: LH_KFE at 85.0 degC, above 80.0 degC for 3 samples"),
])
def test_sustained_violation_latches(what, fn, start):
    r = Fake()
    r.edit = _hold_from(30, 500, fn)
    run(r, 50)
    assert r.has_error and r.fault_reasons[0].startswith(start), r.fault_reasons
    n = PlausibilityLimits().dq_samples if what == "joint velocity" else PlausibilityLimits().n_samples
    assert r.latched_at_ns == (30 + n - 1) * MS


def test_joint_speed_within_the_margin_and_warm_motors_do_not_latch():
    r = Fake()

    def edit(f, k):
        f.joints.dq[:] = 19.0  # dq_max 10, margin 1.0: up to 20 rad/s passes
        f.joints.temperature[:] = 79.0
        f.imu.linear_acceleration[:] = (30.0, 0.0, 40.0)
    r.edit = edit
    run(r, 50)
    assert not r.has_error, r.fault_reasons


def test_limits_are_configurable_and_n_samples_is_respected():
    r = Fake(plausibility=PlausibilityLimits(n_samples=10, temperature_max=60.0, gyro_max=math.inf,
                                             gyro_rate_max=math.inf))
    r.edit = _hold_from(5, 1000, lambda f: (f.joints.temperature.__setitem__(0, 65.0),
                                           f.imu.angular_velocity.__setitem__(0, 30.0)))
    run(r, 14)
    assert not r.has_error
    tick(r)
    assert r.fault_reasons == ["over-temperature: LF_HAA at 65.0 degC, above 60.0 degC for 10 samples"]


def test_monitor_alone_and_reset():
    m = PlausibilityMonitor(PlausibilityLimits(), np.full(12, 10.0), JOINT_NAMES)
    f = SensorFrame(stamp_ns=0, joints=JointStates(), imu=ImuSample(), load_cells=LoadCellSample())
    assert m.nonfinite(f) is None and m.check(f) is None
    f.joints.temperature[3] = 90.0
    assert [m.check(f) for _ in range(3)][-1].startswith("over-temperature: RF_HAA")
    m.reset()
    assert m.check(f) is None


# --------------------------------------------------------------------------- bookkeeping
def test_latch_bookkeeping_and_clear_faults():
    r = Fake()
    assert r.safety_report() == {"latched": False, "reasons": [], "latched_at_s": None,
                                 "damping_at_s": None, "fault_to_damping_ms": None}
    run(r, 7)  # last frame read at 6 ms
    r.latch("e-stop")
    r.latch("second", stamp_ns=123)
    r.latch("e-stop")
    assert r.fault_reasons == ["e-stop", "second"]
    assert r.latched_at_ns == 6 * MS  # no stamp given: the last frame's
    tick(r)  # frame at 7 ms, its command stamped 7 ms, replaced by damping
    rep = r.safety_report()
    assert rep == {"latched": True, "reasons": ["e-stop", "second"], "latched_at_s": pytest.approx(0.006),
                   "damping_at_s": pytest.approx(0.007), "fault_to_damping_ms": pytest.approx(1.0)}
    r.clear_faults()
    assert not r.has_error and r.latched_at_ns is None and r.damping_at_ns is None
    tick(r)
    assert r.sent[-1].mode == CommandMode.NORMAL
    r.latch("later", stamp_ns=42 * MS)
    assert r.safety_report()["latched_at_s"] == pytest.approx(0.042)


def test_device_faults_latch_with_the_frame_stamp_and_come_first():
    r = Fake()
    run(r, 4)

    def edit(f, k):
        f.faults.append("motor RF_KFE: error 2 over-current")
        f.joints.q[0] = np.nan
    r.edit = edit
    r.read()
    assert r.fault_reasons == ["motor RF_KFE: error 2 over-current"]
    assert r.latched_at_ns == 4 * MS


def test_joint_names_and_backward_compatible_constructor():
    lim = JointLimits(np.full(12, -1.0), np.full(12, 1.0), np.full(12, 5.0), np.full(12, 5.0))
    r = Fake(False)  # positional check_joint_limits, as the backends pass it
    assert not r.check_joint_limits and r.joint_names == list(JOINT_NAMES)
    names = [f"j{i}" for i in range(12)]
    r = Fake(joint_names=names)
    r.edit = lambda f, k: f.joints.tau.__setitem__(11, -np.inf)
    r.read()
    assert r.fault_reasons == ["non-finite joint reading: tau of j11 is -inf"]
    assert lim.q_margin == 0.15


def test_joint_limit_message_names_the_joint():
    r = Fake()
    r.edit = lambda f, k: f.joints.q.__setitem__(2, 3.5)
    r.read()
    assert r.fault_reasons[0].startswith("joint 2 (LF_KFE) at 3.500 rad is outside its limits")


def test_injector_sees_frames_and_commands_before_any_check():
    calls = []

    class Injector:
        def on_frame(self, frame):
            calls.append(("frame", frame.stamp_ns))
            if frame.stamp_ns == 3 * MS:
                frame.imu.angular_velocity[1] = np.nan

        def on_command(self, cmd):
            calls.append(("cmd", cmd.stamp_ns))
            cmd.tau_ff *= 2.0

    r = Fake()
    assert r.injector is None
    r.injector = Injector()
    run(r, 3)
    assert calls == [("frame", 0), ("cmd", 0), ("frame", MS), ("cmd", MS), ("frame", 2 * MS), ("cmd", 2 * MS)]
    assert np.all(r.sent[-1].tau_ff == 4.0)  # the injector's change reached the device
    r.read()
    assert r.fault_reasons == ["non-finite IMU reading: angular_velocity[1] is nan"]

    class NanCommand:
        def on_frame(self, frame):
            pass

        def on_command(self, cmd):
            cmd.kd[0] = np.nan

    r = Fake()
    r.injector = NanCommand()
    tick(r)
    assert r.fault_reasons == ["non-finite command: kd of LF_HAA is nan"] and r.sent[-1].mode == CommandMode.DAMPING


# --------------------------------------------------------------------------- encoders
def test_mit_packer_refuses_non_finite_values():
    m = mit.get_model("ak10-9")
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="non-finite"):
            mit.pack_command(m, 0.0, 0.0, 10.0, 1.0, bad)
        with pytest.raises(ValueError, match="non-finite"):
            mit.float_to_uint(bad, -18.0, 18.0, 12)
    rg = mit.Ranges([m] * 12)
    z = np.zeros(12)
    t = np.zeros(12)
    t[7] = np.nan
    with pytest.raises(ValueError, match=r"non-finite torque for motor 7 \(nan\)"):
        rg.pack_commands(z, z, z, z, t)
    kp = np.zeros(12)
    kp[0] = np.inf
    with pytest.raises(ValueError, match="non-finite kp for motor 0"):
        rg.pack_commands(z, z, kp, z, z)
    # finite values beyond the range are still clamped, as the firmware does
    raw = rg.pack_commands(np.full(12, 99.0), np.full(12, -99.0), np.full(12, 1e9), z, np.full(12, 1e30))
    assert mit.unpack_command(m, raw[:8]) == (m.p_max, m.v_min, m.kp_max, m.kd_min, m.t_max)
    with pytest.raises(ValueError, match="non-finite"):
        rg.pack_replies(np.arange(12), t, z, z, np.full(12, 25.0), np.zeros(12, dtype=int))
    with pytest.raises(ValueError, match="non-finite temperature"):
        rg.pack_replies(np.arange(12), z, z, z, np.full(12, np.nan), np.zeros(12, dtype=int))


def test_ethercat_pack_refuses_non_finite_values():
    from footfall.hal.ethercat import cia402
    from footfall.hal.ethercat.robot import EthercatRobot
    n = 12
    pdo = {k: np.zeros(n, dtype=np.int32) for k in ("cw", "tt", "tp", "vo", "to", "kp", "kd")}
    for mode in ("cst", "csp"):
        stub = SimpleNamespace(mode=mode, q=np.zeros(n), dq=np.zeros(n), _buf=np.zeros(n), _pos=np.zeros(n),
                               limits=SimpleNamespace(tau_max=np.full(n, 150.0)),
                               _per_mille=1.0 / (cia402.DEFAULT_RATED_TORQUE * cia402.TORQUE_PER_MILLE),
                               _cw=pdo["cw"], _tt=pdo["tt"], _tp=pdo["tp"], _vo=pdo["vo"], _to=pdo["to"],
                               _kp=pdo["kp"], _kd=pdo["kd"])
        cmd = hold()
        cmd.tau_ff[3] = np.nan
        with pytest.raises(ValueError, match="non-finite"):
            EthercatRobot.pack(stub, cmd)
        assert not any(a.any() for a in pdo.values())  # nothing was written to the PDOs


# --------------------------------------------------------------------------- end to end
def test_pybullet_gyro_fault_and_nan_command_latch_damping(hyq):
    from footfall.sim_backends.pybullet_backend import PybulletRobot, SimOptions
    from footfall.sim_backends.terrain import flat

    sim = PybulletRobot(hyq.cfg, flat(), SimOptions(noise=True), q0=hyq.nominal_q())
    try:
        q0 = hyq.nominal_q()
        cmd = JointCommand(q_des=q0.copy(), kp=np.full(12, 300.0), kd=np.full(12, 10.0))
        onset = 800

        class GyroFault:  # 30 rad/s roll rate from 0.8 s, for 200 ms: inside a 2000 dps gyro's range
            def on_frame(self, frame):
                if onset * MS <= frame.stamp_ns < (onset + 200) * MS:
                    frame.imu.angular_velocity[0] = 30.0

            def on_command(self, cmd):
                pass

        sim.injector = GyroFault()
        for _ in range(onset):  # the drop onto the ground and standing: no fault
            f = sim.read()
            c = cmd.copy()
            c.stamp_ns = f.stamp_ns
            sim.write(c)
        assert not sim.has_error, sim.fault_reasons
        for _ in range(50):
            f = sim.read()
            c = cmd.copy()
            c.stamp_ns = f.stamp_ns
            sim.write(c)
        rep = sim.safety_report()
        assert rep["latched"] and rep["reasons"][0].startswith("implausible gyro"), rep
        assert 0 <= rep["latched_at_s"] * 1e3 - onset <= 3
        assert rep["fault_to_damping_ms"] == 0.0
        # damping: the torque applied opposes the joint velocity only (hybrid_torque's damping_kd 5)
        f = sim.read()
        dq = sim.ground_truth(feet=False).dq.copy()
        c = cmd.copy()
        c.stamp_ns = f.stamp_ns
        sim.write(c)
        assert np.allclose(sim._tau, -5.0 * dq, atol=1e-9)

        sim.clear_faults()
        sim.injector = None
        f = sim.read()
        bad = cmd.copy()
        bad.tau_ff[4] = np.nan
        bad.stamp_ns = f.stamp_ns
        sim.write(bad)
        assert sim.fault_reasons == ["non-finite command: tau_ff of RF_HFE is nan"]
        assert np.all(np.isfinite(sim._tau)) and np.all(np.abs(sim._tau) < 150.0)
        assert sim.safety_report()["fault_to_damping_ms"] == 0.0
    finally:
        sim.close()
