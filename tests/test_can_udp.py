"""The same robot over python-can's ``udp_multicast`` bus, the emulator in its own process."""
import os
import time

import numpy as np
import pytest

pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")

from footfall.hal.can.config import can_config  # noqa: E402
from footfall.hal.can.robot import CanRobot  # noqa: E402
from footfall.hal.interface import JointLimits  # noqa: E402
from footfall.hal.types import JointCommand  # noqa: E402
from footfall.sim_backends.can_emulator import IntegratorPhysics, spawn_emulator  # noqa: E402


def _channels():
    # own ports per run: other test runs on this host must not share our "buses"
    base = 47000 + (os.getpid() * 8 + time.monotonic_ns() // 1_000_000) % 8000
    return [f"239.74.163.2@{base + i}" for i in range(4)]


def test_udp_multicast_round_trip_and_emulator_killed():
    channels = _channels()
    proc, stop = spawn_emulator("pegasus", channels, "udp_multicast",
                                physics_factory=lambda: IntegratorPhysics(inertia=0.05), free_run=False)
    cfg = can_config("pegasus", interface="udp_multicast", channels=channels, reply_timeout_s=0.02)
    lim = JointLimits(q_min=np.full(12, -3.0), q_max=np.full(12, 3.0), tau_max=np.full(12, 60.0),
                      dq_max=np.full(12, 20.0))
    rob = None
    try:
        rob = CanRobot(cfg, lim, start_timeout_s=20.0)
        rob.enable()
        cmd = JointCommand(q_des=np.full(12, 0.3), kp=np.full(12, 60.0), kd=np.full(12, 2.0))
        for _ in range(300):
            rob.write(cmd.copy())
            f = rob.read()
        assert np.allclose(f.joints.q, 0.3, atol=0.01)
        s = rob.stats()
        assert not rob.has_error, rob.fault_reasons
        assert s["foreign"] == 0  # our own frames, looped back by multicast, are not a second commander
        assert s["missing"] <= 30  # a loaded machine may miss a deadline now and then
        # our own frames never reach the host's reader: dropped in the kernel (or counted as echoes)
        assert all(bs.bus.kernel_echo_filter for bs in rob.bus.buses) or sum(b["echoes"] for b in s["per_bus"]) > 0
        proc.kill()  # the device side dies mid-run
        proc.join(5)
        last = int(rob.last_reply_cycle.max())
        for _ in range(15):
            rob.write(cmd.copy())
            rob.read()
        assert rob.has_error and any("no reply" in r for r in rob.fault_reasons)
        assert rob.damping_since_cycle - last <= 10
    finally:
        if rob is not None:
            rob.close()
        stop.set()
        proc.join(2)
        if proc.is_alive():
            proc.kill()


def test_lean_udp_bus_drops_its_own_frames_and_talks_to_python_cans_bus():
    import socket

    import can
    from can.interfaces.udp_multicast import UdpMulticastBus

    from footfall.hal.can.udp import LeanUdpMulticastBus
    group, port = "239.74.163.2", int(_channels()[0].split("@")[1])
    lean = LeanUdpMulticastBus(channel=group, port=port)
    stock = UdpMulticastBus(channel=group, port=port, fd=False)  # on loopback: see conftest.py
    assert stock._multicast._socket.getsockname()[0] == group
    try:
        lean.send(can.Message(arbitration_id=0x101, data=bytes([1, 2, 3]), is_extended_id=False))
        got = stock.recv(2.0)  # the stock bus decodes the lean one's frame
        assert got.arbitration_id == 0x101 and bytes(got.data) == bytes([1, 2, 3])
        assert lean.recv(0.05) is None  # its own frame came back and was dropped
        assert lean.kernel_echo_filter or lean.own_dropped == 1
        stock.send(can.Message(arbitration_id=0x000, data=bytes([7, 8]), is_extended_id=False))
        m = lean.recv(2.0)
        assert m.arbitration_id == 0x000 and bytes(m.data) == bytes([7, 8])
        # a datagram that is not a packed frame (another program on the group) is skipped, counted
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        s.sendto(b"\xc1not msgpack", (group, port))
        s.close()
        stock.send(can.Message(arbitration_id=0x002, data=bytes([9]), is_extended_id=False))
        m = lean.recv(2.0)
        assert m.arbitration_id == 0x002
        assert lean.bad_datagrams == 1
    finally:
        lean.shutdown()
        stock.shutdown()


def test_lean_udp_bus_drops_each_echo_of_a_frame_sent_twice():
    import can

    from footfall.hal.can.udp import LeanUdpMulticastBus
    group, port = "239.74.163.2", int(_channels()[1].split("@")[1])
    a = LeanUdpMulticastBus(channel=group, port=port)
    b = LeanUdpMulticastBus(channel=group, port=port)
    try:
        m = can.Message(arbitration_id=0x005, data=bytes([4, 4]), is_extended_id=False)
        a.send(m)
        a.send(m)  # identical datagram twice before either echo came back
        assert a.recv(0.05) is None and (a.kernel_echo_filter or a.own_dropped == 2)
        got = [b.recv(2.0), b.recv(2.0)]
        assert all(g is not None and bytes(g.data) == bytes([4, 4]) for g in got)
    finally:
        a.shutdown()
        b.shutdown()


def test_lean_udp_bus_without_the_kernel_filter_drops_its_echoes_itself(monkeypatch):
    import can

    from footfall.hal.can import udp
    monkeypatch.setattr(udp, "_attach", lambda sock, code: False)  # a kernel without socket filters
    group, port = "239.74.163.2", int(_channels()[1].split("@")[1])
    a, b = udp.LeanUdpMulticastBus(channel=group, port=port), udp.LeanUdpMulticastBus(channel=group, port=port)
    try:
        assert not a.kernel_echo_filter
        m = can.Message(arbitration_id=0x006, data=bytes([5]), is_extended_id=False)
        a.send(m)
        a.send(m)
        assert a.recv(0.05) is None and a.own_dropped == 2
        assert b.recv(2.0).arbitration_id == 0x006 and b.recv(2.0).arbitration_id == 0x006
    finally:
        a.shutdown()
        b.shutdown()


def test_lean_udp_bus_kernel_filter_drops_only_its_own_source():
    import socket

    import can
    from can.interfaces.udp_multicast.utils import pack_message

    from footfall.hal.can.udp import LeanUdpMulticastBus
    group, port = "239.74.163.2", int(_channels()[2].split("@")[1])
    a = LeanUdpMulticastBus(channel=group, port=port)
    try:
        if not a.kernel_echo_filter:
            pytest.skip("socket filters not permitted here")
        tx = a._tx
        assert tx.getsockname()[0] == "127.0.0.1" and tx.getsockname()[1] != port
        assert tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4) == socket.inet_aton("127.0.0.1")
        for k in range(20):
            a.send(can.Message(arbitration_id=k, data=bytes([k]), is_extended_id=False))
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # another sender on the host
        other.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        other.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        other.sendto(pack_message(can.Message(arbitration_id=0x77, data=b"", is_extended_id=False)), (group, port))
        other.close()
        got = a.recv(2.0)
        assert got.arbitration_id == 0x77 and a.recv(0.05) is None and a.own_dropped == 0
    finally:
        a.shutdown()


