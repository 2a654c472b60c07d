"""A leaner python-can ``udp_multicast`` bus: the same wire format and sockets, a cheaper receive.

python-can's :class:`can.interfaces.udp_multicast.UdpMulticastBus` carries each CAN frame as one
msgpack datagram to an IP multicast group. Every process on the host gets every datagram,
its own included (multicast loopback), and each ``recv`` costs a ``select``, a ``recvmsg`` with a
kernel time stamp, a msgpack unpack and a checked :class:`can.Message`. A 12-motor cycle reads
~29 frames (12 replies, the sensor nodes, and the host's own 12 commands coming back), which
is most of the host's 1.4 ms (``footfall bench can``).

:class:`LeanUdpMulticastBus` is a subclass (so a python-can ``BusABC``, interoperable with the
stock bus on the same group and port: the emulator and tools such as ``python -m can.viewer``
can use either) that

- never reads its own frames back: it sends from a socket of its own whose source a kernel
  socket filter drops on its receiving socket (``kernel_echo_filter``; where no filter can be
  attached it drops that source in user space, ``own_dropped``), so a bus
  manager on it sees only other senders' frames, as on a CAN bus without local echo;
- ``recv`` without filters goes straight to the socket (no per-frame debug log record);
  with ``set_filters`` it is python-can's own ``recv``;
- reads without ``select`` when a datagram is waiting (``MSG_DONTWAIT``), and waits on the
  socket only when nothing is;
- as python-can's bus: stamps each frame with the kernel's arrival time (``SO_TIMESTAMPNS``),
  validates it as python-can does (``Message(check=True)``: a standard id above 0x7FF, a dlc
  of 12 without FD, an id above 29 bits are refused), defaults to ``fd=True``; beyond it:
  skips and counts (``bad_datagrams``) a datagram that is not a valid frame, where the stock
  bus raises ``CanOperationError`` into the caller's loop, and counts the datagrams the kernel
  dropped for a full receive buffer (``rx_overflow``, ``SO_RXQ_OVFL``).

``CanConfig.udp_lean = False`` (``bus_kwargs`` aside) gives python-can's class back on the same
loopback socket (:class:`LoopbackUdpMulticastBus`).

Both keep the traffic on one interface, loopback unless told otherwise
(``multicast_interface``). python-can's own socket binds ``0.0.0.0``, joins the group on
``INADDR_ANY`` and sends on the default route (TTL 1), so its datagrams and IGMP reports leave
the host and a datagram from the LAN reaches the robot. :func:`multicast_socket` instead binds
the group address (no unicast datagram reaches it), joins the group on the interface's address
only (``IP_MULTICAST_ALL`` off: no other membership on the host leaks in), sends with
``IP_MULTICAST_IF`` on it and ``IP_MULTICAST_LOOP`` on, and on loopback with TTL 0. A datagram
whose source is not on that interface is dropped and counted (``foreign_sources``).
"""
from __future__ import annotations

import ctypes
import errno
import ipaddress
import select
import socket
import struct
import time

import can
import msgpack
from can import CanProtocol
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
from can.interfaces.udp_multicast.utils import is_msgpack_installed, pack_message

from . import udp_pack, udp_wire
from .udp_wire import FAST, FOREIGN, OWN, STAMP_NS

LOOPBACK = "127.0.0.1"
_TIMESPEC = struct.Struct("@ll")  # struct timespec
_U32 = struct.Struct("@I")
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux; Python does not name it
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
SKF_NET_OFF = -0x100000  # linux/filter.h: offsets from the network header
_new_message = object.__new__  # a can.Message whose fields the compiled parser checked


