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
- The sending side (compiled packing into ``sendmmsg`` slots) is :mod:`footfall.hal.can.udp_pack`.

Linux x86-64/aarch64 layouts (``struct mmsghdr`` 64 bytes); :func:`available` says whether the
calls exist here (elsewhere the lean bus keeps its one-datagram calls).
"""
from __future__ import annotations

import ctypes
import errno
import socket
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
        """Take what is waiting (up to ``depth`` datagrams) without blocking, parsed; returns how many."""
        n = self.receive_raw()
        if n:
            parse_batch(n, self.depth, self.mem, self.out, self.net, self.mask, self.own_ip, self.own_port)
        return n

    def receive_raw(self) -> int:
        """As :meth:`receive`, the datagrams left unparsed: the caller's compiled code calls
        :func:`parse_batch` (with this receiver's ``net``, ``mask``, ``own_ip``, ``own_port``)."""
        n = self._recvmmsg(self.fd, self._hdr_p, self.depth, self._dontwait, None)
        if n < 0:
            e = ctypes.get_errno()
            if e in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return 0
            raise OSError(e, f"recvmmsg: {errno.errorcode.get(e, e)}")
        if n:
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