def test_bench_udp_parts_times_each_datagram_part():
    from footfall.bench.can import bench_udp_parts
    r = bench_udp_parts(port=int(_channels()[2].split("@")[1]), reps=5)
    for k in ("sendto_s", "python_can_send_s", "lean_send_s", "recv_s", "lean_recv_decode_s"):
        assert 0 < r[k] < 0.01, k
    assert r["datagrams_per_cycle"] == {"sent": 12, "echoes": 12, "received": 17}


def _lan_address():
    """This host's address on its outward interface (connect() on UDP sends nothing)."""
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.1", 9))
        addr = s.getsockname()[0]
    except OSError:
        addr = None
    finally:
        s.close()
    return None if addr is None or addr.startswith("127.") else addr


def test_udp_buses_stay_on_loopback_and_drop_other_sources():
    import socket
    import struct

    import can
    from can.interfaces.udp_multicast.utils import pack_message

    from footfall.hal.can.buses import open_bus
    group, port = "239.74.163.2", int(_channels()[3].split("@")[1])
    cfg = can_config("pegasus", interface="udp_multicast", channels=[f"{group}@{port}"] * 4)
    buses = [open_bus(cfg, 0)]
    cfg.udp_lean = False
    buses.append(open_bus(cfg, 0))  # python-can's own bus class, on footfall's socket
    try:
        for b in buses:
            sock = b._multicast._socket
            assert sock.getsockname() == (group, port)  # the group only: no unicast reaches it
            assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4) == socket.inet_aton("127.0.0.1")
            assert struct.unpack("@I", sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 4))[0] == 0
        lan = _lan_address()
        if lan is None:
            pytest.skip("no outward IPv4 address to send from")
        forged = pack_message(can.Message(arbitration_id=0x001, data=bytes(8), is_extended_id=False))
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((lan, 0))  # a sender with the outward address, as a datagram from the LAN has
        s.sendto(forged, (lan, port))  # unicast to the host: bound to the group, nobody gets it
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        s.sendto(forged, (group, port))  # to the group, with a foreign source: dropped, counted
        s.close()
        for b in buses:
            assert b.recv(0.2) is None
        assert buses[0].foreign_sources == 1 and buses[1]._multicast.foreign_sources == 1
    finally:
        for b in buses:
            b.shutdown()