def multicast_socket(group: str, port: int, interface: str = LOOPBACK, hop_limit: int = 1) -> socket.socket:
    """A UDP socket on multicast ``group:port`` that sends and listens on ``interface`` only.

    ``interface`` is the IPv4 address of the interface (``127.0.0.1`` by default). On loopback
    the TTL is 0: the datagrams cannot leave the host even through a multicast router."""
    try:
        if ipaddress.ip_address(group).version != 4 or not ipaddress.ip_address(group).is_multicast:
            raise ValueError
        ipaddress.IPv4Address(interface)
    except ValueError:
        raise can.CanInitializationError(
            f"udp_multicast: group '{group}' must be an IPv4 multicast address and the interface "
            f"'{interface}' an IPv4 address (IPv6 groups are not supported)") from None
    loop = ipaddress.IPv4Address(interface).is_loopback
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((group, port))  # the group's datagrams only: nothing sent to the host's own address
        iface = socket.inet_aton(interface)
        try:
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        except OSError as e:  # not Linux: the membership below is the only filter
            if e.errno not in (errno.ENOPROTOOPT, errno.EINVAL):
                raise
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0 if loop else hop_limit))
    except OSError as e:
        sock.close()
        raise can.CanInitializationError(
            f"udp_multicast: cannot open group {group}:{port} on interface {interface}: {e}") from e
    return sock


class _InterfaceMulticast(GeneralPurposeUdpMulticastBus):
    """python-can's multicast socket holder, its socket made by :func:`multicast_socket`."""

    def __init__(self, group: str, port: int, hop_limit: int, interface: str = LOOPBACK,
                 max_buffer: int = 4096):
        self.interface = interface
        self._net = ipaddress.ip_network(f"{interface}/8" if ipaddress.ip_address(interface).is_loopback
                                         else f"{interface}/32", strict=False)
        super().__init__(group, port, hop_limit, max_buffer)

    def recv(self, timeout=None):
        """python-can's receive, dropping (and counting) datagrams from outside the interface."""
        while True:
            got = super().recv(timeout)
            if got is None or ipaddress.ip_address(got[1][0]) in self._net:
                return got
            self.foreign_sources += 1

    foreign_sources = 0

    def _create_socket(self, address_family):
        sock = multicast_socket(self.group, self.port, self.interface, self.hop_limit)
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
        except OSError:
            self.timestamp_nanosecond = False
        return sock


class LoopbackUdpMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus (its own send and recv), on :func:`multicast_socket`:
    loopback unless ``multicast_interface`` names another interface's IPv4 address."""

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv4, port: int = 43113,
                 hop_limit: int = 1, receive_own_messages: bool = False, fd: bool = True,
                 multicast_interface: str = LOOPBACK, **kwargs):
        is_msgpack_installed()
        if receive_own_messages:
            raise can.CanInterfaceNotImplementedError("receiving own messages is not yet implemented")
        can.BusABC.__init__(self, channel, **kwargs)  # not UdpMulticastBus's: it opens the LAN socket
        self._multicast = _InterfaceMulticast(channel, port, hop_limit, multicast_interface)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20


def _own_port_filter(port: int, address: str) -> bytes:
    """A classic BPF socket filter (``SO_ATTACH_FILTER``) that drops the datagrams sent from
    ``address:port`` (a UDP socket's filter sees the UDP header at offset 0, the IP header at
    ``SKF_NET_OFF``) and passes everything else."""
    ip = int.from_bytes(socket.inet_aton(address), "big")
    prog = [(0x28, 0, 0, 0),                             # ldh [0]: the UDP source port
            (0x15, 0, 3, port),                          # jeq #port ? next : accept
            (0x20, 0, 0, (SKF_NET_OFF + 12) & 0xFFFFFFFF),  # ld [net + 12]: the IP source
            (0x15, 0, 1, ip),                            # jeq #address ? drop : accept
            (0x06, 0, 0, 0),                             # ret #0: drop
            (0x06, 0, 0, 0xFFFFFFFF)]                    # ret #-1: the whole datagram
    return b"".join(struct.pack("HBBI", *ins) for ins in prog)


