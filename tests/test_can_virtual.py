"""hal/can/virtual.py: the lean virtual bus is python-can's virtual bus to everyone on its channel."""
import threading
import time

import can

from footfall.hal.can.buses import frame
from footfall.hal.can.virtual import LeanVirtualBus


def _pair(tag):
    ch = f"lean-virtual-{tag}-{time.monotonic_ns()}"
    return LeanVirtualBus(channel=ch), can.Bus(interface="virtual", channel=ch), ch


def test_frames_cross_between_the_lean_and_the_stock_bus_both_ways():
    lean, stock, ch = _pair("x")
    try:
        m = frame(arbitration_id=0x12, data=bytearray(b"\x01\x02\x03"), is_extended_id=False)
        lean.send(m)
        m.data[0] = 0xFF  # the receiver's copy is its own
        got = stock.recv(1.0)
        assert got is not None and got.arbitration_id == 0x12 and bytes(got.data) == b"\x01\x02\x03"
        assert got.channel == ch and got.is_rx and lean.recv(0.0) is None  # no echo of its own frame
        stock.send(can.Message(arbitration_id=0x7FF, data=b"\xAA" * 8, is_extended_id=False))
        back = lean.recv(0.0)
        assert back is not None and back.arbitration_id == 0x7FF and bytes(back.data) == b"\xAA" * 8
        assert lean.recv(0.0) is None
    finally:
        lean.shutdown()
        stock.shutdown()


def test_a_receiver_waiting_in_recv_is_woken_by_a_lean_send():
    lean, stock, _ = _pair("wait")
    out = []
    t = threading.Thread(target=lambda: out.append(stock.recv(2.0)))
    t.start()
    try:
        time.sleep(0.05)
        lean.send(frame(arbitration_id=1, data=bytearray(1), is_extended_id=False))
        t.join(1.0)
        assert out and out[0] is not None and out[0].arbitration_id == 1
    finally:
        t.join(3.0)
        lean.shutdown()
        stock.shutdown()


def test_filters_are_python_cans():
    lean, stock, _ = _pair("filt")
    try:
        lean.set_filters([{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}])
        stock.send(can.Message(arbitration_id=0x11, data=b"", is_extended_id=False))
        stock.send(can.Message(arbitration_id=0x10, data=b"", is_extended_id=False))
        got = lean.recv(0.5)
        assert got is not None and got.arbitration_id == 0x10
    finally:
        lean.shutdown()
        stock.shutdown()
