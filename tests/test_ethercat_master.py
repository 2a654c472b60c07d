"""Master + EthercatRobot against the emulated segment, with a small fake physics."""
import socket
import struct

import numpy as np
import pytest

from footfall.hal import grid
from footfall.hal.ethercat import cia402
from footfall.hal.ethercat.frames import Cmd, Datagram, decode_frame, encode_frame
from footfall.hal.ethercat.esc import REG_AL_CONTROL, REG_AL_STATUS, AlState
from footfall.hal.ethercat.robot import EthercatRobot
from footfall.hal.interface import HalError, JointLimits, RobotInterface
from footfall.hal.types import (CommandMode, ImuSample, JointCommand, JointStates, LoadCellSample,
                                SensorFrame, hybrid_torque)
from footfall.sim_backends.ethercat_emulator import (EmulatedSegment, EmulatorServer, integrator_physics,
                                                     spawn_emulator)

N = 12
QUAT = np.array([0.0, 0.0, np.sin(0.15), np.cos(0.15)])


class DoubleIntegrator(RobotInterface):
    """tau = I ddq per joint, 1 ms steps: what the emulated drives push on."""

    def __init__(self, inertia=0.05):
        big = np.full(N, 100.0)
        super().__init__(JointLimits(-big, big, np.full(N, 150.0), big), check_joint_limits=False)
        self.I = inertia
        self.q = np.zeros(N)
        self.dq = np.zeros(N)
        self.tau = np.zeros(N)
        self.t_ns = 0
        self.commands = []

    def _write(self, cmd):
        assert cmd.mode == CommandMode.NORMAL and not cmd.kp.any() and not cmd.kd.any()
        self.tau = hybrid_torque(cmd, self.q, self.dq, self.limits.tau_max)
        self.dq += self.tau / self.I * 1e-3
        self.q += self.dq * 1e-3
        self.t_ns += 1_000_000

    def _read(self):
        t = self.t_ns
        return SensorFrame(t, JointStates(q=self.q.copy(), dq=self.dq.copy(), tau=self.tau.copy(), stamp_ns=t),
                           ImuSample(QUAT.copy(), np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.5, 9.8]), t),
                           LoadCellSample(np.array([10.0, 20.0, 30.0, 40.0]), stamp_ns=t))


@pytest.fixture
def rig(cfg):
    phys = DoubleIntegrator()
    seg = EmulatedSegment.for_robot(cfg, phys)
    srv = EmulatorServer(seg, "127.0.0.1", 0).start()
    robots = []

    def connect(**kw):
        big = np.full(N, 3.0)
        kw.setdefault("limits", JointLimits(-big, big, np.full(N, 150.0), np.full(N, 30.0)))
        kw.setdefault("timeout_s", 0.02)
        enable = kw.pop("enable", True)  # False: the segment to OP only (configure)
        r = EthercatRobot(cfg, "127.0.0.1", srv.port, **kw)
        robots.append(r)
        r.enable() if enable else r.configure()
        return r
    yield phys, seg, srv, connect
    for r in robots:
        r.close()
    srv.stop()


def _cmd(q=0.4, kp=30.0, kd=3.0):
    return JointCommand(q_des=np.full(N, q), kp=np.full(N, kp), kd=np.full(N, kd))


def _run(r, cmd, n):
    for _ in range(n):
        r.read()
        r.write(cmd.copy())
    return r.read()