def _raw_sender():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    return s


def test_lean_udp_bus_stamps_arrival_validates_as_python_can_and_has_its_defaults():
    import inspect

    import can
    import msgpack
    from can.interfaces.udp_multicast import UdpMulticastBus
    from can.interfaces.udp_multicast.utils import pack_message

    from footfall.hal.can.udp import LeanUdpMulticastBus
    stock_fd = inspect.signature(UdpMulticastBus.__init__).parameters["fd"].default
    assert inspect.signature(LeanUdpMulticastBus.__init__).parameters["fd"].default == stock_fd
    group, port = "239.74.163.2", int(_channels()[0].split("@")[1]) + 4
    lean = LeanUdpMulticastBus(channel=group, port=port)
    s = _raw_sender()
    try:
        s.sendto(pack_message(can.Message(arbitration_id=0x11, data=b"\x01", is_extended_id=False)), (group, port))
        sent = time.time()
        time.sleep(0.5)  # read half a second after it came: stamped when it came
        m = lean.recv(1.0)
        assert m.arbitration_id == 0x11 and abs(m.timestamp - sent) < 0.05
        # frames python-can's bus refuses (its Message check): none reaches the caller
        good = pack_message(can.Message(arbitration_id=0x12, data=b"", is_extended_id=False))
        bad = [dict(msgpack.unpackb(good, raw=False), arbitration_id=0x800),  # standard id > 11 bits
               dict(msgpack.unpackb(good, raw=False), dlc=12, data=bytes(12)),  # dlc 12 without FD
               dict(msgpack.unpackb(good, raw=False), is_extended_id=True, arbitration_id=1 << 29)]
        for d in bad:
            s.sendto(msgpack.packb(d, use_bin_type=True), (group, port))
        s.sendto(good, (group, port))
        m = lean.recv(1.0)
        assert m.arbitration_id == 0x12 and lean.bad_datagrams == 3
        assert lean.recv(0.05) is None
    finally:
        s.close()
        lean.shutdown()