def _attach(sock: socket.socket, code: bytes) -> bool:
    buf = ctypes.create_string_buffer(code)
    fprog = struct.pack("HL", len(code) // 8, ctypes.addressof(buf))  # struct sock_fprog
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
        return True
    except OSError:  # not Linux, or filters not permitted: the echoes are dropped in user space
        return False


class LeanUdpMulticastBus(LoopbackUdpMulticastBus):
    """python-can ``udp_multicast`` (wire compatible) without the local echo and its decoding.

    It sends from a socket of its own (the interface's address, an ephemeral port) and its
    receiving socket carries a kernel filter that drops exactly that source: its own frames
    never wake the reader (``kernel_echo_filter``). Where the filter cannot be attached, it drops
    them by that same source address in user space (``own_dropped``): exact at any queue depth.

    ``batch`` (default): where the kernel has ``recvmmsg``/``sendmmsg``, a receive takes every
    waiting datagram in one call and reads python-can's own frames without msgpack
    (hal/can/udp_wire.py), and :meth:`queue` + :meth:`flush` send a cycle's frames in one call."""

    drops_own_frames = True
    queues_frames = True  # queue() + flush(): a cycle's frames in one sendmmsg (buses.queued_send)
    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv4, port: int = 43113,
                 hop_limit: int = 1, fd: bool = True, batch: bool = True, **kwargs):
        super().__init__(channel=channel, port=port, hop_limit=hop_limit, fd=fd, **kwargs)
        mc = self._multicast
        self._sock = mc._socket
        self._max = mc.max_buffer
        self._net = mc._net
        self._last_src = None  # the last accepted source address (a dict lookup saved per datagram)
        self.foreign_sources = 0  # datagrams from outside the interface's network: dropped
        self.own_dropped = 0
        self.bad_datagrams = 0  # datagrams that were not valid python-can frames: skipped
        self.rx_overflow = 0  # datagrams the kernel dropped: the receive buffer was full
        self._dest = (channel, port)
        # arrival time stamps (the kernel's, as python-can's bus takes them) and drop counts
        self._stamped = mc.timestamp_nanosecond
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self._ovfl = True
        except OSError:
            self._ovfl = False
        self._anc = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
        self._tx = self._sender(mc.interface, port, hop_limit)
        udp_pack.warm_up()  # send() and queue() pack in compiled code
        self._own_addr, self._own_port = self._tx.getsockname()
        self.kernel_echo_filter = _attach(self._sock, _own_port_filter(self._own_port, mc.interface))
        # many datagrams a system call where the kernel has recvmmsg/sendmmsg (udp_wire.py)
        self._rx = self._txq = None
        if batch and udp_wire.available():
            net = int.from_bytes(self._net.network_address.packed, "big")
            own = int.from_bytes(socket.inet_aton(self._own_addr), "big")
            self._rx = udp_wire.MmsgReceiver(self._sock, net, int.from_bytes(self._net.netmask.packed, "big"),
                                             own, self._own_port)
            self._txq = udp_pack.MmsgSender(self._tx, self._dest)
        self._k = self._n = 0  # the next unread datagram of the last batch, and the batch's size
        self._channels: dict = {}  # a channel's bytes -> its str (a few names, decoded once)

    @staticmethod
    def _sender(interface: str, port: int, hop_limit: int) -> socket.socket:
        """The sending socket: bound to the interface's address (never the group's port, which
        every python-can bus on the group sends from), loop on, TTL 0 on loopback."""
        loop = ipaddress.IPv4Address(interface).is_loopback
        for _ in range(4):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((interface, 0))
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(interface))
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL,
                             struct.pack("@I", 0 if loop else hop_limit))
            except OSError as e:
                s.close()
                raise can.CanInitializationError(f"udp_multicast: cannot open a sender on {interface}: {e}") from e
            if s.getsockname()[1] != port:
                return s
            s.close()
        raise can.CanInitializationError(f"udp_multicast: no sending port other than {port} on {interface}")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = udp_pack.pack_frame(msg) or pack_message(msg)
        try:
            self._tx.sendto(data, self._dest)
        except OSError as exc:
            raise can.CanOperationError(f"Failed to send to IP/UDP socket: {exc}") from exc

    def queue(self, msg: can.Message) -> None:
        """As :meth:`send`, but the datagram leaves at the next :meth:`flush` (with the others
        queued, one ``sendmmsg``); sent at once where the kernel has no sendmmsg."""
        if self._txq is None:
            return self.send(msg)
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        self._txq.put(udp_pack.pack_frame(msg) or pack_message(msg))

    def flush(self) -> None:
        """Send what :meth:`queue` holds."""
        if self._txq is not None and self._txq.queued:
            try:
                self._txq.flush()
            except OSError as exc:
                raise can.CanOperationError(f"Failed to send to IP/UDP socket: {exc}") from exc

    def share_sender(self, other: "LeanUdpMulticastBus") -> None:
        """Send from ``other``'s socket from now on (this bus's own is closed), and drop that
        socket's datagrams as its own: several buses of one process then send from one socket,
        so that one ``sendmmsg`` (``udp_pack.SendGroup``) carries a cycle's frames to all their
        groups. Both buses on the same interface; ``other`` keeps the socket (closes it)."""
        if other is self:
            return
        if other._multicast.interface != self._multicast.interface:
            raise ValueError("share_sender: the buses are on different interfaces")
        self._tx.close()
        self._tx, self._tx_shared = other._tx, True
        self._own_addr, self._own_port = self._tx.getsockname()
        self.kernel_echo_filter = _attach(self._sock, _own_port_filter(self._own_port, self._multicast.interface))
        if self._rx is not None:
            self._rx.own_ip = int.from_bytes(socket.inet_aton(self._own_addr), "big")
            self._rx.own_port = self._own_port
            self._txq = udp_pack.MmsgSender(self._tx, self._dest)

    # -- batches, for a caller that decodes frames itself (compiled) instead of can.Message objects
    @property
    def batch_receiver(self):
        """The :class:`udp_wire.MmsgReceiver` behind :meth:`take_rows` (None: no batches here)."""
        return self._rx if self._filters is None else None

    @property
    def batch_sender(self):
        """The :class:`udp_pack.MmsgSender` that :meth:`queue` fills (None: no sendmmsg here)."""
        return self._txq

    def take_rows(self) -> tuple[int, int]:
        """Every waiting datagram as rows ``k0 .. n - 1`` of ``batch_receiver.out`` (parsed by
        :func:`udp_wire.parse_batch`; the rest of a batch a :meth:`recv` began comes first),
        without waiting. The caller takes FAST rows itself, counts FOREIGN and OWN ones with
        :meth:`count_dropped` and hands GENERAL ones to :meth:`decode_row`."""
        k0, n = self._k, self._n
        if k0 < n:
            self._k = n
            return k0, n
        try:
            n = self._rx.receive()
        except OSError as exc:
            raise can.CanOperationError(f"Failed to receive from IP/UDP socket: {exc}") from exc
        if n and self._rx.out[self._rx.depth, 0] >= 0:
            self.rx_overflow = self._rx.overflow
        self._k = self._n = n
        return 0, n

    def count_dropped(self, foreign: int, own: int) -> None:
        """Count rows a :meth:`take_rows` caller dropped: from outside the interface, our own."""
        self.foreign_sources += foreign
        self.own_dropped += own

    def decode_row(self, k: int) -> can.Message | None:
        """Row ``k`` of the last :meth:`take_rows` that the compiled parser left to python-can's
        rules (GENERAL): the frame, or None (counted in ``bad_datagrams``)."""
        ns = self._rx.rows[k][STAMP_NS] if k < len(self._rx.rows) else 0
        return self._decode(self._rx.raw(k), ns * 1e-9 if ns else time.time())

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout):
        if self._rx is None:
            return self._recv_each(timeout)
        deadline = None
        while True:
            k = self._k
            if k >= self._n:
                rx = self._rx
                try:
                    n = rx.receive()
                except OSError as exc:
                    raise can.CanOperationError(f"Failed to receive from IP/UDP socket: {exc}") from exc
                if n == 0:
                    self._n = 0
                    waited, deadline = self._wait(timeout, deadline)
                    if not waited:
                        return None, False
                    continue
                if rx.out[rx.depth, 0] >= 0:
                    self.rx_overflow = rx.overflow  # the socket's running count
                self._n, k = n, 0
            self._k = k + 1
            aid, ext, dlc, at, ch_at, ch_len, _size, ns, v = self._rx.rows[k]
            stamp = ns * 1e-9 if ns else time.time()
            if v == FAST:
                if ch_at < 0:
                    ch = None
                else:
                    raw = self._rx.data(k, ch_at, ch_len).tobytes()
                    ch = self._channels.get(raw)
                    if ch is None:
                        try:
                            ch = raw.decode()
                        except UnicodeDecodeError:  # not a frame python-can would read
                            self.bad_datagrams += 1
                            continue
                        if len(self._channels) < 64:
                            self._channels[raw] = ch
                m = _new_message(can.Message)
                m.timestamp = stamp
                m.arbitration_id = aid
                m.is_extended_id = ext == 1
                m.is_remote_frame = m.is_error_frame = m.is_fd = m.bitrate_switch = False
                m.error_state_indicator = False
                m.is_rx = True
                m.channel = ch
                m.dlc = dlc
                m.data = bytearray(self._rx.data(k, at, dlc))
                return m, False
            if v == FOREIGN:
                self.foreign_sources += 1
                continue
            if v == OWN:  # our own frame (no kernel filter here)
                self.own_dropped += 1
                continue
            msg = self._decode(self._rx.raw(k), stamp)
            if msg is not None:
                return msg, False

    def _wait(self, timeout, deadline):
        """Nothing was waiting: wait on the socket until ``timeout`` (None: for ever) from the
        first wait. Returns (False, _) when the time is up, else (True, the deadline)."""
        if timeout is not None and timeout <= 0.0:
            return False, deadline
        if deadline is None and timeout is not None:
            deadline = time.perf_counter() + timeout
        rem = None if deadline is None else deadline - time.perf_counter()
        if rem is not None and rem <= 0.0:
            return False, deadline
        try:
            select.select([self._sock], [], [], rem)
        except OSError as exc:
            raise can.CanOperationError(f"Failed to wait for IP/UDP socket: {exc}") from exc
        return True, deadline

    def _decode(self, raw: bytes, stamp: float):
        """A datagram the compiled parser left to python-can's rules (another writer's map, an
        FD, remote or error frame): msgpack and ``Message(check=True)``; None to skip it."""
        try:
            d = msgpack.unpackb(raw, raw=False)
            d["timestamp"] = stamp
            msg = can.Message(check=True, **d)  # python-can's own validation (its bus rejects the rest)
        except Exception:  # not a valid python-can frame (another program on the group): skip it
            self.bad_datagrams += 1
            return None
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            return None
        return msg

    def _recv_each(self, timeout):
        """One ``recvmsg`` a datagram (no recvmmsg here)."""
        sock, own_port = self._sock, self._own_port
        deadline = None
        while True:
            try:
                raw, anc, _flags, (src, _port) = sock.recvmsg(self._max, self._anc, socket.MSG_DONTWAIT)
            except BlockingIOError:
                waited, deadline = self._wait(timeout, deadline)
                if not waited:
                    return None, False
                continue
            except OSError as exc:
                raise can.CanOperationError(f"Failed to receive from IP/UDP socket: {exc}") from exc
            stamp = None
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET:
                    if kind == SO_TIMESTAMPNS and len(data) >= 16:
                        sec, ns = _TIMESPEC.unpack_from(data)
                        stamp = sec + ns * 1e-9
                    elif kind == SO_RXQ_OVFL and len(data) >= 4:
                        self.rx_overflow = _U32.unpack_from(data)[0]  # the socket's running count
            if src != self._last_src:
                if ipaddress.ip_address(src) not in self._net:
                    self.foreign_sources += 1
                    continue
                self._last_src = src
            if _port == own_port and src == self._own_addr:  # our own frame (no kernel filter here)
                self.own_dropped += 1
                continue
            msg = self._decode(raw, time.time() if stamp is None else stamp)
            if msg is not None:
                return msg, False

    def shutdown(self) -> None:
        try:
            if not self._tx_shared:
                self._tx.close()
        finally:
            super().shutdown()

    _tx_shared = False  # sending from another bus's socket (share_sender): that bus closes it