# --------------------------------------------------------------------------- plain operation
@pytest.mark.parametrize("mode", ["cst", "csp"])
def test_reaches_commanded_position_through_the_master(rig, mode):
    phys, seg, srv, connect = rig
    r = connect(mode=mode)
    assert all(s == cia402.State.OPERATION_ENABLED for s in r.drive_states())
    assert [sl.al_state for sl in seg.slaves] == [AlState.OP] * 14
    t0 = r.read().stamp_ns
    f = _run(r, _cmd(), 1500)
    assert np.allclose(f.joints.q, 0.4, atol=5e-3), f.joints.q
    assert np.allclose(phys.q, 0.4, atol=5e-3)
    assert abs(f.joints.dq).max() < 0.05
    assert f.stamp_ns - t0 == 1500 * 1_000_000  # one physics step per write
    # (what the HAL hands on: the frame grid's half step beside the process image's float32)
    assert np.allclose(f.imu.orientation, QUAT, atol=1e-6 + grid.QUATERNION / 2)
    assert np.allclose(f.imu.angular_velocity, [0.1, -0.2, 0.3], atol=1e-6 + grid.GYRO / 2)
    assert np.allclose(f.load_cells.values, [10, 20, 30, 40])
    assert not r.has_error and r.master.lost_frames == 0 and r.master.wkc_errors == 0
    drive_modes = {int(d.mode) for d in seg.drives}
    assert drive_modes == {cia402.MODE_CST if mode == "cst" else cia402.MODE_CSP}


def test_cst_sends_hybrid_torque_as_target_torque(rig):
    phys, seg, srv, connect = rig
    r = connect()
    cmd = JointCommand(tau_ff=np.linspace(-6, 6, N))
    r.read()
    r.write(cmd.copy())
    assert np.allclose(phys.tau, np.linspace(-6, 6, N), atol=0.01)  # 0.01 N m per mille of 10 N m
    f = r.read()
    assert np.allclose(f.joints.tau, np.linspace(-6, 6, N), atol=0.011)


def test_process_image_and_expected_working_counter(rig, cfg):
    phys, seg, srv, connect = rig
    r = connect()
    m = r.master
    assert m.image.out_size == 12 * 19 and m.image.in_size == 12 * 15 + 44 + 18
    assert m.expected_wkc == (12 * 3 + 1 + 1, 14, 1)


# --------------------------------------------------------------------------- the emulated ESCs
def test_auto_increment_addressing_and_broadcast_count(cfg):
    seg = EmulatedSegment.for_robot(cfg, DoubleIntegrator())
    # APRD position 1 (ADP FFFF) register 0 (ESC type) + BRD register 0
    raw = bytearray(encode_frame([Datagram(Cmd.APRD, 7, 0xFFFF, 0x0000, length=1),
                                  Datagram(Cmd.BRD, 7, 0x0000, 0x0000, length=1)]))
    n = seg.process(raw, len(raw))
    assert n == len(raw)
    # hand-worked reply: ADP incremented by each of the 14 slaves: 0xFFFF + 14 = 0x000D;
    # data 0x11 from slave 1, WKC 1; the BRD has WKC 14 (one per slave)
    assert bytes(raw[2:16]) == bytes([0x01, 0x07, 0x0D, 0x00, 0x00, 0x00, 0x01, 0x80, 0x00, 0x00,
                                      0x11, 0x01, 0x00])[:13] + bytes([raw[15]])
    a, b = decode_frame(raw)
    assert (a.adp, a.data, a.wkc) == (0x000D, b"\x11", 1)
    assert (b.data, b.wkc) == (b"\x11", 14)


def test_al_state_machine_refuses_invalid_transitions(cfg):
    seg = EmulatedSegment.for_robot(cfg, DoubleIntegrator())

    def al(cmd_dgs):
        raw = bytearray(encode_frame(cmd_dgs))
        seg.process(raw, len(raw))
        return decode_frame(raw)
    al([Datagram(Cmd.APWR, 0, 0, 0x0010, struct.pack("<H", 0x1001))])
    # INIT -> OP is not a valid request: error bit, code 0x0011, state stays INIT
    al([Datagram(Cmd.FPWR, 0, 0x1001, REG_AL_CONTROL, struct.pack("<H", 8))])
    st, _, code = struct.unpack("<HHH", al([Datagram(Cmd.FPRD, 0, 0x1001, REG_AL_STATUS, length=6)])[0].data)
    assert (st, code) == (0x11, 0x0011)
    # an unacknowledged error blocks going up; acknowledged PRE-OP works
    al([Datagram(Cmd.FPWR, 0, 0x1001, REG_AL_CONTROL, struct.pack("<H", 0x12))])
    assert seg.slaves[0].al_state == AlState.PRE_OP and not seg.slaves[0].al_error
    # SAFE-OP without sync managers configured: invalid output configuration 0x001D
    al([Datagram(Cmd.FPWR, 0, 0x1001, REG_AL_CONTROL, struct.pack("<H", 4))])
    assert seg.slaves[0].al_state == AlState.PRE_OP and seg.slaves[0].al_code == 0x001D


