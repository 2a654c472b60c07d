"""python-can's back-to-back bus tests (its test/back2back_test.py, re-expressed) run against
footfall's lean udp_multicast bus: lean to lean, lean to python-can's own bus and back, in one
process and across processes. Loopback only (tests/conftest.py keeps python-can's stock socket
there too)."""
import multiprocessing as mp
import os
import socket
import struct
import time

import pytest

can = pytest.importorskip("can")
pytest.importorskip("msgpack")

from can.interfaces.udp_multicast import UdpMulticastBus  # noqa: E402

from footfall.hal.can.udp import LeanUdpMulticastBus  # noqa: E402

GROUP = "239.74.163.3"
TIMEOUT = 1.0


def _port() -> int:
    return 41000 + (os.getpid() * 16 + time.monotonic_ns() // 1_000_000) % 4000


def _lean(port):
    return LeanUdpMulticastBus(channel=GROUP, port=port, fd=True)


def _stock(port):
    return UdpMulticastBus(channel=GROUP, port=port, fd=True)


PAIRS = {"lean-lean": (_lean, _lean), "lean-stock": (_lean, _stock), "stock-lean": (_stock, _lean)}


@pytest.fixture(params=list(PAIRS))
def buses(request):
    make1, make2 = PAIRS[request.param]
    port = _port()
    b1, b2 = make1(port), make2(port)
    yield b1, b2
    b1.shutdown()
    b2.shutdown()


def _check(got, sent):
    assert got is not None, "no message received"
    assert got.arbitration_id == sent.arbitration_id
    assert got.is_extended_id == sent.is_extended_id
    assert got.is_remote_frame == sent.is_remote_frame
    assert got.is_error_frame == sent.is_error_frame
    assert got.is_fd == sent.is_fd
    assert got.bitrate_switch == sent.bitrate_switch
    assert got.dlc == sent.dlc
    if not sent.is_remote_frame:
        assert bytes(got.data) == bytes(sent.data)


def _own_echo(bus, msg):
    """python-can's own bus hands its own frame back (multicast loopback; its test takes it off
    the queue); the lean bus never does."""
    echo = bus.recv(0.05)
    if isinstance(bus, LeanUdpMulticastBus):
        assert echo is None
    else:
        _check(echo, msg)


def _send_and_receive(b1, b2, msg):
    b1.send(msg)
    _check(b2.recv(TIMEOUT), msg)
    _own_echo(b1, msg)
    msg.arbitration_id += 1
    b2.send(msg)
    _check(b1.recv(TIMEOUT), msg)
    _own_echo(b2, msg)


def test_no_message(buses):
    assert buses[0].recv(0.1) is None


def test_timestamp(buses):
    b1, b2 = buses
    b2.send(can.Message())
    m1 = b1.recv(TIMEOUT)
    time.sleep(0.5)
    b2.send(can.Message())
    m2 = b1.recv(TIMEOUT)
    assert 0.4 <= m2.timestamp - m1.timestamp <= 0.6


def test_sub_second_timestamp_resolution(buses):
    b1, b2 = buses
    b2.send(can.Message())
    m1 = b1.recv(TIMEOUT)
    time.sleep(0.01)
    b2.send(can.Message())
    m2 = b1.recv(TIMEOUT)
    assert 0.005 < m2.timestamp - m1.timestamp < 0.2


@pytest.mark.parametrize("msg", [
    dict(is_extended_id=False, arbitration_id=0x100, data=[1, 2, 3, 4, 5, 6, 7, 8]),
    dict(is_extended_id=True, arbitration_id=0x123456, data=[10, 11, 12, 13, 14, 15, 16, 17]),
    dict(is_extended_id=False, arbitration_id=0x200, is_remote_frame=True, dlc=4),
    dict(is_extended_id=False, arbitration_id=0x300, data=[4, 5, 6]),
    dict(is_fd=True, is_extended_id=True, arbitration_id=0x56789, data=[0xFF] * 64),
    dict(is_fd=True, bitrate_switch=True, is_extended_id=True, arbitration_id=0x98765, data=[0xFF] * 48),
], ids=["standard", "extended", "remote", "dlc-less-than-eight", "fd", "fd-brs"])
def test_message_kinds(buses, msg):
    _send_and_receive(*buses, can.Message(**msg))


def test_unique_message_instances(buses):
    b1, b2 = buses
    m = can.Message(arbitration_id=0x42, data=[1, 2, 3], is_extended_id=False)
    b1.send(m)
    b1.send(m)
    r1, r2 = b2.recv(TIMEOUT), b2.recv(TIMEOUT)
    assert r1 is not r2 and r1.data is not r2.data
    r1.data[0] = 9
    assert r2.data[0] == 1


def test_ipv6_groups():
    probe = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
    try:
        probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, socket.if_nametoindex("lo"))
        probe.sendto(b"", ("ff12::7466", _port(), 0, socket.if_nametoindex("lo")))
    except OSError as e:
        pytest.skip(f"IPv6 multicast on the loopback interface is not available here ({e}; "
                    f"`ip link show lo` has no MULTICAST flag)")
    finally:
        probe.close()
    with pytest.raises(can.CanInitializationError, match="IPv6 groups are not supported"):
        LeanUdpMulticastBus(channel="ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", port=_port())


