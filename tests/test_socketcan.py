"""Protocol correctness over real SocketCAN: python-can ``socketcan`` on vcan0..vcan3.

Every test here needs AF_CAN and the four vcan interfaces and skips with the reason elsewhere;
``tools/vcan_vm.sh`` runs them on real vcan (natively, or in a throwaway qemu VM where this
kernel has no AF_CAN). Under the VM's software emulation the machine is slow, so these check
the protocol (frames, ids, counters, the 12-motor cycle, messages), not timing.
"""
import socket
import time

import numpy as np
import pytest

from footfall.hal.can import mit, nodes
from footfall.hal.can.config import can_config
from footfall.hal.interface import HalError
from footfall.hal.types import JointCommand

CHANNELS = ["vcan0", "vcan1", "vcan2", "vcan3"]


def _socketcan_reason():
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as e:
        return (f"no AF_CAN: socket(AF_CAN, SOCK_RAW, CAN_RAW) failed ({e}); "
                f"run tools/vcan_vm.sh for real SocketCAN in a VM")
    try:
        for ch in CHANNELS:
            try:
                s.bind((ch,))
            except OSError as e:
                return f"{ch} does not exist ({e}): ip link add dev {ch} type vcan; ip link set {ch} up"
    finally:
        s.close()
    return None


@pytest.fixture(scope="module", autouse=True)
def vcan():
    reason = _socketcan_reason()
    if reason is not None:
        pytest.skip(reason)


pytestmark = pytest.mark.socketcan


def _raw_bus(channel, **kw):
    import can
    return can.Bus(interface="socketcan", channel=channel, **kw)


def _recv(bus, timeout=2.0):
    msg = bus.recv(timeout)
    assert msg is not None, f"nothing received on {bus.channel_info} within {timeout} s"
    return msg


def _spawn(robot):
    from footfall.sim_backends.can_emulator import IntegratorPhysics, spawn_emulator
    return spawn_emulator(robot, CHANNELS, "socketcan", physics_factory=lambda: IntegratorPhysics(inertia=0.05),
                          free_run=False, gather_timeout_s=0.05, start_timeout_s=240.0)  # TCG compiles slowly


def _stop(proc, stop):
    stop.set()
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join(2)


# ------------------------------------------------------------------------------ raw frames
def test_frames_cross_vcan_unchanged_and_kernel_filters_apply():
    import can

    tx, rx = _raw_bus("vcan0"), _raw_bus("vcan0")
    other = _raw_bus("vcan1")
    try:
        frames = [
            can.Message(arbitration_id=0x001, data=bytes(range(8)), is_extended_id=False),
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x110, data=b"\x12\x34\x56\x78", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE0F, data=b"\xff" * 8, is_extended_id=True),
            can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=6, is_extended_id=False),
        ]
        t0 = time.perf_counter()
        for m in frames:
            tx.send(m)
        for m in frames:
            got = _recv(rx)
            assert got.arbitration_id == m.arbitration_id
            assert got.is_extended_id == m.is_extended_id
            assert got.is_remote_frame == m.is_remote_frame
            assert got.dlc == m.dlc
            if not m.is_remote_frame:
                assert bytes(got.data) == bytes(m.data)
            assert got.channel == "vcan0"
        rtt = (time.perf_counter() - t0) / len(frames)
        assert rx.recv(0.05) is None, "a frame arrived twice"
        assert tx.recv(0.05) is None, "the sender must not see its own frames (receive_own_messages off)"
        assert other.recv(0.05) is None, "a frame crossed from vcan0 to vcan1"
        # kernel-side id filter: only the master (reply) id gets through
        rx.set_filters([{"can_id": 0x000, "can_mask": 0x7FF, "extended": False}])
        tx.send(can.Message(arbitration_id=0x002, data=b"\x01", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x000, data=b"\x02\x03", is_extended_id=False))
        got = _recv(rx)
        assert got.arbitration_id == 0x000 and bytes(got.data) == b"\x02\x03"
        assert rx.recv(0.05) is None
        print(f"vcan0 send+recv per frame: {rtt * 1e3:.3f} ms")
    finally:
        for b in (tx, rx, other):
            b.shutdown()


