"""python-can's ``udp_multicast`` datagrams, many per system call and without msgpack's dicts.

python-can sends each CAN frame as one msgpack map (``can.interfaces.udp_multicast.utils.
pack_message``): eleven keys in a fixed order. Reading one costs a ``recvmsg``, a msgpack
unpack into a dict and a checked ``can.Message`` (~20 us on this machine); sending one, the
dict, a ``packb`` and a ``sendto`` (~14 us). A 12-motor cycle moves ~29 of them.

- :class:`MmsgReceiver`: one ``recvmmsg`` takes every waiting datagram into preallocated
  buffers with its source address and the kernel's arrival stamp; a compiled parser
  (:func:`parse_batch`) reads the frames python-can itself writes (the exact key order and
  encodings of ``pack_message``) straight from the bytes, with python-can's validity rules for a
  classic frame. Anything else -- another writer's map, an FD, remote or error frame, a value
  out of range -- is marked for the caller's general path (msgpack and ``Message(check=True)``),
  so the fast path never accepts what python-can would refuse.
- :func:`pack_frame`: the bytes ``pack_message`` produces, byte for byte (tests hold it so),
  built from constant pieces.
- :class:`MmsgSender`: frames packed into slots, sent with one ``sendmmsg`` on :meth:`flush`.

Linux x86-64/aarch64 layouts (``struct mmsghdr`` 64 bytes); :func:`available` says whether the
calls exist here (elsewhere the lean bus keeps its one-datagram calls).
"""
from __future__ import annotations

import ctypes
import errno
import socket
import struct
import sys

import numpy as np
from numba import njit

SLOT = 2048  # bytes per datagram buffer (a python-can FD frame is < 300)
CTRL = 64  # control bytes per datagram: SO_TIMESTAMPNS (32) + SO_RXQ_OVFL (24)
HDR = 64  # sizeof(struct mmsghdr) on 64-bit Linux
_OFF_NAME, _OFF_NAMELEN, _OFF_IOV, _OFF_IOVLEN = 0, 8, 16, 24
_OFF_CTRL, _OFF_CTRLLEN, _OFF_LEN = 32, 40, 56
SOL_SOCKET = socket.SOL_SOCKET
SCM_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)

# parse_batch's verdict per datagram
FAST, GENERAL, FOREIGN, OWN = 0, 1, 2, 3

_libc = None


def _lib():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    return _libc


def available() -> bool:
    """Whether ``recvmmsg``/``sendmmsg`` can be called here (64-bit Linux libc)."""
    if ctypes.sizeof(ctypes.c_void_p) != 8 or not sys.platform.startswith("linux"):
        return False
    try:
        lib = _lib()
        return hasattr(lib, "recvmmsg") and hasattr(lib, "sendmmsg")
    except OSError:
        return False


