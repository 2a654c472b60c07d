"""python-can buses as footfall uses them: opening one with an error that says how to fix it,
waiting on several, sending queued where a bus can, the kernel's counters, a frame type whose
copy is cheap, and the bus manager's state of one bus (:class:`BusState`)."""
from __future__ import annotations

import errno
import select
import socket
import struct
import time

from footfall.hal.interface import HalError

from .config import CanConfig
from .rx_kernel import (C_BITS_NOM, C_BITS_WORST, C_DUPLICATE, C_ECHOES, C_FOREIGN, C_LAST_DUPLICATE, C_LAST_FOREIGN,
                        C_LATE, C_MALFORMED, C_RX, C_UNKNOWN, T_CMD, T_REPLY, T_SENSOR)

_FRAME_CLASS = None


def frame(**kw):
    """A ``can.Message`` whose deep copy is cheap (same fields, its own payload).

    python-can's ``virtual`` bus deep-copies every frame for each receiver, and the generic
    ``copy.deepcopy`` of the ``bytearray`` payload is most of a send (16.6 us of 32.6 us per
    send + receive on this machine; 4.6 us this way). Other interfaces never copy."""
    global _FRAME_CLASS
    if _FRAME_CLASS is None:
        import can

        from .virtual import copy_frame

        class Frame(can.Message):
            __slots__ = ()

            def __deepcopy__(self, memo):
                return copy_frame(self, can.Message)

        _FRAME_CLASS = Frame
    return _FRAME_CLASS(**kw)


def _vcan_help(channel: str) -> str:
    return (f"create it with `sudo ip link add dev {channel} type vcan; sudo ip link set {channel} up` "
            f"(kernel module vcan), or use a real interface")


def open_bus(cfg: CanConfig, b: int):
    """python-can Bus for bus ``b``; a missing interface/channel raises HalError saying how to fix it."""
    import can

    kw = cfg.bus_args(b)
    ch = cfg.channels[b]
    try:
        if cfg.interface == "udp_multicast":  # never python-can's own socket: it talks to the LAN
            from .udp import LeanUdpMulticastBus, LoopbackUdpMulticastBus
            kw = {k: v for k, v in kw.items() if k != "interface"}
            if cfg.udp_lean:
                return LeanUdpMulticastBus(batch=cfg.udp_batch, **kw)
            return LoopbackUdpMulticastBus(**kw)
        if cfg.interface == "virtual" and cfg.virtual_lean:
            from .virtual import LeanVirtualBus
            return LeanVirtualBus(**{k: v for k, v in kw.items() if k != "interface"})
        return can.Bus(**kw)
    except OSError as e:
        if cfg.interface == "socketcan":
            if e.errno == errno.EAFNOSUPPORT:
                raise HalError(
                    f"SocketCAN is not available on this kernel (no AF_CAN, errno {e.errno}) so CAN "
                    f"channel '{ch}' cannot be opened. On a Linux box with CAN support: `sudo modprobe vcan; "
                    f"sudo ip link add dev {ch} type vcan; sudo ip link set {ch} up`. Without SocketCAN use "
                    f"--backend can-udp (python-can udp_multicast) or --backend can-virtual.") from None
            if e.errno == errno.ENODEV:
                raise HalError(f"CAN interface '{ch}' not found: {_vcan_help(ch)}") from None
            if e.errno == errno.ENETDOWN:
                raise HalError(f"CAN interface '{ch}' is down: `sudo ip link set {ch} up`") from None
        raise HalError(f"cannot open CAN bus '{ch}' on interface {cfg.interface}: {e}") from None
    except can.CanInterfaceNotImplementedError as e:
        raise HalError(f"python-can interface '{cfg.interface}' is not available: {e}") from None
    except can.CanInitializationError as e:
        cause = e.__cause__
        hint = _vcan_help(ch) if cfg.interface == "socketcan" else "check the channel and the network"
        raise HalError(f"cannot open CAN bus '{ch}' ({cfg.interface}): {e}"
                       f"{f' ({cause})' if cause else ''}; {hint}") from None
    except RuntimeError as e:  # udp_multicast without msgpack
        if "msgpack" in str(e):
            raise HalError("python-can's udp_multicast interface needs msgpack: `pip install msgpack`") from None
        raise HalError(f"cannot open CAN bus '{ch}' ({cfg.interface}): {e}") from None


_SELECTABLE = ("socketcan", "udp_multicast")  # python-can interfaces that read straight from their fd


def open_buses(cfg: CanConfig) -> list:
    """Every bus of ``cfg`` (``open_bus``); when one cannot be opened, those already open are shut
    down before the HalError goes on."""
    buses = []
    try:
        for b in range(cfg.n_buses):
            buses.append(open_bus(cfg, b))
    except HalError:
        for bus in buses:
            bus.shutdown()
        raise
    return buses


def _fileno(bus) -> int | None:
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


