"""Wire faults are faults: forged replies, second commanders, replies without a request, silent
motors, lost frames (start-up included), device-side watchdogs -- over CAN (python-can virtual
with the emulator in process, udp_multicast with it in its own process) and over the
EtherCAT-style segment (served on 127.0.0.1 in a thread)."""
import itertools
import os
import socket
import threading
import time

import can
import numpy as np
import pytest

from footfall.hal.can import mit
from footfall.hal.can.config import can_config
from footfall.hal.can.robot import ERR_WATCHDOG, CanRobot
from footfall.hal.interface import JointLimits
from footfall.hal.types import JointCommand
from footfall.robots import load_robot
from footfall.sim_backends.can_emulator import Emulator, IntegratorPhysics

_ids = itertools.count()
J = 4  # RF_HFE: bus 1, motor id 2


def limits():
    return JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                       dq_max=np.full(12, 20.0))


def channels(tag):
    return [f"{tag}{next(_ids)}-{os.getpid()}-{i}" for i in range(4)]


def can_rig(robot_kw=None, **emu_kw):
    cfg = can_config("pegasus", interface="virtual", channels=channels("ws"))
    phys = IntegratorPhysics(inertia=0.05)
    emu = Emulator(cfg, phys, load_robot("pegasus").motor, **emu_kw)
    robot_kw = dict(robot_kw or {})
    enable = robot_kw.pop("enable", True)
    rob = CanRobot(cfg, limits(), peer=emu, **robot_kw)
    if enable:
        rob.enable()
    return cfg, phys, emu, rob


def hold(q=0.2, kp=40.0, kd=2.0):
    return JointCommand(q_des=np.full(12, q), kp=np.full(12, kp), kd=np.full(12, kd))


def run(rob, n, cmd=None, until=None):
    """n cycles of write + read; with ``until``, stop after the cycle where it holds (returns count)."""
    cmd = cmd or hold()
    for k in range(n):
        rob.write(cmd.copy())
        rob.read()
        if until is not None and until():
            return k + 1
    return n


def close_all(*objs):
    for o in objs:
        try:
            o.close()
        except Exception:
            pass


def damped_within(rob, onset_cycle, cycles=10):
    """The first damping command went out at most ``cycles`` writes after the onset."""
    return rob.damping_since_cycle is not None and rob.damping_since_cycle - onset_cycle <= cycles


# --------------------------------------------------------------------------- CAN, in process
def test_can_forged_reply_is_latched_within_10_cycles():
    cfg, phys, emu, rob = can_rig()
    try:
        run(rob, 100)
        assert not rob.has_error, rob.fault_reasons
        onset = rob.n_cycles
        assert rob.wire_fault("forged-reply", True, joint=J)
        k = run(rob, 10, until=lambda: rob.has_error)
        assert rob.has_error and k <= 10
        assert any("two devices answer as motor id 2" in r and cfg.channels[1] in r and "RF_HFE" in r
                   for r in rob.fault_reasons), rob.fault_reasons
        run(rob, 2)
        assert damped_within(rob, onset)
        # the forged value was never taken: the host's q of the joint stays the true one
        assert abs(rob.bus.q[J] - phys.q[J]) < 0.01
        assert rob.stats()["duplicate"] >= 1
        assert rob.wire_fault("forged-reply", False, joint=J)
    finally:
        close_all(rob, emu)


def test_can_second_commander_is_latched():
    cfg, phys, emu, rob = can_rig()
    try:
        run(rob, 50)
        onset = rob.n_cycles
        assert rob.wire_fault("second-commander", True, joint=J)
        run(rob, 10, until=lambda: rob.has_error)
        assert any("second commander on bus " + cfg.channels[1] in r for r in rob.fault_reasons), rob.fault_reasons
        run(rob, 2)
        assert damped_within(rob, onset)
        assert np.all(emu.cmd_kp[[0, 1, 2, 3, 5]] == 0)  # what the motors got last is damping
    finally:
        close_all(rob, emu)