def test_lean_udp_bus_counts_what_the_kernel_dropped_for_a_full_buffer():
    import socket

    import can
    from can.interfaces.udp_multicast.utils import pack_message

    from footfall.hal.can.udp import LeanUdpMulticastBus
    group, port = "239.74.163.2", int(_channels()[1].split("@")[1]) + 4
    lean = LeanUdpMulticastBus(channel=group, port=port)
    if not lean._ovfl:
        lean.shutdown()
        pytest.skip("SO_RXQ_OVFL not supported here")
    lean._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a tiny buffer: it overflows
    s = _raw_sender()
    try:
        data = pack_message(can.Message(arbitration_id=0x13, data=bytes(8), is_extended_id=False))
        for _ in range(200):
            s.sendto(data, (group, port))
        got = 0
        while lean.recv(0.05) is not None:
            got += 1
        s.sendto(data, (group, port))  # the kernel tells the drops with the next datagram it queues
        assert lean.recv(1.0) is not None
        assert 0 < got < 200 and lean.rx_overflow == 200 - got
    finally:
        s.close()
        lean.shutdown()


def test_emulator_counts_every_frame_it_does_not_act_on_by_reason():
    import random

    import can

    from footfall.hal.can.buses import open_bus
    from footfall.sim_backends.can_emulator import Emulator
    ch = _channels()
    ch = [f"239.74.163.2@{int(c.split('@')[1]) + 8}" for c in ch]
    cfg = can_config("pegasus", interface="udp_multicast", channels=ch)
    from footfall.hal.can.bus import BusManager
    emu = Emulator(cfg, IntegratorPhysics(inertia=0.05))
    host = BusManager(cfg)  # the host's side of the same buses: it sent none of these
    gen = open_bus(cfg, 0)  # a cangen on the first motor's bus
    rng = random.Random(7)
    motor_ids = set(emu.cmd_map[0])
    acted = 0
    to_motors = 0
    try:
        sent = 0
        for k in range(400):
            ext = rng.random() < 0.2
            aid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
            if not ext and rng.random() < 0.2:
                aid = rng.choice(sorted(motor_ids))  # cangen -I with the motors' ids now and then
            n = rng.choice([0, 3, 8])
            rtr = rng.random() < 0.05
            m = can.Message(arbitration_id=aid, is_extended_id=ext, is_remote_frame=rtr,
                            data=None if rtr else bytes(rng.randrange(256) for _ in range(n)), dlc=n)
            if not ext and not rtr and n == 8 and aid in motor_ids:
                acted += 1  # a valid-looking MIT frame: a real motor takes it too
            if not ext and not rtr and aid in motor_ids:
                to_motors += 1  # a command frame the host did not send: foreign on the host
            gen.send(m)
            sent += 1
        def counted():
            return emu.commands + emu.specials + sum(emu.rejected.values()) + emu.stats()["rx_overflow"]

        for _ in range(100):
            emu._drain()
            time.sleep(0.01)
        host.drain()  # room for the marker below in the host's buffer too
        gen.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))  # carries the kernel's drop count
        sent += 1
        for _ in range(200):  # every frame taken, refused by reason, or lost in a full buffer (counted)
            emu._drain()
            if counted() >= sent:
                break
            time.sleep(0.01)
        assert counted() == sent
        assert emu.commands + emu.specials <= acted
        host.drain()
        st = host.stats()
        assert to_motors > 0 and 0 < st["foreign"] <= to_motors <= st["foreign"] + st["rx_overflow"]
        assert emu.rejected["extended"] > 0 and emu.rejected["unknown_id"] > 0 and emu.rejected["remote"] > 0
        assert set(emu.stats()["rejected"]) == set(Emulator.REJECT_REASONS)
    finally:
        gen.shutdown()
        host.close()
        emu.close()


