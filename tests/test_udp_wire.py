"""hal/can/udp_wire.py: python-can's udp_multicast datagrams many a system call, read without msgpack.

The batched bus must read exactly what the one-datagram-a-call bus reads (python-can's rules),
and send exactly python-can's bytes."""
import itertools
import socket
import struct
import time

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from footfall.hal.can import udp_pack, udp_wire
from footfall.hal.can.udp import LeanUdpMulticastBus

pytestmark = pytest.mark.skipif(not udp_wire.available(), reason="no recvmmsg/sendmmsg on this platform")

FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
          "data", "is_fd", "bitrate_switch", "error_state_indicator")


def test_pack_frame_gives_python_cans_bytes():
    n = 0
    for aid, ext, ch, data, fd, brs in itertools.product(
            [0, 5, 127, 128, 255, 256, 0x7FF, 65535, 65536, 0x1FFFFFFF], [False, True],
            [None, "vcan0", "x" * 40, "ü"], [b"", b"\x01\x02", bytes(range(8)), bytes(64)], [False, True],
            [False, True]):
        if (not ext and aid > 0x7FF) or (brs and not fd):
            continue
        m = can.Message(arbitration_id=aid, is_extended_id=ext, channel=ch, data=data,
                        is_fd=fd or len(data) > 8, bitrate_switch=brs, timestamp=time.time())
        assert udp_pack.pack_frame(m) == pack_message(m), m
        n += 1
    assert n > 400
    odd = can.Message(arbitration_id=1, channel=3, data=b"\x00")  # an int channel: python-can's packer
    assert udp_pack.pack_frame(odd) is None


def _datagrams():
    """What may come on a group: python-can's frames, other writers' maps, invalid frames, junk."""
    ok = [can.Message(arbitration_id=i, data=bytes([i % 256] * (i % 9)), is_extended_id=False, channel="c",
                      timestamp=1.0) for i in (0, 1, 0x7F, 0x80, 0x7FF)]
    ok.append(can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True, timestamp=2.0))
    ok.append(can.Message(arbitration_id=0x12, data=bytes(12), is_fd=True, bitrate_switch=True, timestamp=3.0))
    ok.append(can.Message(arbitration_id=0x13, is_remote_frame=True, dlc=4, data=b"", timestamp=3.0))
    ok.append(can.Message(arbitration_id=0x14, is_error_frame=True, timestamp=3.0, channel="ü"))
    out = [pack_message(m) for m in ok]
    d = dict(msgpack.unpackb(out[1]))
    out.append(msgpack.packb(dict(reversed(list(d.items()))), use_bin_type=True))  # keys in another order
    for bad in ({"arbitration_id": 0x800}, {"dlc": 3}, {"dlc": 9, "data": bytes(9)}, {"timestamp": -1.0}):
        e = dict(d)
        e.update(bad)
        out.append(msgpack.packb(e, use_bin_type=True))
    out += [b"", b"\x8b", out[1][:-3], b"not msgpack at all", msgpack.packb([1, 2, 3])]
    return out


def _read_all(bus, n_sent, timeout=2.0):
    got, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        m = bus.recv(0.05)
        if m is None and len(got) + bus.bad_datagrams >= n_sent:
            break
        if m is not None:
            got.append(m)
    return got


@pytest.mark.parametrize("group", ["239.74.163.61"])
def test_batched_reads_what_the_one_by_one_bus_reads(group):
    port = 47000 + (time.monotonic_ns() // 1000) % 900
    fast = LeanUdpMulticastBus(channel=group, port=port, batch=True)
    each = LeanUdpMulticastBus(channel=group, port=port, batch=False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
    try:
        assert fast._rx is not None and each._rx is None
        grams = _datagrams()
        t0 = time.time()
        for g in grams:
            tx.sendto(g, (group, port))
        a, b = _read_all(fast, len(grams)), _read_all(each, len(grams))
        # 9 python-can frames, the reordered map and the negative sender stamp (the arrival replaces it)
        assert len(a) == len(b) == 11
        for x, y in zip(a, b):
            assert all(getattr(x, f) == getattr(y, f) for f in FIELDS), (x, y)
            assert abs(x.timestamp - y.timestamp) < 0.05 and abs(x.timestamp - t0) < 1.0  # arrival stamps
        assert fast.bad_datagrams == each.bad_datagrams == len(grams) - 11
    finally:
        tx.close()
        fast.shutdown()
        each.shutdown()


def test_queued_frames_leave_in_order_at_flush():
    port = 48000 + (time.monotonic_ns() // 1000) % 900
    a = LeanUdpMulticastBus(channel="239.74.163.62", port=port)
    b = LeanUdpMulticastBus(channel="239.74.163.62", port=port)
    try:
        n = 150  # more than the sender's slots: it flushes on the way
        for i in range(n):
            a.queue(can.Message(arbitration_id=i % 0x800, data=i.to_bytes(2, "big"), is_extended_id=False))
        a.flush()
        got = _read_all(b, n)
        assert [m.arbitration_id for m in got] == [i % 0x800 for i in range(n)]
        assert [int.from_bytes(m.data, "big") for m in got] == list(range(n))
        assert a.recv(0.05) is None  # its own frames never come back
    finally:
        a.shutdown()
        b.shutdown()


def test_buses_sharing_one_sender_reach_every_group_in_one_flush_and_never_hear_themselves():
    """share_sender + SendGroup: one sendmmsg carries frames to two groups; each sharing bus drops
    the shared socket's datagrams as its own; a listener on each group gets its group's frames."""
    import numpy as np

    port = 49000 + (time.monotonic_ns() // 1000) % 400 * 2
    groups = ("239.74.163.63", "239.74.163.64")
    host = [LeanUdpMulticastBus(channel=g, port=port + k) for k, g in enumerate(groups)]
    dev = [LeanUdpMulticastBus(channel=g, port=port + k) for k, g in enumerate(groups)]
    try:
        host[1].share_sender(host[0])
        group = udp_pack.SendGroup([h.batch_sender for h in host], list(groups))
        assert group._fd is not None  # one socket for both: one call
        bus = np.array([0, 1, 0, 1], dtype=np.int64)
        aid = np.array([1, 2, 3, 4], dtype=np.int64)
        data = np.arange(32, dtype=np.uint8).reshape(4, 8)
        group.queue(np.arange(4, dtype=np.int64), 4, bus, aid, data, np.full(4, 8, dtype=np.int64))
        group.flush()
        got = [_read_all(d, 2) for d in dev]
        assert [m.arbitration_id for m in got[0]] == [1, 3] and [m.arbitration_id for m in got[1]] == [2, 4]
        assert bytes(got[1][1].data) == bytes(range(24, 32)) and got[0][0].channel == groups[0]
        assert bytes(got[0][0].data) == bytes(data[0])
        dev[1].send(can.Message(arbitration_id=9, data=b"\x01", is_extended_id=False))
        back = _read_all(host[1], 1)
        assert [m.arbitration_id for m in back] == [9]  # another sender's frame, and none of its own
        assert host[0].recv(0.05) is None
    finally:
        for b in dev + host[::-1]:
            b.shutdown()
