"""EtherCAT frames: the real layout, carried over UDP (EtherCAT's UDP encapsulation, port 0x88A4).

An EtherCAT frame is a 2-byte header followed by one or more datagrams (ETG.1000.4)::

    EtherCAT header (u16, little-endian)
        bits 0..10  length of the datagrams that follow [bytes]
        bit  11     reserved (0)
        bits 12..15 type: 1 = EtherCAT datagrams (DLPDU)
    datagram
        u8   cmd         NOP, APRD, APWR, APRW, FPRD, FPWR, FPRW, BRD, BWR, BRW, LRD, LWR, LRW, ARMW, FRMW
        u8   idx         chosen by the master, returned unchanged (matches replies to requests)
        u32  address     ADP (u16) + ADO (u16) for auto-increment / configured / broadcast
                         addressing, or a 32-bit logical address for LRD/LWR/LRW
        u16  len/flags   bits 0..10 data length, bits 11..13 reserved, bit 14 circulating,
                         bit 15 "more datagrams follow"
        u16  IRQ
        data[len]
        u16  WKC         working counter: every slave that executes the datagram adds to it

All multi-byte fields are little-endian. Over Ethernet the frame follows an Ethernet header with
EtherType 0x88A4; over UDP it is the UDP payload, sent to port 0x88A4 (34980).

The master's hot path uses :class:`CyclicFrame`: a preallocated frame whose datagram offsets are
fixed, so a cycle only patches the index bytes and the data with ``struct.pack_into``. The
general :func:`encode_frame`/:func:`decode_frame` are for the acyclic start-up traffic and tests.
"""
from __future__ import annotations

import enum
import errno
import select
import socket
import struct
import time
from dataclasses import dataclass

from footfall.hal.interface import HalError

ETHERCAT_ETHERTYPE = 0x88A4
ETHERCAT_UDP_PORT = 0x88A4  # 34980
FRAME_TYPE_DATAGRAMS = 1
HEADER_SIZE = 2
DATAGRAM_HEADER_SIZE = 10
WKC_SIZE = 2
DATAGRAM_OVERHEAD = DATAGRAM_HEADER_SIZE + WKC_SIZE
MAX_DATAGRAMS_LEN = 0x7FF  # 11-bit length field
MAX_FRAME = 1500  # Ethernet payload; a UDP-carried frame stays within it too
LEN_MASK = 0x07FF
FLAG_CIRCULATING = 0x4000
FLAG_MORE = 0x8000

_HDR = struct.Struct("<H")
_DG = struct.Struct("<BBHHHH")  # cmd, idx, adp, ado, len/flags, irq
_DG_LOG = struct.Struct("<BBIHH")  # cmd, idx, logical address, len/flags, irq
_U16 = struct.Struct("<H")


class Cmd(enum.IntEnum):
    NOP = 0
    APRD = 1  # auto-increment physical read
    APWR = 2
    APRW = 3
    FPRD = 4  # configured-address physical read
    FPWR = 5
    FPRW = 6
    BRD = 7  # broadcast read
    BWR = 8
    BRW = 9
    LRD = 10  # logical read
    LWR = 11
    LRW = 12
    ARMW = 13  # auto-increment read, multiple write
    FRMW = 14  # configured read, multiple write


LOGICAL_CMDS = frozenset((Cmd.LRD, Cmd.LWR, Cmd.LRW))
AUTO_INC_CMDS = frozenset((Cmd.APRD, Cmd.APWR, Cmd.APRW, Cmd.ARMW))
CONFIGURED_CMDS = frozenset((Cmd.FPRD, Cmd.FPWR, Cmd.FPRW, Cmd.FRMW))
BROADCAST_CMDS = frozenset((Cmd.BRD, Cmd.BWR, Cmd.BRW))


def auto_increment_address(position: int) -> int:
    """ADP for the slave at ``position`` (0-based) in auto-increment addressing: ``-position``."""
    return (-position) & 0xFFFF


