"""BusManager + CanRobot over python-can's ``virtual`` bus, devices emulated in the same process."""
import itertools

import can
import numpy as np
import pytest

from footfall.hal.can import mit
from footfall.hal.can.bus import BusManager
from footfall.hal.can.config import can_config
from footfall.hal.can.robot import CanRobot
from footfall.hal.interface import HalError, JointLimits, RobotInterface
from footfall.hal.types import (CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample,
                                SensorFrame)
from footfall.robots import load_robot
from footfall.sim_backends.can_emulator import Emulator

_ids = itertools.count()


class DoubleIntegrator(RobotInterface):
    """Fake physics: twelve joints, I ddq = tau, one 1 ms step per write."""

    def __init__(self, inertia=0.05, q0=0.0):
        lim = JointLimits(q_min=np.full(12, -9.0), q_max=np.full(12, 9.0), tau_max=np.full(12, 100.0),
                          dq_max=np.full(12, 50.0))
        super().__init__(lim, check_joint_limits=False)
        self.I = inertia
        self.q = np.full(12, q0)
        self.dq = np.zeros(12)
        self.tau = np.zeros(12)
        self.t = 0
        self.writes = []

    def _write(self, cmd):
        assert np.all(cmd.kp == 0) and np.all(cmd.kd == 0), "the emulator must apply torques only"
        self.tau[:] = cmd.tau_ff
        self.dq += 0.001 * self.tau / self.I
        self.q += 0.001 * self.dq
        self.t += 1_000_000

    def _read(self):
        return SensorFrame(stamp_ns=self.t, joints=JointStates(q=self.q.copy(), dq=self.dq.copy(), tau=self.tau.copy()),
                           imu=ImuSample(orientation=np.array([0.0, 0.0, 0.38268343, 0.92387953]),
                                         angular_velocity=np.array([0.1, -0.2, 0.3])),
                           load_cells=LoadCellSample(values=np.array([100.0, 90.0, 80.0, 70.0])))


def limits():
    return JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                       dq_max=np.full(12, 20.0))


def setup(robot="pegasus", **emu_kw):
    tag = f"t{next(_ids)}-{id(emu_kw)}"
    cfg = can_config(robot, interface="virtual", channels=[f"{tag}-{i}" for i in range(4)])
    phys = DoubleIntegrator()
    emu = Emulator(cfg, phys, load_robot(robot).motor, **emu_kw)
    rob = CanRobot(cfg, limits(), peer=emu)
    rob.enable()
    return cfg, phys, emu, rob


def hold(q=0.3, kp=60.0, kd=2.0):
    return JointCommand(q_des=np.full(12, q), kp=np.full(12, kp), kd=np.full(12, kd))


def run(rob, cmd, n):
    f = None
    for _ in range(n):
        rob.write(cmd.copy())
        f = rob.read()
    return f


def test_commanded_position_is_reached_and_sensors_arrive():
    cfg, phys, emu, rob = setup()
    try:
        f = run(rob, hold(0.3), 400)
        assert np.allclose(f.joints.q, 0.3, atol=0.01)
        assert np.allclose(f.joints.q, phys.q, atol=mit.get_model("ak10-9").lsb()["p"] * 1.01)
        assert np.allclose(f.imu.orientation, [0, 0, 0.38268343, 0.92387953], atol=1e-4)
        assert np.allclose(f.imu.angular_velocity, [0.1, -0.2, 0.3], atol=1e-3)
        assert np.allclose(f.load_cells.values, [100, 90, 80, 70], atol=0.05)
        assert np.all(f.joints.temperature >= 25)
        assert f.stamp_ns == 400 * 1_000_000
        assert not rob.has_error
        s = rob.stats()
        assert s["missing"] == s["malformed"] == s["unknown"] == s["foreign"] == 0
        assert emu.steps == 400 and emu.partial_steps == 0
        load = s["per_bus"]
        assert 0.67 <= load[1]["load_nominal"] <= 0.81  # three motors + a load cell at 1 kHz
        assert load[0]["load_nominal"] > load[1]["load_nominal"]  # bus 0 also carries the IMU
    finally:
        rob.close()
        emu.close()


