"""The recorder's ring: fixed-size records in shared memory, one writer and one reader process.

Layout of the shared memory (all little-endian):
- control (int64 x 8): write_seq, read_seq, closing, dropped, slow items put, ...
- slow items: 1024 int64, the ring's write_seq when slow item k was put at [k % 1024] (the
  reader never drains past a slow item it has not received yet, so the file keeps the order)
- name table: 1024 lengths (int64) and 1024 x 128 bytes: topic/state/kind names by id
- headers: n_slots rows of 9 int64: ``kind, stamp_ns, n_floats, a0..a4`` (the record
  kind's own integers, see ``footfall.hal.log.fields``) and the record's virtual payload offset
- payload: n_slots x 64 float64; a record's floats are one contiguous block (never split at
  the ring's end: the tail is skipped)

The producer (:class:`RingWriter`, on the control thread) copies a record's arrays into the
payload with one ``np.concatenate(..., out=...)``, packs its header with one ``struct`` call
and publishes it by advancing ``write_seq``; it never blocks unless told to. The consumer
(:class:`RingReader`, in the writer process) hands each record to a callback and advances
``read_seq``.
"""
from __future__ import annotations

import mmap
import os
import struct
import time

import numpy as np

HDR_W = 9  # int64 header columns: kind, stamp_ns, n_floats, a0..a4, payload offset (virtual)
CTRL_W = 8
C_WRITE, C_READ, C_CLOSING, C_DROPPED, C_SLOW_PUT = 0, 1, 2, 3, 4
SLOW_SLOTS = 1024  # ring sequence numbers of the latest slow items put (by item number mod this)
NAME_SLOTS, NAME_BYTES = 1024, 128
DEFAULT_SLOTS = 1 << 14  # ~2.7 s at six records per 1 kHz tick
DEFAULT_WIDTH = 1024  # most floats one record (or one log_tick) puts in the ring
FLOATS_PER_SLOT = 64  # payload ring size = n_slots * FLOATS_PER_SLOT floats

_HDR_BYTES = HDR_W * 8
_HDR1 = struct.Struct(f"<{HDR_W}q")
_HDR_STRUCTS: dict = {}
_concat = np.concatenate.__wrapped__ if hasattr(np.concatenate, '__wrapped__') else np.concatenate


def _hdr_struct(k: int) -> struct.Struct:
    st = _HDR_STRUCTS.get(k)
    if st is None:
        st = _HDR_STRUCTS[k] = struct.Struct(f"<{HDR_W * k}q")
    return st


def layout(n_slots: int):
    """Byte offsets (control, name lengths, names, headers, payload) and the total size."""
    off_ctrl = 0
    off_names_len = off_ctrl + (CTRL_W + SLOW_SLOTS) * 8
    off_names = off_names_len + NAME_SLOTS * 8
    off_hdr = off_names + NAME_SLOTS * NAME_BYTES
    off_pay = off_hdr + n_slots * HDR_W * 8
    size = off_pay + n_slots * FLOATS_PER_SLOT * 8
    return off_ctrl, off_names_len, off_names, off_hdr, off_pay, size


def _views(mm, n_slots: int):
    o_ctrl, o_nl, o_n, o_hdr, o_pay, _ = layout(n_slots)
    ctrl = np.frombuffer(mm, dtype=np.int64, count=CTRL_W + SLOW_SLOTS, offset=o_ctrl)
    names_len = np.frombuffer(mm, dtype=np.int64, count=NAME_SLOTS, offset=o_nl)
    names = np.frombuffer(mm, dtype=np.uint8, count=NAME_SLOTS * NAME_BYTES,
                          offset=o_n).reshape(NAME_SLOTS, NAME_BYTES)
    hdr = np.frombuffer(mm, dtype=np.int64, count=n_slots * HDR_W, offset=o_hdr).reshape(n_slots, HDR_W)
    pay = np.frombuffer(mm, dtype=np.float64, count=n_slots * FLOATS_PER_SLOT, offset=o_pay)
    return ctrl, names_len, names, hdr, pay


def create_memory(n_slots: int) -> int:
    """An anonymous shared-memory file big enough for the ring (its descriptor)."""
    size = layout(n_slots)[-1]
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("footfall-recorder")
    else:  # pragma: no cover - non-Linux
        import tempfile
        fd, tmp = tempfile.mkstemp(prefix="footfall-rec-")
        os.unlink(tmp)
    os.ftruncate(fd, size)
    return fd