@dataclass
class Datagram:
    cmd: int
    idx: int = 0
    adp: int = 0  # position / station address; low half of a logical address
    ado: int = 0  # register offset; high half of a logical address
    data: bytes = b""
    irq: int = 0
    wkc: int = 0
    circulating: bool = False
    length: int | None = None  # for reads: bytes to reserve when ``data`` is empty

    @property
    def logical(self) -> int:
        return self.adp | (self.ado << 16)

    @classmethod
    def logical_cmd(cls, cmd: int, address: int, data: bytes = b"", length: int | None = None,
                    idx: int = 0) -> "Datagram":
        return cls(cmd, idx, address & 0xFFFF, (address >> 16) & 0xFFFF, data, length=length)

    @property
    def size(self) -> int:
        return max(len(self.data), self.length or 0)


def encode_frame(datagrams: list[Datagram]) -> bytes:
    """EtherCAT header + datagrams, ``more follows`` set on all but the last."""
    body = bytearray()
    for i, d in enumerate(datagrams):
        n = d.size
        if n > LEN_MASK:
            raise ValueError(f"datagram data of {n} bytes exceeds the 11-bit length field")
        flags = n | (FLAG_MORE if i < len(datagrams) - 1 else 0) | (FLAG_CIRCULATING if d.circulating else 0)
        body += _DG.pack(int(d.cmd), d.idx & 0xFF, d.adp & 0xFFFF, d.ado & 0xFFFF, flags, d.irq & 0xFFFF)
        body += bytes(d.data).ljust(n, b"\0")
        body += _U16.pack(d.wkc & 0xFFFF)
    if len(body) > MAX_DATAGRAMS_LEN:
        raise ValueError(f"{len(body)} bytes of datagrams exceed one frame's 11-bit length")
    return _HDR.pack(len(body) | (FRAME_TYPE_DATAGRAMS << 12)) + bytes(body)


def decode_frame(buf) -> list[Datagram]:
    """Parse a frame; raises ``ValueError`` on a malformed one."""
    mv = memoryview(buf)
    if len(mv) < HEADER_SIZE:
        raise ValueError("frame shorter than the EtherCAT header")
    (h,) = _HDR.unpack_from(mv, 0)
    length, ftype = h & LEN_MASK, h >> 12
    if ftype != FRAME_TYPE_DATAGRAMS:
        raise ValueError(f"EtherCAT frame type {ftype}, expected 1 (datagrams)")
    if HEADER_SIZE + length > len(mv):
        raise ValueError(f"header says {length} bytes of datagrams, frame holds {len(mv) - HEADER_SIZE}")
    out, off, end = [], HEADER_SIZE, HEADER_SIZE + length
    while True:
        if off + DATAGRAM_OVERHEAD > end:
            raise ValueError(f"truncated datagram at byte {off}")
        cmd, idx, adp, ado, lf, irq = _DG.unpack_from(mv, off)
        n = lf & LEN_MASK
        doff = off + DATAGRAM_HEADER_SIZE
        if doff + n + WKC_SIZE > end:
            raise ValueError(f"datagram at byte {off} runs past the frame ({n} data bytes)")
        (wkc,) = _U16.unpack_from(mv, doff + n)
        out.append(Datagram(cmd, idx, adp, ado, bytes(mv[doff:doff + n]), irq, wkc,
                            bool(lf & FLAG_CIRCULATING)))
        off = doff + n + WKC_SIZE
        if not lf & FLAG_MORE:
            break
    return out


class CyclicFrame:
    """A preallocated frame with fixed datagram slots, for the cyclic exchange.

    ``data_offset[i]`` and ``wkc_offset[i]`` are byte offsets of datagram ``i``'s data and
    working counter in :attr:`buf`; :meth:`set_index` patches every datagram's index byte.
    """

    def __init__(self, datagrams: list[Datagram]):
        raw = encode_frame(datagrams)
        self.buf = bytearray(raw)
        self.size = len(raw)
        self.view = memoryview(self.buf)
        self.idx_offset, self.data_offset, self.wkc_offset = [], [], []
        off = HEADER_SIZE
        for d in datagrams:
            self.idx_offset.append(off + 1)
            self.data_offset.append(off + DATAGRAM_HEADER_SIZE)
            self.wkc_offset.append(off + DATAGRAM_HEADER_SIZE + d.size)
            off += DATAGRAM_OVERHEAD + d.size

    def set_index(self, idx: int) -> None:
        b = self.buf
        for o in self.idx_offset:
            b[o] = idx