def test_can_motor_silent_is_latched_within_10_cycles():
    cfg, phys, emu, rob = can_rig()
    try:
        run(rob, 50)
        onset = rob.n_cycles
        assert rob.wire_fault("motor-silent", True, joint=J)
        k = run(rob, 12, until=lambda: rob.has_error)
        assert rob.has_error and k <= 10
        assert any("no reply" in r and "RF_HFE" in r for r in rob.fault_reasons), rob.fault_reasons
        run(rob, 2)
        assert damped_within(rob, onset)
    finally:
        close_all(rob, emu)


def test_can_unknown_wire_fault_kind_is_refused():
    cfg, phys, emu, rob = can_rig()
    try:
        assert rob.wire_fault("cosmic-ray", True) is False
    finally:
        close_all(rob, emu)


def test_can_frame_loss_5pct_both_ways_from_start_up_is_survived():
    cfg, phys, emu, rob = can_rig(robot_kw={"frame_loss_pct": 5.0, "fault_seed": 11})
    try:
        assert rob.enabled and emu.enabled.all()
        run(rob, 2000, cmd=hold(0.3))
        s = rob.stats()
        assert not rob.has_error, rob.fault_reasons
        assert 0.03 * 12 * 2000 < s["lost_tx"] < 0.07 * 12 * 2000, s["lost_tx"]
        assert s["lost_rx"] > 0.03 * 12 * 2000, s["lost_rx"]
        assert s["duplicate"] == 0 and s["foreign"] == 0
        assert np.allclose(rob.bus.q, 0.3, atol=0.02)
        assert rob.wire_fault("frame-loss", False)
        run(rob, 20)
        assert rob.stats()["lost_tx"] == s["lost_tx"]
    finally:
        close_all(rob, emu)


def test_can_enable_is_a_separate_step():
    cfg = can_config("pegasus", interface="virtual", channels=channels("en"))
    emu = Emulator(cfg, IntegratorPhysics(), load_robot("pegasus").motor)
    rob = CanRobot(cfg, limits(), peer=emu)
    try:
        assert not rob.enabled and not emu.enabled.any() and emu.specials == 0
        rob.write(hold())  # nothing goes out before enable()
        rob.read()
        assert emu.commands == 0 and rob.writes_before_enable == 1 and not rob.has_error
        rob.enable()
        assert rob.enabled and emu.enabled.all()
        run(rob, 100)
        assert not rob.has_error and emu.commands == 1200
    finally:
        close_all(rob, emu)