# ------------------------------------------------------------------------------ the cycle
@pytest.mark.parametrize("robot", ["pegasus", "hyq"])
def test_twelve_motor_cycle_over_four_vcan_buses_reaches_the_commanded_position(robot, tmp_path):
    """BusManager (this process) against the device emulator (its own process, integrator physics)."""
    from footfall.hal.can.bus import BusManager

    proc, stop = _spawn(robot)
    cfg = can_config(robot, interface="socketcan", channels=CHANNELS, reply_timeout_s=0.5)
    log = tmp_path / "traffic.log"
    bm = None
    try:
        bm = BusManager(cfg, log_path=log)
        deadline = time.monotonic() + 30.0
        while True:  # the emulator process may still be opening its sockets
            bm.send_special("enter")
            if bm.gather(timeout_s=0.5) or time.monotonic() > deadline:
                break
        assert bm.got.all(), f"motors did not answer enter-motor-mode: {np.flatnonzero(~bm.got)}"
        bm.reset_stats()
        # distinct targets per joint: a mix-up of buses or motor ids shows as a wrong joint position
        target = np.linspace(-0.3, 0.3, 12)
        cmd = JointCommand(q_des=target, kp=np.full(12, 100.0), kd=np.full(12, 4.5))
        n = 200  # 0.2 s of device time: settled (omega_n 45 rad/s, critically damped); ~0.1 s a cycle under TCG
        complete = 0
        for _ in range(n):
            bm.send_commands(cmd)
            complete += bm.gather()
        assert np.allclose(bm.q, target, atol=0.01), np.round(bm.q - target, 4)
        assert np.all(np.abs(bm.dq) < 0.1)
        s = bm.stats()
        assert s["cycles"] == n
        assert s["missing"] <= n * 12 // 100, s  # a slow (emulated) machine may miss a deadline now and then
        assert complete >= 0.95 * n
        assert s["malformed"] == s["unknown"] == s["foreign"] == s["duplicate"] == 0, s
        for b in s["per_bus"]:
            assert b["tx"] == 3 * n  # three motors per bus
            # replies (3) + the bus's load cell (1) + on bus 0 the IMU node (1) per cycle
            assert b["rx"] + b["missing"] >= (3 + 1 + (b["bus"] == 0)) * n - 3
            assert 0.5 < b["load_nominal"] < 1.0  # at 1 kHz, 1 Mbit/s
        assert bm.imu_seen >= n - 3
        assert np.allclose(bm.load, 80.0, atol=0.5)  # IntegratorPhysics' load cells
        assert np.all(bm.error == 0)
        bm.send_special("exit")
        bm.gather(timeout_s=0.5)
    finally:
        if bm is not None:
            bm.close()
        _stop(proc, stop)
    lines = log.read_text().splitlines()
    assert any(" vcan0 001#" in ln for ln in lines) and any(" vcan3 000#03" in ln for ln in lines)


# ------------------------------------------------------------------------------ bad frames
def test_bad_frames_second_commander_and_late_replies_are_counted_over_vcan():
    """No emulator: a raw socket on vcan1 plays the devices and a second commander."""
    import can

    from footfall.hal.can.bus import BusManager

    cfg = can_config("pegasus", interface="socketcan", channels=CHANNELS, reply_timeout_s=0.3)
    bm = BusManager(cfg)
    dev = _raw_bus("vcan1")
    try:
        ranges = mit.Ranges(cfg.models())
        ids = np.asarray(cfg.motor_id)
        p = np.full(12, 0.25)
        raw = ranges.pack_replies(ids, p, np.zeros(12), np.full(12, 1.5), np.full(12, 30.0), np.zeros(12, dtype=int))
        j = 4  # HFE of the second leg: bus 1, motor id 2
        assert cfg.bus_of_joint[j] == 1 and ids[j] == 2
        reply = raw[8 * j:8 * j + 8]
        bm.send_commands(JointCommand(q_des=np.zeros(12), kp=np.full(12, 10.0), kd=np.full(12, 1.0)))
        seen = [_recv(dev) for _ in range(3)]  # the host's three commands on bus 1
        assert sorted(m.arbitration_id for m in seen) == [1, 2, 3] and all(m.dlc == 8 for m in seen)

        def send(aid, data=b"", **kw):
            dev.send(can.Message(arbitration_id=aid, data=data, is_extended_id=kw.pop("ext", False), **kw))

        send(0x000, reply)                # the one good reply
        send(0x000, reply)                # ... again: a reply without a request (duplicate)
        send(0x000, reply[:5])            # wrong length: malformed
        send(0x000, bytes([9]) + reply[1:])  # a motor id nobody has on this bus: unknown
        send(0x555, b"\x00" * 8)          # an id nobody configured: unknown
        send(0x0ABCDEF, b"\x00" * 8, ext=True)  # extended id: unknown
        send(0x000, is_remote_frame=True, dlc=8)  # remote frame: malformed
        send(0x002, b"\x7f\xff\x7f\xf0\x00\x00\x07\xff")  # a command to motor 2: a second commander
        assert not bm.gather()
        b1 = bm.stats()["per_bus"][1]
        assert (b1["duplicate"], b1["malformed"], b1["unknown"], b1["foreign"]) == (1, 2, 3, 1), b1
        assert bm.stats()["missing"] == 11
        assert bm.got[j] and bm.got.sum() == 1
        # motor 2 answered twice: neither value is trusted (CanRobot latches "two devices answer as
        # motor id 2"); decoding itself is checked by the cycle test above
        assert bm.q[j] == 0.0 and bm.tau[j] == 0.0 and bm.temperature[j] == 25.0
        # a reply after the deadline (from a motor that had not answered) is late, found when the
        # next cycle begins; one more from motor 2, which had answered twice already, is a fault
        send(0x000, raw[8 * 3:8 * 3 + 8])  # joint 3: bus 1, motor id 1
        send(0x000, reply)
        time.sleep(0.05)
        bm.send_commands(JointCommand())
        b1 = bm.stats()["per_bus"][1]
        assert b1["late"] == 1 and b1["duplicate"] == 2, b1
    finally:
        dev.shutdown()
        bm.close()