# ----------------------------------------------------------------------- across processes
def _mixed(n: int, seed: int):
    import random
    rng = random.Random(seed)
    out = []
    for k in range(n):
        ext = rng.random() < 0.3
        fd = rng.random() < 0.2
        rtr = not fd and rng.random() < 0.05
        size = rng.choice([0, 1, 8, 12, 64] if fd else [0, 1, 5, 8])
        out.append(can.Message(arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11), is_extended_id=ext,
                               is_fd=fd, bitrate_switch=fd and rng.random() < 0.5, is_remote_frame=rtr,
                               dlc=size if rtr else None,
                               data=None if rtr else bytes(rng.randrange(256) for _ in range(size))))
    return out


def _peer(port, stock: bool, n: int, ready, done):
    import tests.conftest  # noqa: F401  (python-can's stock socket on loopback in the child too)
    bus = (_stock if stock else _lean)(port)
    ready.set()
    got = []
    while len(got) < n:
        m = bus.recv(5.0)
        if m is None:
            break
        got.append(m)
    for m in got:  # echo back what came, unchanged
        bus.send(m)
        time.sleep(0.0002)
    done.wait(10)
    bus.shutdown()


@pytest.mark.parametrize("stock_peer", [True, False], ids=["stock-peer", "lean-peer"])
def test_1000_mixed_frames_cross_processes_both_ways_unchanged(stock_peer):
    ctx = mp.get_context("fork")
    port, n = _port(), 1000
    ready, done = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_peer, args=(port, stock_peer, n, ready, done), daemon=True)
    proc.start()
    bus = _lean(port)
    try:
        assert ready.wait(10)
        time.sleep(0.1)
        sent = _mixed(n, seed=3)
        for m in sent:
            bus.send(m)
            time.sleep(0.0002)  # within the receiver's socket buffer
        back = []
        while len(back) < n:
            m = bus.recv(5.0)
            if m is None:
                break
            back.append(m)
        assert len(back) == n
        for s, b in zip(sent, back):
            _check(b, s)
    finally:
        done.set()
        proc.join(10)
        bus.shutdown()


def test_lean_bus_uses_loopback_only_for_sending():
    bus = _lean(_port())
    try:
        tx = bus._tx
        assert tx.getsockname()[0] == "127.0.0.1"
        assert tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4) == socket.inet_aton("127.0.0.1")
        assert struct.unpack("@I", tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 4))[0] == 0
    finally:
        bus.shutdown()