# --------------------------------------------------------------------------- CAN, a device by hand
class HandDevices:
    """The twelve motors played by hand on their own virtual bus objects (no emulator)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.buses = [can.Bus(interface="virtual", channel=ch) for ch in cfg.channels]
        self.ranges = mit.Ranges(cfg.models())
        self.ids = np.asarray(cfg.motor_id)

    def reply(self, j, q=0.0, err=0):
        raw = self.ranges.pack_replies(self.ids, np.full(12, q), np.zeros(12), np.zeros(12),
                                       np.full(12, 30.0), np.full(12, err))
        m = can.Message(arbitration_id=self.cfg.master_id, data=raw[8 * j:8 * j + 8], is_extended_id=False)
        self.buses[int(self.cfg.bus_of_joint[j])].send(m)

    def drain(self):
        n = 0
        for b in self.buses:
            while b.recv(0) is not None:
                n += 1
        return n

    def answer(self, skip=(), q=0.0):
        self.drain()
        for j in range(12):
            if j not in skip:
                self.reply(j, q)

    def close(self):
        for b in self.buses:
            b.shutdown()


def hand_rig(stepped_clock: bool = True):
    cfg = can_config("pegasus", interface="virtual", channels=channels("hd"), reply_timeout_s=0.002)
    dev = HandDevices(cfg)
    rob = CanRobot(cfg, limits(), stepped_clock=stepped_clock)
    rob.enabled = True  # the handshake is played by hand below: skip it
    rob.bus.replies_async = not stepped_clock  # (as enable() sets it)
    return cfg, dev, rob


def cycle(rob, dev, skip=(), extra=None):
    rob.write(hold(0.0, kp=1.0))
    dev.answer(skip)
    if extra is not None:
        extra()
    rob.read()


def test_can_reply_twice_in_one_cycle_is_latched():
    cfg, dev, rob = hand_rig()
    try:
        for _ in range(5):
            cycle(rob, dev)
        assert not rob.has_error, rob.fault_reasons
        cycle(rob, dev, extra=lambda: dev.reply(J, q=0.3))
        assert rob.has_error
        assert any("two devices answer as motor id 2" in r for r in rob.fault_reasons), rob.fault_reasons
    finally:
        close_all(rob, dev)


def test_can_reply_without_a_pending_request_is_latched():
    cfg, dev, rob = hand_rig()
    try:
        for _ in range(5):
            cycle(rob, dev)
        dev.reply(J)  # between cycles: J already answered its command
        cycle(rob, dev)
        cycle(rob, dev)
        assert rob.has_error and any("a reply without a pending request" in r for r in rob.fault_reasons)
    finally:
        close_all(rob, dev)


def test_can_late_reply_of_the_previous_cycle_is_not_a_fault():
    cfg, dev, rob = hand_rig()
    try:
        for _ in range(5):
            cycle(rob, dev)
        for _ in range(3):  # J answers after the deadline, three cycles running
            cycle(rob, dev, skip=(J,))
            dev.reply(J)  # late: drained when the next cycle starts
        cycle(rob, dev)
        s = rob.stats()
        assert s["late"] == 3 and s["duplicate"] == 0, s
        assert not rob.has_error, rob.fault_reasons
    finally:
        close_all(rob, dev)


# --------------------------------------------------------------------------- CAN, device watchdog
def test_can_drive_catching_up_on_two_late_replies_is_not_a_second_device():
    """A drive that stalls for two cycles and then answers both commands at once, before the host's
    next cycle starts, is late, not a second device: replies already waiting are taken before a
    cycle clamps the pending requests (read after the clamp, the older one counted as a second
    device's: Pegasus over can-udp in a slow hour). A reply beyond that is still a duplicate. On
    the wall clock (a slow reply is the next read's); in lock-step the waiting replies were always
    taken first."""
    cfg, dev, rob = hand_rig(stepped_clock=False)
    try:
        for _ in range(5):
            cycle(rob, dev)
        cycle(rob, dev, skip=(J,))  # J stalls: no reply to two commands
        cycle(rob, dev, skip=(J,))
        dev.reply(J)  # it catches up: both answers come before the next cycle
        dev.reply(J)
        for _ in range(3):
            cycle(rob, dev)
        s = rob.stats()
        assert s["duplicate"] == 0 and not rob.has_error, (s["duplicate"], rob.fault_reasons)
        dev.reply(J)
        dev.reply(J)  # two answers to one command between cycles: a second device
        cycle(rob, dev)
        cycle(rob, dev)
        assert rob.has_error and any("two devices answer as motor id 2" in r for r in rob.fault_reasons)
    finally:
        close_all(rob, dev)


def test_can_drive_watchdog_lock_stepped_counts_physics_steps():
    cfg, phys, emu, rob = can_rig(cmd_timeout_s=0.05)
    try:
        run(rob, 50)
        phys.dq[:] = 1.0
        for k in range(60):  # the host stops; the device runs on (lock-step: each step is 1 ms)
            dq = emu.frame.joints.dq.copy()
            emu.step()
            if k < 49:
                assert not emu.tripped.any(), k
        assert emu.tripped.all() and emu.watchdog_trips == 12
        assert np.allclose(emu.tau_motor, -cfg.damping_kd * dq, rtol=1e-6, atol=1e-9)
        run(rob, 3)  # the host comes back: the motors report it, the host latches
        assert rob.has_error and any("command watchdog expired" in r and f"error {ERR_WATCHDOG}" in r
                                     for r in rob.fault_reasons), rob.fault_reasons
        assert rob.stats()["watchdog_trips"] == 12
        assert emu.tripped.all()  # still braking: only enter-motor-mode re-arms a motor
        rob.enable()
        assert not emu.tripped.any()
    finally:
        close_all(rob, emu)


def test_can_drive_watchdog_free_running_counts_wall_time():
    cfg = can_config("pegasus", interface="virtual", channels=channels("fr"), reply_timeout_s=0.02)
    phys = IntegratorPhysics(inertia=0.05)
    emu = Emulator(cfg, phys, load_robot("pegasus").motor, cmd_timeout_s=0.05, free_run=True)
    stop = threading.Event()
    th = threading.Thread(target=emu.run_forever, args=(stop,), daemon=True)
    th.start()
    rob = None
    try:
        rob = CanRobot(cfg, limits(), start_timeout_s=5.0)
        rob.enable()
        run(rob, 100)
        assert not emu.tripped.any()
        t0 = time.monotonic()
        while not emu.tripped.all() and time.monotonic() - t0 < 1.0:
            time.sleep(0.001)
        dt = time.monotonic() - t0
        assert emu.tripped.all(), "the motors did not go to damping"
        assert 0.045 < dt < 0.05 + 0.06, dt  # within its timeout (plus a loaded machine's slack)
        assert emu.free_steps > 0
        run(rob, 3)
        assert rob.has_error and any("command watchdog expired" in r for r in rob.fault_reasons)
    finally:
        stop.set()
        th.join(2)
        close_all(rob, emu)


# --------------------------------------------------------------------------- CAN over udp_multicast
def _udp_channels():
    base = 49000 + (os.getpid() * 8 + time.monotonic_ns() // 1_000_000) % 8000
    return [f"239.74.163.2@{base + i}" for i in range(4)]


@pytest.fixture
def udp_rig():
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    from footfall.sim_backends.can_emulator import spawn_emulator
    made = []

    def make(**robot_kw):
        chans = _udp_channels()
        proc, stop = spawn_emulator("pegasus", chans, "udp_multicast",
                                    physics_factory=lambda: IntegratorPhysics(inertia=0.05), free_run=False,
                                    gather_timeout_s=0.005)  # a partial set (a lost command) waits 5 ms
        cfg = can_config("pegasus", interface="udp_multicast", channels=chans, reply_timeout_s=0.02)
        made.append((proc, stop, None))
        enable = robot_kw.pop("enable", True)
        rob = CanRobot(cfg, limits(), start_timeout_s=20.0, **robot_kw)
        made[-1] = (proc, stop, rob)
        if enable:
            rob.enable()
        return cfg, rob
    yield make
    for proc, stop, rob in made:
        if rob is not None:
            rob.close()
        stop.set()
        proc.join(2)
        if proc.is_alive():
            proc.kill()


@pytest.mark.parametrize("kind, text", [("forged-reply", "two devices answer as motor id 2"),
                                        ("second-commander", "second commander on bus")])
def test_can_udp_forged_reply_and_second_commander_are_latched(udp_rig, kind, text):
    cfg, rob = udp_rig(frame_loss_pct=5.0)  # start-up through lost frames too
    run(rob, 200)
    assert not rob.has_error, rob.fault_reasons
    assert rob.stats()["duplicate"] == 0 and rob.stats()["foreign"] == 0
    onset = rob.n_cycles
    assert rob.wire_fault(kind, True, joint=J)
    k = run(rob, 10, until=lambda: rob.has_error)
    assert rob.has_error and k <= 10, rob.fault_reasons
    assert any(text in r for r in rob.fault_reasons), rob.fault_reasons
    run(rob, 2)
    assert damped_within(rob, onset)


def test_can_udp_datagram_from_another_host_is_latched(udp_rig):
    import struct

    from can.interfaces.udp_multicast.utils import pack_message
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.1", 9))  # sends nothing: finds the outward address
        lan = s.getsockname()[0]
    except OSError:
        lan = None
    finally:
        s.close()
    if lan is None or lan.startswith("127."):
        pytest.skip("no outward IPv4 address to send from")
    cfg, rob = udp_rig()
    run(rob, 50)
    assert not rob.has_error, rob.fault_reasons
    group, port = cfg.channels[2].split("@")
    forged = pack_message(can.Message(arbitration_id=0x002, data=bytes(8), is_extended_id=False))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((lan, 0))  # a datagram with a source on the LAN, as another host's
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
        s.sendto(forged, (group, int(port)))
    finally:
        s.close()
    run(rob, 5, until=lambda: rob.has_error)
    assert rob.has_error and any("frames from a foreign source on bus" in r for r in rob.fault_reasons), \
        rob.fault_reasons
    assert rob.stats()["foreign_sources"] == 1


# --------------------------------------------------------------------------- EtherCAT
from footfall.hal.ethercat import cia402  # noqa: E402
from footfall.hal.ethercat.esc import AlState  # noqa: E402
from footfall.hal.ethercat.robot import EthercatRobot  # noqa: E402
from footfall.sim_backends.ethercat_emulator import EmulatedSegment, EmulatorServer  # noqa: E402
from footfall.sim_backends.ethercat_emulator import IntegratorPhysics as EcPhysics  # noqa: E402

NJ = 12


@pytest.fixture(scope="module")
def hyq_cfg():
    return load_robot("hyq")


@pytest.fixture
def ec_rig(hyq_cfg):
    made = []

    def make(free_run=False, seg_kw=None, **robot_kw):
        phys = EcPhysics(hyq_cfg)
        seg = EmulatedSegment.for_robot(hyq_cfg, phys, **(seg_kw or {}))
        srv = EmulatorServer(seg, "127.0.0.1", 0, free_run=free_run).start()
        made.append([srv, None])
        big = np.full(NJ, 3.0)
        robot_kw.setdefault("limits", JointLimits(-big, big, np.full(NJ, 150.0), np.full(NJ, 30.0)))
        robot_kw.setdefault("timeout_s", 0.01)
        enable = robot_kw.pop("enable", True)  # False: the segment to OP only (configure)
        r = EthercatRobot(hyq_cfg, "127.0.0.1", srv.port, **robot_kw)
        made[-1][1] = r
        r.enable() if enable else r.configure()
        return phys, seg, srv, r
    yield make
    for srv, r in made:
        if r is not None:
            r.close()
        srv.stop()


def ec_hold(q=0.2):
    return JointCommand(q_des=np.full(NJ, q), kp=np.full(NJ, 30.0), kd=np.full(NJ, 3.0))


def ec_run(r, n, cmd=None, until=None):
    cmd = cmd or ec_hold()
    for k in range(n):
        r.write(cmd.copy())
        r.read()
        if until is not None and until():
            return k + 1
    return n


@pytest.mark.parametrize("kind, text", [
    ("forged-reply", "a second sender answers for the segment"),
    ("second-commander", "a second EtherCAT master sends to the segment"),
    ("motor-silent", "slave 4 'rf_hfe_joint' (station 0x1005) does not answer"),
])
def test_ethercat_wire_faults_are_latched_within_10_cycles(ec_rig, kind, text):
    phys, seg, srv, r = ec_rig()
    ec_run(r, 100)
    assert not r.has_error, r.fault_reasons
    onset = r.n_cycles
    assert r.wire_fault(kind, True, joint=J)
    k = ec_run(r, 10, until=lambda: r.has_error)
    assert r.has_error and k <= 10, r.fault_reasons
    assert any(text in x for x in r.fault_reasons), r.fault_reasons
    ec_run(r, 2)
    assert damped_within(r, onset)
    if kind == "second-commander":
        assert seg.foreign_frames >= 1 and r.stats()["segment_foreign_frames"] >= 1
        # not executed: the drive never saw the second master's torque
        assert abs(seg.drives[J].torque_cmd) < 5.0
    if kind == "forged-reply":
        assert r.stats()["foreign_frames"] >= 1
        assert abs(r.q[J] - phys.q[J]) < 0.01  # the forged position was never taken
    assert r.wire_fault(kind, False, joint=J)


def test_ethercat_forged_lrw_frames_from_a_second_socket_are_not_answered_and_latch(ec_rig):
    phys, seg, srv, r = ec_rig()
    ec_run(r, 50)
    m = r.master
    forged = bytearray(m.frame.buf[:m.frame.size])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    try:
        for k in range(500):
            for o in m.frame.idx_offset:
                forged[o] = (k + 7) & 0xFF
            s.sendto(forged, ("127.0.0.1", srv.port))
            if k % 20 == 19:
                time.sleep(0.001)  # paced: the segment's socket buffer would drop some
        with pytest.raises(socket.timeout):
            s.recvfrom(2048)  # nothing answered
        ec_run(r, 3)
        assert seg.foreign_frames >= 400  # all of them, less what a loaded machine's buffer dropped
        assert r.has_error and any("a second EtherCAT master sends to the segment" in x and
                                   f"udp://127.0.0.1:{s.getsockname()[1]}" in x for x in r.fault_reasons), \
            r.fault_reasons
    finally:
        s.close()


def test_ethercat_frame_loss_5pct_both_ways_from_bring_up_is_survived(ec_rig):
    phys, seg, srv, r = ec_rig(frame_loss_pct=5.0, fault_seed=5, timeout_s=0.005)
    assert r.enabled and all(sl.al_state == AlState.OP for sl in seg.slaves)
    assert all(s == cia402.State.OPERATION_ENABLED for s in r.drive_states())
    ec_run(r, 2000, cmd=ec_hold(0.3))
    st = r.stats()
    assert not r.has_error, r.fault_reasons
    assert st["lost_tx"] > 60 and st["lost_rx"] > 60, st
    assert st["lost_cycles"] <= 5 and st["unexpected_frames"] == 0, st
    assert seg.repeats > 30  # lost replies resent without a second physics step
    assert seg.steps - st["cycles"] < 200  # about one step per cycle
    assert np.allclose(r.q, 0.3, atol=0.02)


def test_ethercat_enable_is_a_separate_step(ec_rig):
    phys, seg, srv, r = ec_rig(enable=False)
    assert not r.enabled and all(sl.al_state == AlState.OP for sl in seg.slaves)
    assert not any(s == cia402.State.OPERATION_ENABLED for s in r.drive_states())
    ec_run(r, 20, cmd=ec_hold(1.0))  # the cycle runs, the drives stay disabled, nothing moves
    assert not r.has_error and r.writes_before_enable == 20 and np.allclose(phys.q, 0.0)
    r.enable()
    assert r.enabled and all(s == cia402.State.OPERATION_ENABLED for s in r.drive_states())
    ec_run(r, 300)
    assert not r.has_error and np.allclose(r.q, 0.2, atol=0.05)


def test_ethercat_sm_watchdog_lock_stepped_counts_the_segments_clock(ec_rig):
    phys, seg, srv, r = ec_rig()
    ec_run(r, 50)
    phys.dq[:] = 1.0
    for k in range(101):  # the master is silent; the segment's clock runs on (1 ms a step)
        seg.free_step()
        if k < 99:
            assert all(sl.al_state == AlState.OP for sl in seg.slaves), k
    assert seg.watchdog_trips == NJ
    d = seg.drives[J]
    assert d.al_state == AlState.SAFE_OP and d.al_code == 0x001B
    assert d.sm402.state in (cia402.State.FAULT_REACTION_ACTIVE, cia402.State.FAULT)
    dq = phys.dq.copy()
    seg.free_step()
    assert np.allclose(phys.tau, -d.brake_kd * dq, atol=1e-9)  # braking: damping on the drive
    ec_run(r, 2)  # the master comes back
    assert r.has_error
    assert any("drive RF_HFE: sync-manager watchdog expired" in x for x in r.fault_reasons), r.fault_reasons
    assert r.stats()["watchdog_trips"] == NJ
    r.clear_faults()  # back to OP, drives reset and enabled again
    ec_run(r, 20)
    assert not r.has_error and all(sl.al_state == AlState.OP for sl in seg.slaves)


def test_ethercat_sm_watchdog_free_running_counts_wall_time(ec_rig):
    phys, seg, srv, r = ec_rig(free_run=True)
    ec_run(r, 50)
    assert seg.watchdog_trips == 0
    t0 = time.monotonic()
    while seg.watchdog_trips < NJ and time.monotonic() - t0 < 1.0:
        time.sleep(0.001)
    dt = time.monotonic() - t0
    assert seg.watchdog_trips == NJ and srv.free_steps >= 95
    assert dt < 0.1 + 0.08, dt  # its timeout, plus a loaded machine's slack
    assert all(d.sm402.state in (cia402.State.FAULT_REACTION_ACTIVE, cia402.State.FAULT) for d in seg.drives)
    ec_run(r, 2)
    assert r.has_error and any("sync-manager watchdog expired" in x for x in r.fault_reasons)


class LoopTransport:
    """The segment in this very thread: send executes the frame, the answer waits in a queue."""

    url = "loop://segment"

    def __init__(self, seg):
        self.seg, self.q = seg, []

    def send(self, data):
        b = bytearray(data)
        n = self.seg.process(b, len(b), ("127.0.0.1", 1))
        if n:
            self.q.append(bytes(b[:n]))

    def recv_into(self, buf, timeout):
        if not self.q:
            return 0
        f = self.q.pop(0)
        buf[:len(f)] = f
        return len(f)

    def drain(self):
        self.q.clear()

    def close(self):
        pass


def test_ethercat_returning_frame_that_answers_no_frame_of_the_master_is_latched(hyq_cfg):
    seg = EmulatedSegment.for_robot(hyq_cfg, EcPhysics(hyq_cfg))
    tr = LoopTransport(seg)
    big = np.full(NJ, 3.0)
    r = EthercatRobot(hyq_cfg, transport=tr, limits=JointLimits(-big, big, np.full(NJ, 150.0), big))
    r.enable()
    try:
        ec_run(r, 20)
        assert not r.has_error
        m = r.master
        reply = bytearray(m._scratch[:m.frame.size])  # the last answer, once more
        tr.q.append(bytes(reply))
        ec_run(r, 2)
        assert r.has_error and any("answers no frame of this master" in x for x in r.fault_reasons), \
            r.fault_reasons
    finally:
        r.close()


def test_ethercat_late_answer_of_a_resent_frame_is_not_a_fault(hyq_cfg):
    seg = EmulatedSegment.for_robot(hyq_cfg, EcPhysics(hyq_cfg))
    tr = LoopTransport(seg)
    big = np.full(NJ, 3.0)
    r = EthercatRobot(hyq_cfg, transport=tr, limits=JointLimits(-big, big, np.full(NJ, 150.0), big),
                      timeout_s=0.001)
    r.enable()
    try:
        ec_run(r, 20)
        held = []
        send = tr.send

        def slow_once(data):  # the first answer of this cycle is late: it comes after the resend's
            send(data)
            if not held:
                held.append(tr.q.pop())
        tr.send = slow_once
        ec_run(r, 1)
        tr.send = send
        tr.q.insert(0, held[0])  # ... and arrives during the next cycle
        ec_run(r, 5)
        assert not r.has_error, r.fault_reasons
        assert r.master.late_frames == 1 and r.master.retries_sent == 1
    finally:
        r.close()


def test_start_up_through_20pct_frame_loss(ec_rig):
    """Bring-up and enable retry what is lost: a fifth of all frames, both ways, at start."""
    cfg, phys, emu, rob = can_rig(robot_kw={"frame_loss_pct": 20.0, "fault_seed": 3})
    try:
        assert rob.enabled and emu.enabled.all()
        assert rob.enable_rounds > 1  # some enter frames (or their answers) were lost, and resent
        assert rob.wire_fault("frame-loss", False)
        run(rob, 50)
        assert not rob.has_error, rob.fault_reasons
    finally:
        close_all(rob, emu)
    phys, seg, srv, r = ec_rig(frame_loss_pct=20.0, fault_seed=3, timeout_s=0.002)
    st = r.stats()
    assert st["lost_tx"] + st["lost_rx"] >= 5, st
    assert r.enabled and all(s == cia402.State.OPERATION_ENABLED for s in r.drive_states())
    assert r.wire_fault("frame-loss", False)
    ec_run(r, 50)
    assert not r.has_error, r.fault_reasons
