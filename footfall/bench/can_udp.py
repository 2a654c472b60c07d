"""``footfall bench can``'s udp rows that time the wire, not the HAL: the cycle's datagrams alone
(12 out on four groups, 17 back from a device process, batched system calls, nothing decoded)
and each part of one datagram's way timed alone (``sendto``, python-can's and the lean bus's
``send``, a raw ``recv``, a frame received and decoded by the lean bus)."""
from __future__ import annotations

import time

import numpy as np

from footfall.bench import summary


def _wire_child(group_ports, stop, ready):
    """The devices' side of :func:`bench_udp_wire`: each bus answers its 3 commands with its 3
    replies (bus 0 also with the 5 sensor frames), prepacked, one sendmmsg a bus."""
    import select

    import can

    from footfall.hal.can.udp import LeanUdpMulticastBus
    from footfall.hal.can.udp_pack import pack_frame

    buses = [LeanUdpMulticastBus(channel=g, port=p) for g, p in group_ports]
    reply = pack_frame(can.Message(arbitration_id=0, data=bytes(6), is_extended_id=False, timestamp=0.0))
    fds = [b._sock.fileno() for b in buses]
    ready.set()
    got = [0] * len(buses)
    while not stop.is_set():
        for fd in select.select(fds, [], [], 0.05)[0]:
            k = fds.index(fd)
            got[k] += buses[k]._rx.receive()
        if sum(got) >= 12:
            for k, b in enumerate(buses):
                for _ in range(3 + (5 if k == 0 else 0)):
                    b._txq.put(reply)
                b._txq.flush()
            got = [g - 3 for g in got]
    for b in buses:
        b.shutdown()


def bench_udp_wire(cycles: int) -> dict:
    """The udp_multicast cycle's wire work alone: 12 prepacked datagrams sent on four groups (one
    sendmmsg a group), then waiting for and taking the devices' 17 (recvmmsg), nothing decoded,
    no HAL: the part of the ``udp_multicast`` figure that is the kernel's and the VM's."""
    import multiprocessing
    import select

    import can

    from footfall.hal.can.udp import LeanUdpMulticastBus
    from footfall.hal.can.udp_pack import pack_frame
    from footfall.hal.can.udp_wire import available

    if not available():
        raise RuntimeError("no recvmmsg/sendmmsg on this platform")
    base = 46000 + (time.monotonic_ns() // 1000) % 2000 * 4
    group_ports = [("239.74.163.2", base + i) for i in range(4)]
    ctx = multiprocessing.get_context("fork")
    stop, ready = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_wire_child, args=(group_ports, stop, ready), daemon=True)
    proc.start()
    buses = [LeanUdpMulticastBus(channel=g, port=p) for g, p in group_ports]
    cmd = pack_frame(can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False, timestamp=0.0))
    fds = [b._sock.fileno() for b in buses]
    try:
        if not ready.wait(10.0):
            raise RuntimeError("the device side did not start")
        host, rtt = np.empty(cycles), np.empty(cycles)
        for k in range(cycles + 200):
            c0, t0 = time.thread_time(), time.perf_counter()
            for b in buses:
                for _ in range(3):
                    b._txq.put(cmd)
                b._txq.flush()
            n, end = 0, t0 + 0.02
            while n < 17 and time.perf_counter() < end:
                for fd in select.select(fds, [], [], 0.005)[0]:
                    n += buses[fds.index(fd)]._rx.receive()
            if k >= 200:  # after a warm-up
                host[k - 200], rtt[k - 200] = time.thread_time() - c0, time.perf_counter() - t0
        return {"interface": "udp wire alone", "cycles": cycles, "host": summary(host, "s"), "round_trip": summary(rtt, "s")}
    finally:
        stop.set()
        proc.join(2.0)
        for b in buses:
            b.shutdown()


def _per_call(fn, n: int, reps: int, between=None) -> float:
    """Median seconds per call of ``fn`` over ``reps`` bursts of ``n`` calls."""
    x = np.empty(reps)
    for r in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        x[r] = (time.perf_counter() - t0) / n
        if between is not None:
            between()
    return float(np.median(x))


def bench_udp_parts(port: int | None = None, reps: int = 200) -> dict:
    """Where a udp_multicast cycle goes, each part timed alone, in seconds per datagram: a raw
    ``sendto``, python-can's ``send``, the lean bus's; a raw ``recv``, a frame received and decoded
    by the lean bus; plus the datagrams one 12-motor cycle moves."""
    import socket

    import can
    from can.interfaces.udp_multicast import UdpMulticastBus
    from can.interfaces.udp_multicast.utils import pack_message

    from footfall.hal.can.udp import LeanUdpMulticastBus, LoopbackUdpMulticastBus

    group = UdpMulticastBus.DEFAULT_GROUP_IPv4
    port = port or 47000 + (time.monotonic_ns() // 1000) % 2000
    a, b = LeanUdpMulticastBus(channel=group, port=port), LeanUdpMulticastBus(channel=group, port=port)
    stock = LoopbackUdpMulticastBus(channel=group, port=port)  # python-can's send/recv, loopback socket
    try:
        msg = can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False, channel=group)
        raw = pack_message(msg)
        sock, dest = a._sock, a._multicast._send_destination
        buses = (a, b, stock)

        def drain():
            for bus in buses:
                while bus.recv(0.0) is not None:
                    pass

        out = {"sendto_s": _per_call(lambda: sock.sendto(raw, dest), 12, reps, drain),
               "python_can_send_s": _per_call(lambda: stock.send(msg), 12, reps, drain),
               "lean_send_s": _per_call(lambda: a.send(msg), 12, reps, drain)}
        drain()

        def queued(n=30):
            for _ in range(n):
                b._sock.sendto(raw, dest)
            time.sleep(0.002)

        def raw_recv():
            try:
                while True:
                    sock.recv(4096, socket.MSG_DONTWAIT)
            except BlockingIOError:
                pass

        def timed_drain(fn, n=30):
            x = np.empty(reps)
            for r in range(reps):
                queued(n)
                t0 = time.perf_counter()
                fn()
                x[r] = (time.perf_counter() - t0) / n
                drain()
            return float(np.median(x))

        out["recv_s"] = timed_drain(raw_recv)
        out["lean_recv_decode_s"] = timed_drain(lambda: [None for _ in iter(lambda: a.recv(0.0), None)])
        out["datagrams_per_cycle"] = {"sent": 12, "echoes": 12, "received": 17}
        return out
    finally:
        for bus in (a, b, stock):
            bus.shutdown()