def _headers(hdr: np.ndarray, slots: np.ndarray, names: np.ndarray | None, ctrl: np.ndarray | None,
             iov: np.ndarray | None = None):
    """Fill ``hdr`` (n struct mmsghdr as a uint8 array) to point at one iovec each (of ``iov``, a
    new array by default) over ``slots``' rows, and at ``names`` / ``ctrl`` rows; returns the
    iovecs (``[k, 1]``: datagram k's length)."""
    n = hdr.shape[0]
    if iov is None:
        iov = np.zeros((n, 2), dtype=np.uint64)  # struct iovec {base, len}
    iov[:, 0] = slots.ctypes.data + np.uint64(SLOT) * np.arange(n, dtype=np.uint64)
    iov[:, 1] = SLOT
    q = hdr.view(np.uint64)  # 8 words a header
    q[:, _OFF_IOV // 8] = iov.ctypes.data + np.uint64(16) * np.arange(n, dtype=np.uint64)
    q[:, _OFF_IOVLEN // 8] = 1
    if names is not None:
        q[:, _OFF_NAME // 8] = names.ctypes.data + np.uint64(16) * np.arange(n, dtype=np.uint64)
        hdr.view(np.uint32)[:, _OFF_NAMELEN // 4] = 16
    if ctrl is not None:
        q[:, _OFF_CTRL // 8] = ctrl.ctypes.data + np.uint64(CTRL) * np.arange(n, dtype=np.uint64)
        q[:, _OFF_CTRLLEN // 8] = CTRL
    return iov


# ------------------------------------------------------------------------------ parsing
_KEY_NAMES = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
              "channel", "dlc", "data", "is_fd", "bitrate_switch", "error_state_indicator")
_KEYS = np.zeros((len(_KEY_NAMES), 24), dtype=np.uint8)  # row k: [length, bytes of key k]
for _k, _name in enumerate(_KEY_NAMES):
    _KEYS[_k, 0] = len(_name)
    _KEYS[_k, 1:1 + len(_name)] = np.frombuffer(_name.encode(), dtype=np.uint8)
# one row of parse_batch's output per datagram (the row after the last: the overflow count)
AID, EXT, DLC, DATA_AT, CHAN_AT, CHAN_LEN, SIZE, STAMP_NS, VERDICT = range(9)


@njit(cache=True)
def _le(b, at, n):
    """The little-endian unsigned integer of b[at:at + n]."""
    v = np.int64(0)
    for q in range(n):
        v |= np.int64(b[at + q]) << (8 * q)
    return v


@njit(cache=True)
def _uint(b, i, end):
    """A msgpack unsigned int at b[i]: (value, next index), or (-1, i) when it is not one."""
    if i >= end:
        return np.int64(-1), i
    t = b[i]
    if t < 0x80:
        return np.int64(t), i + 1
    if t == 0xCC and i + 2 <= end:
        return np.int64(b[i + 1]), i + 2
    if t == 0xCD and i + 3 <= end:
        return (np.int64(b[i + 1]) << 8) | np.int64(b[i + 2]), i + 3
    if t == 0xCE and i + 5 <= end:
        v = np.int64(0)
        for k in range(1, 5):
            v = (v << 8) | np.int64(b[i + k])
        return v, i + 5
    return np.int64(-1), i


@njit(cache=True)
def _key(b, i, end, k):
    """Index after the fixstr of key ``k`` at b[i], or -1."""
    n = np.int64(_KEYS[k, 0])
    if i < 0 or i + 1 + n > end or b[i] != 0xA0 + n:
        return -1
    for q in range(n):
        if b[i + 1 + q] != _KEYS[k, 1 + q]:
            return -1
    return i + 1 + n


@njit(cache=True)
def _false(b, i, end, k):
    """Index after ``key k: False`` at b[i], or -1."""
    i = _key(b, i, end, k)
    if i < 0 or i >= end or b[i] != 0xC2:
        return -1
    return i + 1


@njit(cache=True)
def _parse(b, end, out):
    """One python-can classic frame at b[:end] into ``out`` (AID .. CHAN_LEN); True when it is
    exactly pack_message's layout and a valid classic frame by python-can's rules."""
    if end < 1 or b[0] != 0x8B:  # fixmap of 11
        return False
    i = _key(b, 1, end, 0)  # timestamp: a float64 (its value is replaced by the arrival)
    if i < 0 or i + 9 > end or b[i] != 0xCB:
        return False
    i = _key(b, i + 9, end, 1)
    if i < 0:
        return False
    aid, i = _uint(b, i, end)
    if aid < 0:
        return False
    i = _key(b, i, end, 2)
    if i < 0 or i >= end or (b[i] != 0xC2 and b[i] != 0xC3):
        return False
    ext = b[i] == 0xC3
    if aid >= (0x20000000 if ext else 0x800):
        return False
    i = _false(b, i + 1, end, 3)  # is_remote_frame
    i = _false(b, i, end, 4)  # is_error_frame
    i = _key(b, i, end, 5)  # channel: nil or a str (fixstr / str8)
    if i < 0 or i >= end:
        return False
    t = np.int64(b[i])
    if t == 0xC0:
        chan_at, chan_len, i = -1, 0, i + 1
    elif 0xA0 <= t <= 0xBF:
        chan_at, chan_len = i + 1, t - 0xA0
        i += 1 + chan_len
    elif t == 0xD9 and i + 2 <= end:
        chan_at, chan_len = i + 2, np.int64(b[i + 1])
        i += 2 + chan_len
    else:
        return False
    i = _key(b, i, end, 6)  # dlc
    if i < 0:
        return False
    dlc, i = _uint(b, i, end)
    if dlc < 0 or dlc > 8:
        return False
    i = _key(b, i, end, 7)  # data: bin8 of dlc bytes
    if i < 0 or i + 2 > end or b[i] != 0xC4 or b[i + 1] != dlc:
        return False
    data_at = i + 2
    i = _false(b, data_at + dlc, end, 8)  # is_fd
    i = _false(b, i, end, 9)  # bitrate_switch
    i = _false(b, i, end, 10)  # error_state_indicator
    if i != end:
        return False
    out[AID], out[EXT], out[DLC], out[DATA_AT], out[CHAN_AT], out[CHAN_LEN] = aid, ext, dlc, data_at, chan_at, chan_len
    return True


@njit(cache=True)
def parse_batch(n, depth, mem, out, net, mask, own_ip, own_port):
    """Read the ``n`` datagrams a recvmmsg left in ``mem`` (:class:`MmsgReceiver`'s layout:
    ``depth`` headers, source addresses, control buffers, then the datagrams): per datagram a row
    of ``out``: its VERDICT (FAST: AID .. CHAN_LEN hold the frame; GENERAL: for the caller's
    msgpack path; FOREIGN: a source outside ``net``/``mask``; OWN: sent from
    ``own_ip:own_port``), its SIZE and the kernel's arrival stamp (STAMP_NS, 0: none); row
    ``depth`` column 0: the socket's last SO_RXQ_OVFL count (-1: none seen). Resets the headers'
    lengths for the next call."""
    names0 = depth * HDR
    ctrl0 = names0 + depth * 16
    slots0 = ctrl0 + depth * CTRL
    for k in range(n):
        h = k * HDR
        row = out[k]
        size = _le(mem, h + _OFF_LEN, 4)
        clen = _le(mem, h + _OFF_CTRLLEN, 8)
        row[STAMP_NS] = 0
        c = ctrl0 + k * CTRL
        at = 0
        while at + 16 <= clen:  # struct cmsghdr {size_t len; int level; int type}, data at +16
            ln = _le(mem, c + at, 8)
            if ln < 16 or at + ln > clen:
                break
            level = _le(mem, c + at + 8, 4)
            kind = _le(mem, c + at + 12, 4)
            if level == SOL_SOCKET and kind == SCM_TIMESTAMPNS and ln >= 32:
                row[STAMP_NS] = _le(mem, c + at + 16, 8) * 1000000000 + _le(mem, c + at + 24, 8)
            elif level == SOL_SOCKET and kind == SO_RXQ_OVFL and ln >= 20:
                out[depth, 0] = _le(mem, c + at + 16, 4)
            at += (ln + 7) & ~7
        a = names0 + 16 * k  # struct sockaddr_in: family, port (big-endian), address
        port = (np.int64(mem[a + 2]) << 8) | np.int64(mem[a + 3])
        src = ((np.int64(mem[a + 4]) << 24) | (np.int64(mem[a + 5]) << 16)
               | (np.int64(mem[a + 6]) << 8) | np.int64(mem[a + 7]))
        row[SIZE] = size
        s = slots0 + k * SLOT
        if (src & mask) != net:
            row[VERDICT] = FOREIGN
        elif src == own_ip and port == own_port:
            row[VERDICT] = OWN
        elif _parse(mem[s:s + SLOT], min(size, SLOT), row):
            row[VERDICT] = FAST
        else:
            row[VERDICT] = GENERAL
        # the kernel wrote the lengths it used: give the next call the whole buffers again
        for q in range(8):
            mem[h + _OFF_CTRLLEN + q] = (CTRL >> (8 * q)) & 0xFF
        mem[h + _OFF_NAMELEN] = 16
        mem[h + _OFF_NAMELEN + 1] = 0


class MmsgReceiver:
    """Every datagram waiting on ``sock``, one ``recvmmsg`` call, parsed (see :func:`parse_batch`).
    After :meth:`receive`, ``rows`` holds one list per datagram (``out``'s columns) and
    :meth:`data` / :meth:`raw` give its bytes."""

    def __init__(self, sock: socket.socket, net: int, mask: int, own_ip: int, own_port: int, depth: int = 64):
        self.sock, self.fd, self.depth = sock, sock.fileno(), depth
        self.mem = np.zeros(depth * (HDR + 16 + CTRL + SLOT), dtype=np.uint8)
        n0, c0 = depth * HDR, depth * (HDR + 16)
        self.slots0 = c0 + depth * CTRL
        hdr = self.mem[:n0].reshape(depth, HDR)
        self._iov = _headers(hdr, self.mem[self.slots0:].reshape(depth, SLOT),
                             self.mem[n0:c0].reshape(depth, 16), self.mem[c0:self.slots0].reshape(depth, CTRL))
        self._hdr_p = ctypes.c_void_p(self.mem.ctypes.data)
        self.mv = memoryview(self.mem)
        self.net, self.mask, self.own_ip, self.own_port = net, mask, own_ip, own_port
        self.out = np.zeros((depth + 1, 9), dtype=np.int64)
        self.out[depth, 0] = -1
        self._recvmmsg = _lib().recvmmsg
        self._recvmmsg.argtypes = (ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p)
        self._recvmmsg.restype = ctypes.c_int
        self._dontwait = socket.MSG_DONTWAIT
        self.n, self._rows = 0, []
        # compile (or load) the parser now: its first call takes seconds with the GIL held
        parse_batch(0, depth, self.mem, self.out, net, mask, own_ip, own_port)
        self.receive()

    def receive(self) -> int:
        """Take what is waiting (up to ``depth`` datagrams) without blocking; returns how many."""
        n = self._recvmmsg(self.fd, self._hdr_p, self.depth, self._dontwait, None)
        if n < 0:
            e = ctypes.get_errno()
            if e in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                n = 0
            else:
                raise OSError(e, f"recvmmsg: {errno.errorcode.get(e, e)}")
        if n:
            parse_batch(n, self.depth, self.mem, self.out, self.net, self.mask, self.own_ip, self.own_port)
            self.n, self._rows = n, None
        return n

    @property
    def rows(self) -> list:
        """The last batch's rows of ``out`` as lists (made when first asked for)."""
        if self._rows is None:
            self._rows = self.out[:self.n].tolist()
        return self._rows

    @property
    def overflow(self) -> int:
        """The socket's running count of datagrams dropped for a full buffer (-1: none seen)."""
        return int(self.out[self.depth, 0])

    def data(self, k: int, at: int, n: int) -> memoryview:
        o = self.slots0 + k * SLOT + at
        return self.mv[o:o + n]

    def raw(self, k: int) -> bytes:
        return self.data(k, 0, self.rows[k][SIZE]).tobytes()


# ------------------------------------------------------------------------------ packing
@njit(cache=True)
def _put_uint(buf, i, v):
    """msgpack's shortest unsigned int for v >= 0 at buf[i]; returns the index after it."""
    if v < 0x80:
        buf[i] = v
        return i + 1
    if v < 0x100:
        buf[i], buf[i + 1] = 0xCC, v
        return i + 2
    if v < 0x10000:
        w, t = 2, 0xCD
    elif v < 0x100000000:
        w, t = 4, 0xCE
    else:
        w, t = 8, 0xCF
    buf[i] = t
    for q in range(w):
        buf[i + 1 + q] = (v >> (8 * (w - 1 - q))) & 0xFF
    return i + 1 + w


@njit(cache=True)
def _put_key(buf, i, k):
    n = _KEYS[k, 0]
    buf[i] = 0xA0 + n
    for q in range(n):
        buf[i + 1 + q] = _KEYS[k, 1 + q]
    return i + 1 + n


@njit(cache=True)
def pack_into(buf, ts, aid, flags, chan, chan_n, dlc, data, n) -> int:
    """``pack_message``'s bytes for one frame into ``buf`` (``SLOT`` bytes); returns their length.
    ``flags``: bit 0 is_extended_id, 1 is_remote_frame, 2 is_error_frame, 3 is_fd, 4
    bitrate_switch, 5 error_state_indicator; ``chan[:chan_n]`` the channel's UTF-8 bytes
    (``chan_n`` -1: None); ``data[:n]`` the payload (n <= 255)."""
    buf[0] = 0x8B
    i = _put_key(buf, 1, 0)
    buf[i] = 0xCB
    bits = np.float64(ts).view(np.uint64)
    for q in range(8):
        buf[i + 1 + q] = (bits >> np.uint64(56 - 8 * q)) & np.uint64(0xFF)
    i = _put_uint(buf, _put_key(buf, i + 9, 1), aid)
    for k in range(3):  # is_extended_id, is_remote_frame, is_error_frame
        i = _put_key(buf, i, 2 + k)
        buf[i] = 0xC3 if (flags >> k) & 1 else 0xC2
        i += 1
    i = _put_key(buf, i, 5)
    if chan_n < 0:
        buf[i] = 0xC0
        i += 1
    else:
        if chan_n < 32:
            buf[i] = 0xA0 + chan_n
            i += 1
        elif chan_n < 0x100:
            buf[i], buf[i + 1] = 0xD9, chan_n
            i += 2
        else:
            buf[i], buf[i + 1], buf[i + 2] = 0xDA, chan_n >> 8, chan_n & 0xFF
            i += 3
        for q in range(chan_n):
            buf[i + q] = chan[q]
        i += chan_n
    i = _put_uint(buf, _put_key(buf, i, 6), dlc)
    i = _put_key(buf, i, 7)
    buf[i], buf[i + 1] = 0xC4, n
    for q in range(n):
        buf[i + 2 + q] = data[q]
    i += 2 + n
    for k in range(3):  # is_fd, bitrate_switch, error_state_indicator
        i = _put_key(buf, i, 8 + k)
        buf[i] = 0xC3 if (flags >> (3 + k)) & 1 else 0xC2
        i += 1
    return i


_channel_bytes: dict = {}  # a channel name -> its UTF-8 bytes (a few names, encoded once)
_scratch = np.zeros(SLOT + 0x10000, dtype=np.uint8)


def channel_bytes(ch) -> tuple | None:
    """(UTF-8 bytes, length) of a channel name, (b"", -1) for None; None for anything else."""
    if ch is None:
        return b"", -1
    if type(ch) is not str:
        return None
    b = _channel_bytes.get(ch)
    if b is None:
        b = ch.encode()
        if len(_channel_bytes) < 256:
            _channel_bytes[ch] = b
    return (b, len(b)) if len(b) < 0x10000 else None


def pack_frame(msg) -> bytes | None:
    """``pack_message(msg)``'s bytes (:func:`pack_into`), or None where this packer does not cover
    the message (a non-int id or dlc, a negative one, a float-less timestamp, a channel not a str
    or None, data over 255 bytes): the caller then uses python-can's ``pack_message``."""
    ts, aid, dlc, data = msg.timestamp, msg.arbitration_id, msg.dlc, msg.data
    ch = channel_bytes(msg.channel)
    if (ch is None or type(ts) is not float or type(aid) is not int or type(dlc) is not int or aid < 0
            or dlc < 0 or aid >= 1 << 64 or dlc >= 1 << 64 or len(data) > 255):
        return None
    flags = (int(msg.is_extended_id is True) | int(msg.is_remote_frame is True) << 1
             | int(msg.is_error_frame is True) << 2 | int(msg.is_fd is True) << 3
             | int(msg.bitrate_switch is True) << 4 | int(msg.error_state_indicator is True) << 5)
    n = pack_into(_scratch, ts, aid, flags, ch[0], ch[1], dlc, bytes(data), len(data))
    return _scratch[:n].tobytes()


@njit(cache=True)
def queue_frames(slots, iov, queued, sel, m, bus, aid, payloads, lens, chan, chan_n) -> int:
    """Queue frames ``sel[:m]`` (standard ids, classic, time stamp 0.0): frame j goes on bus
    ``bus[j]`` with id ``aid[j]`` and payload ``payloads[j, :lens[j]]``, into that bus's next slot
    of ``slots``/``iov`` (:class:`SendGroup`'s buffers; ``chan[b, :chan_n[b]]`` its channel).
    Returns how many were queued: fewer than ``m`` when a bus's slots are full."""
    depth = slots.shape[1]
    for i in range(m):
        j = sel[i]
        b = bus[j]
        k = queued[b]
        if k >= depth:
            return i
        iov[b, k, 1] = pack_into(slots[b, k], 0.0, aid[j], 0, chan[b], chan_n[b], lens[j], payloads[j], lens[j])
        queued[b] = k + 1
    return m


class MmsgSender:
    """Datagrams to one address, queued into slots and sent with one ``sendmmsg``."""

    def __init__(self, sock: socket.socket, dest: tuple, depth: int = 64):
        self.sock, self.fd, self.depth, self.dest = sock, sock.fileno(), depth, dest
        self._name = np.zeros((1, 16), dtype=np.uint8)
        self._name[0, :16] = np.frombuffer(
            struct.pack("=H", socket.AF_INET) + struct.pack("!H4s8x", dest[1], socket.inet_aton(dest[0])),
            dtype=np.uint8)
        self._sendmmsg = _lib().sendmmsg
        self._sendmmsg.argtypes = (ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int)
        self._sendmmsg.restype = ctypes.c_int
        self.adopt(np.zeros((depth, SLOT), dtype=np.uint8), np.zeros((depth, 2), dtype=np.uint64),
                   np.zeros(1, dtype=np.int64))

    def adopt(self, slots: np.ndarray, iov: np.ndarray, count: np.ndarray) -> None:
        """Queue into these buffers from now on (``slots`` (depth, SLOT) uint8, ``iov`` (depth, 2)
        uint64, ``count`` a one-element int64 view: the number queued): a :class:`SendGroup`'s."""
        self.depth = slots.shape[0]
        self.slots, self._iov, self._count = slots, iov, count
        self.hdr = np.zeros((self.depth, HDR), dtype=np.uint8)
        _headers(self.hdr, self.slots, None, None, iov)
        q = self.hdr.view(np.uint64)
        q[:, _OFF_NAME // 8] = self._name.ctypes.data
        self.hdr.view(np.uint32)[:, _OFF_NAMELEN // 4] = 16
        self._base = self.slots.ctypes.data
        self._hdr_base = self.hdr.ctypes.data
        count[0] = 0

    @property
    def queued(self) -> int:
        return int(self._count[0])

    def put(self, data: bytes) -> None:
        """Queue one datagram (sent now if the slots are full)."""
        k = int(self._count[0])
        if k == self.depth:
            self.flush()
            k = 0
        n = len(data)
        ctypes.memmove(self._base + SLOT * k, data, n)
        self._iov[k, 1] = n
        self._count[0] = k + 1

    def flush(self) -> None:
        """Send every queued datagram (loops until the kernel took them all)."""
        done, n = 0, int(self._count[0])
        self._count[0] = 0
        while done < n:
            r = self._sendmmsg(self.fd, self._hdr_base + HDR * done, n - done, 0)
            if r < 0:
                e = ctypes.get_errno()
                if e == errno.EINTR:
                    continue
                raise OSError(e, f"sendmmsg: {errno.errorcode.get(e, e)}")
            done += r


class SendGroup:
    """The senders of several buses over one buffer, so that one compiled call
    (:func:`queue_frames`) queues a cycle's frames on all of them; :meth:`flush` sends each bus's
    with one ``sendmmsg``. ``channels``: each bus's channel name for the frames (None: none)."""

    def __init__(self, senders: list, channels: list):
        self.senders = senders
        nb, depth = len(senders), min(s.depth for s in senders)
        self.slots = np.zeros((nb, depth, SLOT), dtype=np.uint8)
        self.iov = np.zeros((nb, depth, 2), dtype=np.uint64)
        self.queued = np.zeros(nb, dtype=np.int64)
        for b, s in enumerate(senders):
            s.adopt(self.slots[b], self.iov[b], self.queued[b:b + 1])
        self.chan = np.zeros((nb, 256), dtype=np.uint8)
        self.chan_n = np.full(nb, -1, dtype=np.int64)
        for b, ch in enumerate(channels):
            c = channel_bytes(ch)
            if c is None or c[1] > 255:
                raise ValueError(f"channel {ch!r}: not a name of at most 255 bytes")
            if c[1] >= 0:
                self.chan[b, :c[1]] = np.frombuffer(c[0], dtype=np.uint8)
                self.chan_n[b] = c[1]
        queue_frames(self.slots, self.iov, self.queued, np.zeros(0, dtype=np.int64), 0, np.zeros(1, dtype=np.int64),
                     np.zeros(1, dtype=np.int64), np.zeros((1, 8), dtype=np.uint8), np.zeros(1, dtype=np.int64),
                     self.chan, self.chan_n)  # compiled (or loaded) now, not in a cycle

    def queue(self, sel: np.ndarray, m: int, bus: np.ndarray, aid: np.ndarray, payloads: np.ndarray,
              lens: np.ndarray) -> None:
        """Queue frames ``sel[:m]`` (see :func:`queue_frames`); a full bus is sent on the way."""
        done = 0
        while done < m:
            done += queue_frames(self.slots, self.iov, self.queued, sel[done:], m - done, bus, aid, payloads,
                                 lens, self.chan, self.chan_n)
            if done < m:
                self.flush()

    def flush(self) -> None:
        for b in np.flatnonzero(self.queued):
            self.senders[b].flush()