def test_sensor_nodes_decode_over_vcan():
    import can

    from footfall.hal.can.bus import BusManager

    cfg = can_config("pegasus", interface="socketcan", channels=CHANNELS, reply_timeout_s=0.2)
    bm = BusManager(cfg)
    devs = [_raw_bus(ch) for ch in CHANNELS]
    try:
        bm.send_commands(JointCommand())
        for leg in range(4):
            devs[leg].send(can.Message(arbitration_id=cfg.loadcell_id(leg), is_extended_id=False,
                                       data=nodes.pack_force(100.0 + 10 * leg, 7)))
        ids = cfg.imu_ids()
        devs[0].send(can.Message(arbitration_id=ids["gyro"], is_extended_id=False,
                                 data=nodes.pack_gyro(np.array([0.1, -0.2, 0.3]), 7)))
        devs[0].send(can.Message(arbitration_id=ids["quat"], is_extended_id=False,
                                 data=nodes.pack_quat(np.array([0.0, 0.0, 0.38268343, 0.92387953]))))
        bm.gather()
        assert np.allclose(bm.load, [100.0, 110.0, 120.0, 130.0], atol=0.5), bm.load
        assert np.allclose(bm.imu_gyro, [0.1, -0.2, 0.3], atol=1e-3)
        assert np.allclose(bm.imu_quat, [0.0, 0.0, 0.38268343, 0.92387953], atol=1e-3)
        assert bm.imu_seen == 2
        assert bm.stats()["unknown"] == bm.stats()["malformed"] == 0
    finally:
        for d in devs:
            d.shutdown()
        bm.close()


# ------------------------------------------------------------------------------ messages
def test_a_missing_vcan_interface_says_how_to_create_it():
    from footfall.hal.can.bus import BusManager

    cfg = can_config("pegasus", interface="socketcan", channels=["vcan0", "vcan1", "vcan2", "ffnone9"])
    with pytest.raises(HalError) as e:
        BusManager(cfg)
    msg = str(e.value)
    assert "'ffnone9' not found" in msg and "ip link add dev ffnone9 type vcan" in msg, msg
    # the three buses that did open were closed again: vcan0 is free to use
    b = _raw_bus("vcan0")
    b.shutdown()


def test_bench_can_times_socketcan_against_virtual_in_one_run(capsys):
    """`footfall bench can`'s socketcan row on real vcan, with virtual in the same run: both
    cycles complete with every reply (the figures and their ratio are printed, not asserted)."""
    from footfall.bench.can import run_bench

    res = run_bench(cycles=300, interfaces=("virtual", "socketcan"), verbose=True, parts=False)
    for itf in ("virtual", "socketcan"):
        assert "error" not in res[itf], res[itf]
        assert res[itf]["missing"] == 0
    out = capsys.readouterr().out
    assert "socketcan / virtual (same run)" in out
    with capsys.disabled():
        print("\n" + out)