def test_lean_udp_bus_without_the_kernel_filter_never_hands_back_its_own_frames_at_any_depth(monkeypatch):
    import can

    from footfall.hal.can import udp
    monkeypatch.setattr(udp, "_attach", lambda sock, code: False)
    group, port = "239.74.163.2", int(_channels()[2].split("@")[1]) + 12
    a = udp.LeanUdpMulticastBus(channel=group, port=port)
    try:
        for k in range(5000):  # more unread own sends than it remembers: the socket holds far fewer
            a.send(can.Message(arbitration_id=k & 0x7FF, data=k.to_bytes(4, "big"), is_extended_id=False))
        assert a.recv(0.1) is None and a.own_dropped > 0
    finally:
        a.shutdown()


def test_rx_dropped_counts_the_kernels_drops_on_python_cans_own_bus_too():
    import socket

    import can
    from can.interfaces.udp_multicast.utils import pack_message

    from footfall.hal.can.buses import rx_dropped
    from footfall.hal.can.udp import LoopbackUdpMulticastBus
    group, port = "239.74.163.2", int(_channels()[3].split("@")[1]) + 12
    stock = LoopbackUdpMulticastBus(channel=group, port=port, fd=False)  # python-can's recv, no counter of its own
    stock._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s = _raw_sender()
    try:
        data = pack_message(can.Message(arbitration_id=0x14, data=bytes(8), is_extended_id=False))
        for _ in range(200):
            s.sendto(data, (group, port))
        got = 0
        while stock.recv(0.05) is not None:
            got += 1
        assert 0 < got < 200 and rx_dropped(stock) == 200 - got
    finally:
        s.close()
        stock.shutdown()


def test_a_udp_bus_is_named_with_its_port_where_buses_share_a_group():
    from footfall.hal.can.config import can_config
    cfg = can_config("pegasus", interface="udp_multicast")
    names = [cfg.bus_name(b) for b in range(cfg.n_buses)]
    assert len(set(names)) == cfg.n_buses and names[1] == f"{cfg.channels[1]}:{cfg.udp_port + 1}"
    assert can_config("pegasus", interface="virtual").bus_name(2) == "ff-can2"


def test_nothing_is_compiled_once_the_motors_are_enabled():
    """Over lean udp buses against emulated devices in their own process: after enable, commands,
    a latched fault's damping and the exit frames at close call no compiled kernel with argument
    types it was not compiled for (a first compile there would stall the loop for seconds)."""
    from numba.core.registry import CPUDispatcher

    import footfall.bench.can as B
    from footfall.hal import edge_kernel, grid_kernel, plausibility
    from footfall.hal.can import mit_kernel, rx_kernel, udp_pack, udp_wire
    from footfall.hal.can.config import can_config
    from footfall.hal.can.robot import CanRobot

    port = 46000 + (time.monotonic_ns() // 1000) % 900 * 4
    cfg = can_config("pegasus", interface="udp_multicast", udp_port=port, reply_timeout_s=0.05)
    proc, stop = B._spawn_udp(cfg)
    robot = None
    kernels = [o for mod in (edge_kernel, grid_kernel, plausibility, mit_kernel, rx_kernel, udp_pack, udp_wire)
               for o in vars(mod).values() if isinstance(o, CPUDispatcher)]
    try:
        robot = CanRobot(cfg, B._limits(), start_timeout_s=10.0)
        before = {k: len(k.signatures) for k in kernels}
        robot.enable()
        for k in range(100):
            robot.write(B._command(k))
            robot.read()
        robot.latch("test: damping from here on")
        for k in range(20):
            robot.write(B._command(k))
            robot.read()
        assert robot.bus.stats()["missing"] < 60
        robot.close()
        robot = None
        grown = [k.py_func.__qualname__ for k in kernels if len(k.signatures) != before[k]]
        assert not grown, grown
    finally:
        if robot is not None:
            robot.close()
        stop.set()
        proc.join(2.0)
        if proc.is_alive():
            proc.kill()