# --------------------------------------------------------------------------- transport
class UdpTransport:
    """The master's end of EtherCAT-over-UDP: one datagram socket that talks to the segment only.

    ``send`` hands one frame to the segment; ``recv_into`` waits (up to ``timeout`` s) for the
    returning frame. A datagram from any other address than the segment's is not the segment's
    answer: it is dropped and counted (:attr:`foreign_frames`, :attr:`last_foreign`), and the
    master trips on it (a second sender on the segment). The socket is not connected, so such a
    datagram reaches it and is seen, not silently filtered by the kernel; ``IP_RECVERR`` still
    reports ICMP "port unreachable" (nobody serves the segment) as ``ConnectionRefusedError``:
    that is turned into a lost frame in the cycle and into a :class:`HalError` during start-up.
    """

    IP_RECVERR = getattr(socket, "IP_RECVERR", 11)  # Linux

    def __init__(self, host: str = "127.0.0.1", port: int = ETHERCAT_UDP_PORT):
        self.host, self.port = host, port
        self.url = f"udp://{host}:{port}"
        self.foreign_frames = 0
        self.last_foreign: tuple | None = None
        if not (isinstance(port, int) and 0 < port < 65536):
            raise HalError(f"EtherCAT transport {self.url} cannot be opened: the port must be 1..65535")
        try:
            info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
            self.peer = info[0][4]
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
            try:
                self.sock.setsockopt(socket.IPPROTO_IP, self.IP_RECVERR, 1)
            except OSError:  # pragma: no cover - not Linux: no refusal seen, frames time out
                pass
            # bind the address the segment is reached from (loopback stays loopback)
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                probe.connect(self.peer)
                local = probe.getsockname()[0]
            finally:
                probe.close()
            self.sock.bind((local, 0))
        except (OSError, OverflowError) as e:
            raise HalError(f"EtherCAT transport {self.url} cannot be opened: {e}") from None
        self.local = self.sock.getsockname()
        self.sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self.sock.fileno(), select.POLLIN)

    def send(self, data) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            self._clear_errors()  # counts as a lost frame at the receive end

    def _clear_errors(self) -> None:
        while True:
            try:
                self.sock.recvmsg(1, 1024, socket.MSG_ERRQUEUE)
            except OSError:
                return

    def _recv(self, buf) -> int:
        """One datagram from the segment, -2 for one from anywhere else (counted), BlockingIOError."""
        n, addr = self.sock.recvfrom_into(buf)
        if addr != self.peer:
            self.foreign_frames += 1
            self.last_foreign = addr
            return -2
        return n

    def recv_into(self, buf, timeout: float) -> int:
        """Bytes received into ``buf``; 0 on timeout, -1 when the far end refused (nobody there)."""
        deadline = None
        while True:
            try:
                n = self._recv(buf)
                if n >= 0:
                    return n
                continue  # a foreign datagram: keep waiting for the segment's
            except BlockingIOError:
                pass
            except ConnectionRefusedError:
                self._clear_errors()
                return -1
            if deadline is None:
                deadline = time.perf_counter() + max(0.0, timeout)
            rem = deadline - time.perf_counter()
            if rem <= 0 or not self._poll.poll(rem * 1000.0):
                return 0

    def drain(self) -> None:
        """Throw away any frames still queued (late replies); foreign ones are still counted."""
        buf = bytearray(MAX_FRAME)
        while True:
            try:
                self._recv(buf)
            except BlockingIOError:
                return
            except ConnectionRefusedError:
                self._clear_errors()
                return
            except OSError as e:  # pragma: no cover
                if e.errno in (errno.EAGAIN, errno.ECONNREFUSED):
                    return
                raise

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:  # pragma: no cover
            pass