class RingWriter:
    """The control thread's side: names, reservations, copies. ``alive()``: is the reader still
    there (a full ring is waited on only while it is and ``block`` is set). ``error``: raised
    when the name table is full."""

    def __init__(self, fd_mem: int, n_slots: int, width: int, block: bool, alive, error=RuntimeError):
        size = layout(n_slots)[-1]
        self._mm = mmap.mmap(fd_mem, size)
        touch = np.frombuffer(self._mm, dtype=np.uint8)
        touch[::mmap.PAGESIZE] = 0  # fault every page in now, not in the control loop
        del touch
        self.ctrl, self._names_len, self._names, self._hdr, self._pay = _views(self._mm, n_slots)
        self._o_hdr = layout(n_slots)[3]
        self._n, self.width, self._p = n_slots, width, n_slots * FLOATS_PER_SLOT
        self._name_ids: dict[str, int] = {}
        self.known_name = self._name_ids.get  # a name's id, None for one not yet given one (name_id gives it)
        self.seq = 0
        self.v = 0  # virtual payload offset of the next record
        self._block, self._alive, self._error = block, alive, error
        self.dropped = 0

    def name_id(self, name: str) -> int:
        i = self._name_ids.get(name)
        if i is None:
            i = len(self._name_ids)
            if i >= NAME_SLOTS:
                raise self._error("too many distinct topic/state names")
            b = name.encode()[:NAME_BYTES]
            self._names[i, :len(b)] = np.frombuffer(b, dtype=np.uint8)
            self._names_len[i] = len(b)
            self._name_ids[name] = i
        return i

    def _reserve(self, k: int, n: int):
        """Room for k records holding n floats: (seq, virtual offset), or None (dropped)."""
        N, P = self._n, self._p
        while True:
            seq, v = self.seq, self.v
            phys = v % P
            if phys + n > P:  # never split a block: skip the tail of the ring
                v += P - phys
            r = int(self.ctrl[C_READ])
            if seq + k - r <= N and (r == seq or v + n - int(self._hdr[r % N, 8]) <= P):
                return seq, v
            if not self._block or not self._alive():
                self.dropped += k
                self.ctrl[C_DROPPED] = self.dropped
                return None
            time.sleep(0.0005)

    def emit(self, headers: list, arrays, n: int) -> bool:
        """Copy ``arrays`` (n floats, n <= width) into the ring as the records ``headers``
        describe; False when they were dropped (the ring full)."""
        k = len(headers)
        got = self._reserve(k, n)
        if got is None:
            return False
        seq, v = got
        phys = v % self._p
        _concat(arrays, out=self._pay[phys:phys + n])
        s0 = seq % self._n
        if k == 1:
            _HDR1.pack_into(self._mm, self._o_hdr + s0 * _HDR_BYTES, *headers[0], v)
        else:
            rows = []
            for h in headers:
                rows.extend(h)
                rows.append(v)
                v += h[2]
            if s0 + k <= self._n:
                _hdr_struct(k).pack_into(self._mm, self._o_hdr + s0 * _HDR_BYTES, *rows)
            else:
                for i in range(k):
                    _HDR1.pack_into(self._mm, self._o_hdr + ((seq + i) % self._n) * _HDR_BYTES,
                                    *rows[i * HDR_W:(i + 1) * HDR_W])
        self.v = v + (n if k == 1 else 0)
        self.seq = seq = seq + k
        self.ctrl[C_WRITE] = seq
        return True

    # the ring's arrays, for a compiled copy (``tick_copy``) that publishes itself and moves
    # ``seq`` and ``v`` on
    @property
    def hdr(self):
        return self._hdr

    @property
    def pay(self):
        return self._pay

    def slow_put(self) -> int:
        """A slow item is put now: note its place (the write sequence number); returns it."""
        k = int(self.ctrl[C_SLOW_PUT])
        self.ctrl[CTRL_W + k % SLOW_SLOTS] = self.seq
        self.ctrl[C_SLOW_PUT] = k + 1
        return self.seq

    def close(self) -> None:
        self.ctrl = self._names_len = self._names = self._hdr = self._pay = None
        try:
            self._mm.close()
        except BufferError:  # pragma: no cover - a view still alive; GC will do it
            pass


class RingReader:
    """The writer process's side: ``drain(handle)`` calls ``handle(header, payload, name_of)``
    for every published record, in order, and frees its slot."""

    def __init__(self, fd_mem: int, n_slots: int):
        self._mm = mmap.mmap(fd_mem, layout(n_slots)[-1])
        self.ctrl, self._names_len, self._names, self._hdr, self._pay = _views(self._mm, n_slots)
        self._n, self._p = n_slots, n_slots * FLOATS_PER_SLOT
        self._cache: dict[int, str] = {}

    def name_of(self, i: int) -> str:
        s = self._cache.get(i)
        if s is None:
            s = self._cache[i] = bytes(self._names[i, :int(self._names_len[i])]).decode(errors="replace")
        return s

    @property
    def dropped(self) -> int:
        return int(self.ctrl[C_DROPPED])

    @property
    def read_seq(self) -> int:
        return int(self.ctrl[C_READ])

    def slow_gate(self, received: int) -> int | None:
        """The place of the first slow item put but not received yet (None: all received)."""
        if int(self.ctrl[C_SLOW_PUT]) <= received:
            return None
        return int(self.ctrl[CTRL_W + received % SLOW_SLOTS])

    def drain(self, handle, upto: int | None = None, limit: int | None = None) -> None:
        """Hand over every published record (or those before sequence number ``upto``, at most
        ``limit`` of them)."""
        r, wseq = int(self.ctrl[C_READ]), int(self.ctrl[C_WRITE])
        if upto is not None:
            wseq = min(wseq, upto)
        if limit is not None:
            wseq = min(wseq, r + limit)
        while r < wseq:
            hi = min(wseq, r + 512)
            for seq in range(r, hi):
                h = self._hdr[seq % self._n].copy()
                o = int(h[8]) % self._p
                handle(h, self._pay[o:o + int(h[2])].copy(), self.name_of)
            r = hi
            self.ctrl[C_READ] = r