# --------------------------------------------------------------------------- faults -> damping
def _assert_damping(r, phys, cycles=5):
    for _ in range(cycles):
        dq = r.read().joints.dq  # what the host knows when it computes the command
        r.write(_cmd(q=1.0, kp=200.0))
    ok = [j for j in range(N) if seg_drive_enabled(r, j)]
    assert ok, "no drive left to damp"
    # the base class sends DAMPING instead of the stiff command: tau = -5 dq on the host,
    # sent as CST target torque (0.01 N m resolution)
    assert np.allclose(phys.tau[ok], -5.0 * dq[ok], atol=0.011), (phys.tau, dq)
    # and the feedback keeps flowing while damping (inputs of a tripped cycle still count)
    f = r.read()
    assert np.allclose(f.joints.q, phys.q, atol=2e-6 + grid.ANGLE / 2)
    assert np.allclose(f.joints.dq, phys.dq, atol=2e-6 + grid.JOINT_RATE / 2)
    return dq


def seg_drive_enabled(r, j):
    return cia402.state_from_statusword(int(r._sw[j])) == cia402.State.OPERATION_ENABLED


def test_single_wrong_working_counter_is_tolerated_a_run_trips_damping(rig):
    phys, seg, srv, connect = rig
    r = connect()
    _run(r, _cmd(), 200)
    seg.faults.corrupt_wkc = 1
    _run(r, _cmd(), 5)
    assert not r.has_error and r.master.wkc_errors == 1
    seg.faults.corrupt_wkc = 3
    _run(r, _cmd(), 3)
    assert r.has_error
    assert "working counter 37, expected 38" in r.fault_reasons[0]
    assert "3 faulty cycles in a row" in r.fault_reasons[0]
    _assert_damping(r, phys)


def test_lost_frames_trip_damping(rig):
    phys, seg, srv, connect = rig
    r = connect(timeout_s=0.05)  # (a loaded machine answers a kept frame late: only the dropped ones may count)
    _run(r, _cmd(), 200)
    seg.faults.drop_replies = 1
    _run(r, _cmd(), 3)
    # the frame is sent again within its cycle (executed without a second physics step)
    assert not r.has_error and r.master.lost_frames == 1 and r.master.lost_cycles == 0
    assert seg.repeats == 1
    seg.faults.drop_requests = 6
    seg.faults.drop_replies = 3  # three cycles whose three tries were all lost (requests, replies)
    _run(r, _cmd(), 4)
    assert r.has_error and "lost frame" in r.fault_reasons[0]
    assert r.master.lost_frames == 10 and r.master.lost_cycles == 3
    _assert_damping(r, phys)


def test_slave_dropping_out_of_op_mid_run(rig):
    phys, seg, srv, connect = rig
    r = connect()
    _run(r, _cmd(q=0.8), 150)  # moving
    assert abs(r.read().joints.dq).max() > 0.1
    seg.leave_op(4, AlState.SAFE_OP, 0x001B)
    r.read()
    r.write(_cmd(q=0.8))
    f = r.read()
    assert r.has_error
    reason = r.fault_reasons[0]
    assert "slave 4 'rf_hfe_joint'" in reason and "SAFE-OP + ERROR" in reason and "0x001B" in reason
    # the drive itself reacted (CiA 402 fault reaction: braking) and says so
    assert seg.drives[4].sm402.state in (cia402.State.FAULT_REACTION_ACTIVE, cia402.State.FAULT)
    assert any("drive 4 'rf_hfe_joint'" in x for x in f.faults)
    _assert_damping(r, phys)
    # the others keep OP and keep answering
    assert r.master.wkc_errors == 0


def test_unplugged_slave_is_named(rig):
    phys, seg, srv, connect = rig
    r = connect()
    _run(r, _cmd(), 20)
    seg.unplug(12)
    _run(r, _cmd(), 2)
    assert r.has_error and "slave 12 'imu'" in r.fault_reasons[0] and "does not answer" in r.fault_reasons[0]