class Impulses(DoubleIntegrator):
    """An impulse every third step on the accelerometer and the gyro (contact chatter)."""

    def _read(self):
        f = super()._read()
        hit = (self.t // 1_000_000) % 3 == 0
        f.imu.linear_acceleration = np.array([7.0 if hit else -2.0, 0.0, 9.81])  # mean 1.0
        f.imu.angular_velocity = np.array([0.0, 0.5 if hit else -0.1, 0.0])  # mean 0.1
        return f


def test_imu_node_sends_the_mean_since_its_last_frame_not_an_aliased_sample():
    # one IMU frame per cycle round robin: each rate arrives every third cycle, in step with a
    # period-3 signal. A plain sample then reads +7 (or -2) every time, a constant bias; the
    # node's mean over the cycles since its last frame reads the signal's mean.
    tag = f"imu{next(_ids)}"
    cfg = can_config("pegasus", interface="virtual", channels=[f"{tag}-{i}" for i in range(4)])
    emu = Emulator(cfg, Impulses(), load_robot("pegasus").motor)
    rob = CanRobot(cfg, limits(), peer=emu)
    rob.enable()
    try:
        ax, wy = [], []
        for _ in range(300):
            rob.write(hold(0.0))
            f = rob.read()
            ax.append(f.imu.linear_acceleration[0])
            wy.append(f.imu.angular_velocity[1])
        ax, wy = np.array(ax[30:]), np.array(wy[30:])
        assert abs(ax.mean() - 1.0) < 0.01, ax.mean()
        assert abs(wy.mean() - 0.1) < 0.002, wy.mean()
        assert np.all(np.abs(ax - 1.0) < 0.01), np.unique(ax)  # every frame a mean, none a sample
    finally:
        rob.close()
        emu.close()


def test_motor_direction_and_offset_are_mapped():
    tag = f"dir{next(_ids)}"
    cfg = can_config("pegasus", interface="virtual", channels=[f"{tag}-{i}" for i in range(4)],
                     direction=np.array([1, -1, 1] * 4, dtype=float), offset=np.array([0.0, 0.1, -0.2] * 4))
    phys = DoubleIntegrator(q0=0.0)
    emu = Emulator(cfg, phys)
    rob = CanRobot(cfg, limits(), peer=emu)
    rob.enable()
    try:
        f = run(rob, hold(0.25), 400)
        assert np.allclose(f.joints.q, 0.25, atol=0.01) and np.allclose(phys.q, 0.25, atol=0.01)
    finally:
        rob.close()
        emu.close()


def test_dropped_replies_are_counted_and_the_robot_keeps_going():
    cfg, phys, emu, rob = setup(drop_reply_prob=0.05, seed=3)
    try:
        f = run(rob, hold(-0.4), 1000)
        s = rob.stats()
        assert not rob.has_error, rob.fault_reasons
        assert s["missing"] == emu.dropped_replies
        assert 0.035 * 12 * 1000 < s["missing"] < 0.065 * 12 * 1000
        assert np.allclose(f.joints.q, -0.4, atol=0.01)
    finally:
        rob.close()
        emu.close()


def test_wrong_length_and_unknown_ids_are_counted_and_ignored():
    cfg, phys, emu, rob = setup()
    rogue = can.Bus(interface="virtual", channel=cfg.channels[1])
    try:
        run(rob, hold(0.2), 50)
        rogue.send(can.Message(arbitration_id=cfg.master_id, data=[2, 1, 2], is_extended_id=False))  # short reply
        rogue.send(can.Message(arbitration_id=0x555, data=[0] * 8, is_extended_id=False))  # nobody's id
        rogue.send(can.Message(arbitration_id=cfg.master_id, data=[9] + [0] * 7, is_extended_id=False))  # motor 9
        rogue.send(can.Message(arbitration_id=cfg.loadcell_id(1), data=[1, 2], is_extended_id=False))  # bad DLC
        rogue.send(can.Message(arbitration_id=0x18FF0001, data=[0] * 8, is_extended_id=True))
        f = run(rob, hold(0.2), 300)
        s = rob.stats()
        assert s["malformed"] == 2 and s["unknown"] == 3
        assert s["per_bus"][1]["malformed"] == 2
        assert not rob.has_error
        assert np.allclose(f.joints.q, 0.2, atol=0.01)
        assert np.allclose(f.load_cells.values[1], 90.0, atol=0.05)
    finally:
        rogue.shutdown()
        rob.close()
        emu.close()


def test_second_commander_is_detected_and_damping_latched():
    cfg, phys, emu, rob = setup()
    rogue = can.Bus(interface="virtual", channel=cfg.channels[2])
    try:
        run(rob, hold(0.2), 100)
        assert not rob.has_error
        rogue.send(can.Message(arbitration_id=2, data=mit.pack_command(mit.get_model("ak10-9"), 1, 0, 50, 1, 0),
                               is_extended_id=False))
        run(rob, hold(0.2), 5)
        assert rob.has_error
        assert any("second commander" in r and cfg.channels[2] in r for r in rob.fault_reasons)
        assert rob.stats()["foreign"] == 1
        assert rob.damping_since_cycle is not None and rob.damping_since_cycle <= 102
        # what the motors got last is the damping command: kp 0, kd = damping_kd
        assert np.all(emu.cmd_kp == 0) and np.allclose(emu.cmd_kd, cfg.damping_kd, atol=0.01)
        assert np.all(np.abs(emu.cmd_t) < 0.05)
    finally:
        rogue.shutdown()
        rob.close()
        emu.close()


def test_emulator_stopped_gives_damping_within_10_ms_of_the_last_reply():
    cfg, phys, emu, rob = setup()
    sniff = [can.Bus(interface="virtual", channel=ch) for ch in cfg.channels]
    try:
        run(rob, hold(0.3), 200)
        for b in sniff:
            while b.recv(0) is not None:
                pass
        last_reply = int(rob.last_reply_cycle.max())
        rob.bus.peer = None  # the devices are gone: nobody answers any more
        run(rob, hold(0.3), 20)
        assert rob.has_error and any("no reply" in r for r in rob.fault_reasons)
        assert rob.damping_since_cycle - last_reply <= 10  # cycles of 1 ms
        raw = rob.bus._damp_raw[:8]  # the damping payload as the host packs it
        on_wire = [m for m in iter(lambda: sniff[0].recv(0), None) if m.arbitration_id == 1]
        first = next(k for k, m in enumerate(on_wire) if bytes(m.data) == raw)
        assert first + 1 <= 10
    finally:
        for b in sniff:
            b.shutdown()
        rob.close()
        emu.close()


def test_device_command_timeout_drops_into_damping():
    cfg, phys, emu, rob = setup(cmd_timeout_s=0.02)
    try:
        run(rob, hold(0.3), 50)
        phys.dq[:] = 1.0
        for _ in range(30):  # the host stops commanding; the device keeps running (as in free run)
            dq = emu.frame.joints.dq.copy()
            emu.step()
        assert emu.timed_out.all()
        assert np.allclose(emu.tau_motor, -cfg.damping_kd * dq, rtol=1e-6, atol=1e-9)
    finally:
        rob.close()
        emu.close()


def test_current_limit_and_over_temperature_fault():
    cfg, phys, emu, rob = setup(temp_limit_c=26.0, thermal_capacity=1.0)
    motor = load_robot("pegasus").motor
    try:
        f = run(rob, JointCommand(q_des=np.full(12, 2.5), kp=np.full(12, 400.0), kd=np.full(12, 0.0)), 3)
        assert np.all(np.abs(emu.tau_motor) <= motor.kt * motor.gear_ratio * motor.current_max + 1e-9)
        run(rob, JointCommand(q_des=np.full(12, 2.5), kp=np.full(12, 400.0), kd=np.full(12, 0.0)), 150)
        f = rob.read()
        assert (emu.error == 1).any()
        assert rob.has_error and any("over-temperature" in r for r in rob.fault_reasons)
        assert f.joints.fault.any() and f.joints.temperature.max() >= 26
    finally:
        rob.close()
        emu.close()


def test_set_zero_and_exit_motor_mode():
    cfg, phys, emu, rob = setup()
    try:
        run(rob, hold(0.5), 300)
        rob.bus.send_special("zero")
        rob.bus.gather()
        assert np.allclose(rob.bus.q, 0.0, atol=0.002)
        rob.bus.send_special("exit")
        rob.bus.gather()
        assert not emu.enabled.any()
    finally:
        rob.close()
        emu.close()


def test_no_devices_is_a_clear_error():
    cfg = can_config("pegasus", interface="virtual", channels=[f"empty{next(_ids)}-{i}" for i in range(4)])
    with pytest.raises(HalError, match="no motor answered.*footfall emulate --robot pegasus --transport "):
        CanRobot(cfg, limits(), start_timeout_s=0.1).enable()


def test_missing_socketcan_interface_says_how_to_create_it():
    cfg = can_config("pegasus", interface="socketcan", channels=["ffnone0", "ffnone1", "ffnone2", "ffnone3"])
    with pytest.raises(HalError, match=r"ip link add dev ffnone0 type vcan"):
        BusManager(cfg)


def test_raw_traffic_is_logged(tmp_path):
    tag = f"log{next(_ids)}"
    cfg = can_config("pegasus", interface="virtual", channels=[f"{tag}-{i}" for i in range(4)])
    emu = Emulator(cfg, DoubleIntegrator())
    path = tmp_path / "traffic.log"
    rob = CanRobot(cfg, limits(), peer=emu, log_path=path)
    rob.enable()
    run(rob, hold(0.1), 10)
    rob.close()
    emu.close()
    lines = path.read_text().splitlines()
    assert len(lines) >= 10 * (12 + 12 + 5)
    assert any(f"{tag}-0 001#" in ln for ln in lines)  # candump format: channel id#data


def test_hyq_config_over_the_bus():
    cfg, phys, emu, rob = setup("hyq")
    try:
        f = run(rob, hold(-0.3, kp=300.0, kd=8.0), 300)
        assert np.allclose(f.joints.q, -0.3, atol=0.01)
        assert rob.cfg.models()[0].name == "hyq-scale"
        assert rob.write(JointCommand(mode=CommandMode.OFF)) is None
    finally:
        rob.close()
        emu.close()


def test_bench_can_reports_the_virtual_cycle_and_the_hosts_own_share():
    from footfall.bench.can import format_bench, run_bench
    res = run_bench(cycles=30, interfaces=("virtual",), verbose=False)
    assert res["virtual"]["missing"] == 0 and res["virtual"]["host"]["median_us"] > 0
    nt = res["no_transport"]
    assert nt["frames_per_cycle"] == 17  # 12 replies and the sensor nodes' frames of one Pegasus cycle
    assert 0 < nt["host"]["median_us"] < res["virtual"]["host"]["p99_us"] * 10
    text = format_bench(res)
    assert "no transport" in text and "bus load" in text


def test_the_compiled_drive_law_is_the_numpy_law_bit_for_bit():
    """sim_backends/can_device_law.py against the numpy form it replaced, on random registers,
    states, timeouts, faults and limits (infinite current limits included)."""
    from footfall.hal.can import mit
    from footfall.hal.can.config import can_config
    from footfall.sim_backends import can_device_law as law
    cfg = can_config("pegasus", interface="virtual", channels=["a", "b", "c", "d"])
    rg = mit.Ranges(cfg.models())
    rng = np.random.default_rng(7)
    n = 12
    for trial in range(200):
        rows = rng.integers(0, 256, (n, 8), dtype=np.uint8)
        got = rng.random(n) < 0.7
        cmd = rng.standard_normal((5, n))
        ref = cmd.copy()
        r = rows.astype(np.int32)
        tmp = np.empty(n)
        for f, (name, ints) in enumerate((("p", (r[:, 0] << 8) | r[:, 1]), ("v", (r[:, 2] << 4) | (r[:, 3] >> 4)),
                                          ("kp", ((r[:, 3] & 0xF) << 8) | r[:, 4]), ("kd", (r[:, 5] << 4) | (r[:, 6] >> 4)),
                                          ("t", ((r[:, 6] & 0xF) << 8) | r[:, 7]))):
            rg.to_float(name, ints, tmp)
            np.copyto(ref[f], tmp, where=got)
        law.decode_commands(rows, got, rg._lo5, rg._full5, rg._span5, cmd)
        assert np.array_equal(cmd, ref)
        # the law
        p, v = rng.standard_normal(n), rng.standard_normal(n) * 5
        last, t_ref, timeout, kd_to = rng.random(n) * 0.1, 0.1, 0.05, 2.0
        armed, tripped = rng.random(n) < 0.8, rng.random(n) < 0.2
        enabled, error = rng.random(n) < 0.9, np.where(rng.random(n) < 0.1, 1, 0).astype(np.int64)
        tripped_ref, trip = tripped.copy(), armed & ~tripped & ((t_ref - last) > timeout)
        tripped_ref |= trip
        tau_ref = cmd[2] * (cmd[0] - p) + cmd[3] * (cmd[1] - v) + cmd[4]
        tau_ref = np.where(tripped_ref, -kd_to * v, tau_ref)
        tau_ref[~enabled | (error != 0)] = 0.0
        tau, timed_out = np.empty(n), np.zeros(n, dtype=bool)
        trips = law.law(cmd, p, v, t_ref, last, timeout, armed, tripped, timed_out, kd_to, enabled, error, tau)
        assert trips == int(trip.sum()) and np.array_equal(tripped, tripped_ref) and np.array_equal(timed_out, tripped_ref)
        assert np.array_equal(tau, tau_ref)
        # limits and heat
        t_max, kt = rng.random(n) * 5 + 0.5, rng.random(n) + 0.5
        i_max = np.where(rng.random(n) < 0.3, np.inf, rng.random(n) * 3 + 0.1)
        res, temp = rng.random(n), 25 + rng.random(n) * 90
        err_ref, temp_ref = error.copy(), temp.copy()
        x = np.clip(tau * 3, -t_max, t_max)
        cur_ref = np.clip(x / kt, -i_max, i_max)
        heat = cur_ref * cur_ref * res - (temp_ref - 25.0) / 1.5
        temp_ref += 1e-3 * heat / 150.0
        err_ref[(temp_ref > 100.0) & (err_ref == 0)] = 1
        cur, tm = np.empty(n), np.empty(n)
        law.limits_and_heat(tau * 3, t_max, kt, i_max, res, temp, 25.0, 1.5, 150.0, 1e-3, 100.0, error, cur, tm)
        assert np.array_equal(cur, cur_ref) and np.array_equal(tm, cur_ref * kt)
        assert np.array_equal(temp, temp_ref) and np.array_equal(error, err_ref)
