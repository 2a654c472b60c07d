"""python-can's ``udp_multicast`` datagrams written without msgpack, many per system call.

- :func:`pack_into`: the bytes ``pack_message`` produces, byte for byte (tests hold it so),
  compiled, straight into a send slot; :func:`pack_frame` gives them for one ``can.Message``.
- :class:`MmsgSender`: datagrams to one group queued into slots, sent with one ``sendmmsg`` on
  :meth:`MmsgSender.flush`; :class:`SendGroup`: several buses' senders over one buffer, so that
  one compiled call (:func:`queue_frames`) queues a cycle's frames on all of them.

The reading side (``recvmmsg`` and the compiled parser) is :mod:`footfall.hal.can.udp_wire`.
"""
from __future__ import annotations

import ctypes
import errno
import socket
import struct

import numpy as np
from numba import njit

from .udp_wire import _KEYS, _OFF_NAME, _OFF_NAMELEN, HDR, SLOT, _headers, _lib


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


def warm_up() -> None:
    """Compile (or load) :func:`pack_into` for :func:`pack_frame`'s argument types now, not at a
    bus's first frame."""
    pack_into(_scratch, 0.0, 0, 0, b"", -1, 0, b"", 0)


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

    def adopt(self, slots: np.ndarray, iov: np.ndarray, count: np.ndarray, hdr: np.ndarray | None = None) -> None:
        """Queue into these buffers from now on (``slots`` (depth, SLOT) uint8, ``iov`` (depth, 2)
        uint64, ``count`` a one-element int64 view: the number queued, ``hdr`` (depth, HDR) uint8
        for the message headers): a :class:`SendGroup`'s."""
        self.depth = slots.shape[0]
        self.slots, self._iov, self._count = slots, iov, count
        self.hdr = np.zeros((self.depth, HDR), dtype=np.uint8) if hdr is None else hdr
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
        n = int(self._count[0])
        self._count[0] = 0
        send_all(self._sendmmsg, self.fd, self._hdr_base, n)


def send_all(sendmmsg, fd: int, headers: int, n: int) -> None:
    """``sendmmsg`` of the ``n`` message headers at address ``headers`` until the kernel took them all."""
    done = 0
    while done < n:
        r = sendmmsg(fd, headers + HDR * done, n - done, 0)
        if r < 0:
            e = ctypes.get_errno()
            if e == errno.EINTR:
                continue
            raise OSError(e, f"sendmmsg: {errno.errorcode.get(e, e)}")
        done += r


@njit(cache=True)
def _gather_headers(hdr, queued, out) -> int:
    """The queued headers of every bus (``hdr[b, :queued[b]]``) one after the other into ``out``."""
    k = 0
    for b in range(hdr.shape[0]):
        for i in range(queued[b]):
            out[k, :] = hdr[b, i, :]
            k += 1
    return k


class SendGroup:
    """The senders of several buses over one buffer, so that one compiled call
    (:func:`queue_frames`) queues a cycle's frames on all of them; :meth:`flush` sends them: with
    one ``sendmmsg`` in all where the senders share one socket (each header names its bus's
    group: ``LeanUdpMulticastBus.share_sender``), else one a bus. ``channels``: each bus's
    channel name for the frames (None: none)."""

    def __init__(self, senders: list, channels: list):
        self.senders = senders
        nb, depth = len(senders), min(s.depth for s in senders)
        self.slots = np.zeros((nb, depth, SLOT), dtype=np.uint8)
        self.iov = np.zeros((nb, depth, 2), dtype=np.uint64)
        self.queued = np.zeros(nb, dtype=np.int64)
        self.hdr = np.zeros((nb, depth, HDR), dtype=np.uint8)
        for b, s in enumerate(senders):
            s.adopt(self.slots[b], self.iov[b], self.queued[b:b + 1], self.hdr[b])
        fds = {s.fd for s in senders}
        self._fd = fds.pop() if len(fds) == 1 and len(senders) > 1 else None  # one socket for all
        self._staging = np.zeros((nb * depth, HDR), dtype=np.uint8)
        self._staging_p = self._staging.ctypes.data
        self._sendmmsg = senders[0]._sendmmsg
        _gather_headers(self.hdr, np.zeros(nb, dtype=np.int64), self._staging)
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
        if self._fd is None:
            for b in np.flatnonzero(self.queued):
                self.senders[b].flush()
            return
        n = _gather_headers(self.hdr, self.queued, self._staging)
        self.queued[:] = 0
        send_all(self._sendmmsg, self._fd, self._staging_p, n)