def test_drive_fault_then_clear_faults_reenables(rig):
    phys, seg, srv, connect = rig
    r = connect()
    _run(r, _cmd(), 50)
    seg.drive_fault(2, cia402.ERR_OVERCURRENT)
    _run(r, _cmd(), 3)
    assert r.has_error and "drive 2 'lf_kfe_joint'" in r.fault_reasons[0]
    _run(r, _cmd(), 400)  # fault reaction ends once stopped
    assert seg.drives[2].sm402.state == cia402.State.FAULT
    r.clear_faults()
    assert not r.has_error and seg.drives[2].sm402.state == cia402.State.OPERATION_ENABLED
    f = _run(r, _cmd(), 1500)
    assert not r.has_error and np.allclose(f.joints.q, 0.4, atol=1e-2)


# --------------------------------------------------------------------------- bring-up errors
def test_transport_that_cannot_be_opened(cfg):
    big = np.full(N, 3.0)
    lim = JointLimits(-big, big, np.full(N, 150.0), big)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    with pytest.raises(HalError, match=rf"udp://127.0.0.1:{port} does not answer"):
        EthercatRobot(cfg, "127.0.0.1", port, limits=lim, timeout_s=0.01).enable()
    with pytest.raises(HalError, match="cannot be opened"):
        EthercatRobot(cfg, "127.0.0.1", 70000, limits=lim).enable()  # no name lookup: nothing leaves the host


def test_slave_that_never_reaches_op_is_named(rig):
    phys, seg, srv, connect = rig
    seg.refuse_state(13, AlState.OP, 0x001B)
    with pytest.raises(HalError) as e:
        connect()
    msg = str(e.value)
    assert "did not reach OP" in msg and "slave 13 'load_cells'" in msg
    assert "SAFE-OP + ERROR" in msg and "0x001B (sync manager watchdog)" in msg


def test_missing_slave_at_start_is_named(rig):
    phys, seg, srv, connect = rig
    seg.unplug(13)
    with pytest.raises(HalError, match=r"has 13 slaves, the description needs 14.*slave 13 'load_cells'"):
        connect()


def test_drive_that_never_enables_is_named(rig):
    phys, seg, srv, connect = rig
    seg.drives[7].sm402.step = lambda cw, stopped=True: cia402.State.NOT_READY_TO_SWITCH_ON
    with pytest.raises(HalError, match=r"drive 7 'lh_hfe_joint' stays in Not ready to switch on"):
        connect(enable_cycles=10)


# --------------------------------------------------------------------------- own process
def test_emulator_in_its_own_process(cfg):
    proc = spawn_emulator("hyq", integrator_physics, "127.0.0.1", 0)
    try:
        big = np.full(N, 1e3)
        r = EthercatRobot(cfg, "127.0.0.1", proc.port, limits=JointLimits(-big, big, np.full(N, 150.0), big),
                          timeout_s=0.2)
        r.enable()
        f = _run(r, _cmd(q=0.2, kp=20.0, kd=2.0), 300)
        assert not r.has_error and abs(f.joints.q - 0.2).max() < 0.05
        proc.inject("corrupt_wkc", 3)
        _run(r, _cmd(q=0.2, kp=20.0, kd=2.0), 3)
        assert r.has_error and "working counter" in r.fault_reasons[0]
        assert proc.stats()["steps"] >= 300
        r.close()
    finally:
        proc.stop()
    assert not proc.proc.is_alive()


def test_a_segment_not_brought_up_is_not_read_or_written(cfg):
    """Construction sends nothing; reading or writing before configure()/enable() says so, and
    closing sends nothing either."""
    big = np.full(N, 3.0)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    r = EthercatRobot(cfg, "127.0.0.1", port, limits=JointLimits(-big, big, np.full(N, 150.0), big))
    try:
        with pytest.raises(HalError, match="configure"):
            r.read()
        with pytest.raises(HalError, match="configure"):
            r.write(JointCommand())
        assert not r.configured and r.n_cycles == 0
    finally:
        r.close()