def wait_any(buses, timeout: float) -> None:
    """Block until one of the buses has a frame or ``timeout`` passes (select where possible)."""
    if timeout <= 0:
        return
    fds = []
    for bus in buses:
        try:
            fd = bus.fileno()
        except (NotImplementedError, AttributeError):
            fd = -1
        if fd is None or fd < 0:
            fds = None
            break
        fds.append(fd)
    if fds:
        select.select(fds, [], [], timeout)
    else:
        time.sleep(min(timeout, 50e-6))


def queued_send(bus):
    """The bus's ``queue`` (frames leave together at its ``flush``) where it says it queues
    (``queues_frames``: footfall's lean udp bus), else its ``send``."""
    return bus.queue if getattr(bus, "queues_frames", False) is True else bus.send


SO_MEMINFO, SK_MEMINFO_DROPS = 55, 8  # Linux: a socket's memory counters, the 9th is its drops


def _socket_of(bus):
    for path in (("_sock",), ("socket",), ("_multicast", "_socket")):  # lean udp, socketcan, stock udp
        obj = bus
        for name in path:
            obj = getattr(obj, name, None)
        if hasattr(obj, "getsockopt"):
            return obj
    return None


def rx_dropped(bus) -> int:
    """Frames the kernel dropped for this bus's full receive buffer (SocketCAN or udp_multicast:
    ``SO_MEMINFO``); 0 where there is no socket (python-can ``virtual``)."""
    sock = _socket_of(bus)
    if sock is not None:
        try:
            return int(struct.unpack("9I", sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 36))[SK_MEMINFO_DROPS])
        except (OSError, struct.error):
            pass
    return int(getattr(bus, "rx_overflow", 0) or 0)


def foreign_sources(bus) -> int:
    """A udp_multicast bus's count of datagrams from outside its interface (0 for other buses)."""
    n = getattr(bus, "foreign_sources", None)
    if n is None:
        n = getattr(getattr(bus, "_multicast", None), "foreign_sources", 0)
    return int(n) if isinstance(n, int) else 0


class BusState:
    """One bus: its python-can object, lookups and counters. The counters the compiled frame
    rules keep (``rx``, ``bits_nom``, ``bits_worst``, ``late``, ``malformed``, ``unknown``,
    ``foreign``, ``duplicate``, ``echoes``, the last foreign and duplicate ids) live in ``cnt``,
    this bus's row of the bus manager's counter array; the tables in ``tables`` (its row of the
    manager's, :data:`rx_kernel.T_REPLY` ...)."""

    __slots__ = ("index", "channel", "bus", "send", "joints", "reply_map", "cmd_ids", "sensor", "echo",
                 "batch", "cnt", "t_reply", "t_cmd", "t_sensor", "tx", "bits_exact", "missing", "lost_tx",
                 "lost_rx", "foreign_sources0")

    COUNTERS = ("tx", "rx", "bits_nom", "bits_worst", "bits_exact", "missing", "late", "malformed",
                "unknown", "foreign", "duplicate", "echoes", "lost_tx", "lost_rx")

    def __init__(self, index, channel, bus, joints, echo, cnt, tables):
        self.index, self.channel, self.bus, self.joints, self.echo = index, channel, bus, joints, echo
        self.send = queued_send(bus)
        self.reply_map, self.cmd_ids, self.sensor = {}, {}, {}
        self.cnt = cnt
        self.t_reply, self.t_cmd, self.t_sensor = tables[T_REPLY, :256], tables[T_CMD], tables[T_SENSOR]
        # a lean udp bus: its datagrams taken as parsed rows, no can.Message a frame
        self.batch = getattr(bus, "batch_receiver", None) is not None
        cnt[C_LAST_FOREIGN] = cnt[C_LAST_DUPLICATE] = -1
        self.foreign_sources0 = 0
        self.reset()

    def foreign_sources(self) -> int:
        """Datagrams the bus itself dropped for their source (udp_multicast), since :meth:`reset`."""
        return foreign_sources(self.bus) - self.foreign_sources0

    def reset(self):
        for c in self.COUNTERS:
            setattr(self, c, 0)
        self.foreign_sources0 = foreign_sources(self.bus)


def _kernel_counter(col: int) -> property:
    return property(lambda self: int(self.cnt[col]), lambda self, v: self.cnt.__setitem__(col, v))


for _name, _col in (("rx", C_RX), ("bits_nom", C_BITS_NOM), ("bits_worst", C_BITS_WORST), ("late", C_LATE),
                    ("malformed", C_MALFORMED), ("unknown", C_UNKNOWN), ("foreign", C_FOREIGN),
                    ("duplicate", C_DUPLICATE), ("echoes", C_ECHOES), ("last_foreign_id", C_LAST_FOREIGN),
                    ("last_duplicate_id", C_LAST_DUPLICATE)):
    setattr(BusState, _name, _kernel_counter(_col))
