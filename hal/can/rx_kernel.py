"""The bus manager's rules for the frames it receives, compiled, over rows of frames.

:func:`handle` is the one implementation of what :class:`footfall.hal.can.bus.BusManager` does
with a received frame: count it (``rx``, its bits on the wire), sort it (a reply, our own command
looped back, another commander's command, a sensor node's frame, something malformed or unknown)
and decode it (a reply's payload to its joint's row, an IMU or load-cell value). Its input is
rows in the layout of :func:`footfall.hal.can.udp_wire.parse_batch` (columns ``AID``, ``EXT``,
``DLC``, ``DATA_AT``, ``VERDICT``; the payload at ``mem[slots0 + k * SLOT + DATA_AT]``): a lean
udp bus's datagrams as the compiled parser left them, or :class:`Rows` filled from python-can
``Message`` objects (any other bus). The scalar decoders of :mod:`footfall.hal.can.nodes` are the
reference for the sensor values.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import nodes
from .mit_kernel import unpack_replies
from .bits import NOMINAL_BITS, NOMINAL_BITS_EXT, WORST_BITS, WORST_BITS_EXT
from .udp_wire import AID, CHAN_AT, CTRL, DATA_AT, DLC, EXT, FAST, FOREIGN, HDR, OWN, SLOT, VERDICT, parse_batch

REMOTE_OR_ERROR = 4  # a row verdict of Rows only: a remote or error frame (DLC: its dlc)

# a bus's counters (row b of the manager's counter array; the kernel adds to them)
(C_RX, C_BITS_NOM, C_BITS_WORST, C_MALFORMED, C_UNKNOWN, C_FOREIGN, C_DUPLICATE, C_LATE, C_ECHOES,
 C_LAST_FOREIGN, C_LAST_DUPLICATE, C_FOREIGN_SRC, C_OWN) = range(13)
N_COUNTS = 13
# the manager's state flags (one int64 array)
S_N_GOT, S_N_CONFLICT, S_IMU_SEEN, S_IMU_STATUS, S_EVENTS, S_MISS_MAX, S_ERRORS = range(7)
N_STATE = 7  # S_EVENTS: foreign commands and duplicate replies so far; S_MISS_MAX: the longest
#              run of cycles without a reply; S_ERRORS: joints whose last reply carries an error
# sensor codes of a bus's sensor table: a leg 0..3 (load cell), or an IMU frame
NO_SENSOR, IMU_QUAT, IMU_GYRO, IMU_ACCEL = -1, 10, 11, 12
IMU_CODES = {"quat": IMU_QUAT, "gyro": IMU_GYRO, "accel": IMU_ACCEL}
# a bus's tables (``tables[b, T_...]``): motor id -> joint of a reply, id -> joint of a command,
# id -> sensor code
T_REPLY, T_CMD, T_SENSOR = range(3)
BUS = CHAN_AT  # the column of Rows that holds each frame's bus (python-can frames of several buses)

_BITS = np.array([NOMINAL_BITS, WORST_BITS, NOMINAL_BITS_EXT, WORST_BITS_EXT], dtype=np.int64)


@njit(cache=True)
def _i16(mem, at):
    v = np.int64(mem[at]) | (np.int64(mem[at + 1]) << 8)
    return v - 65536 if v >= 32768 else v


@njit(cache=True)
def handle(out, mem, slots0, k0, n, gathering, b0, bus_col, master_id, tables, reply_len, echo, echo_rows,
           echo_set, pending, got, conflict, rows, load, load_status, quat, gyro, accel, st, cnt, back,
           accounted) -> int:
    """Rows ``k0 .. n - 1``, each of bus ``b0`` (``bus_col`` -1) or of the bus in its column
    ``bus_col``; bus b's tables ``tables[b, T_REPLY][motor id]``, ``tables[b, T_CMD][id]`` (-> joint
    or -1), ``tables[b, T_SENSOR][id]`` (-> a leg or an IMU code), its counters ``cnt[b]``, its
    multicast echo ``echo[b]``. Returns how many GENERAL rows it left in ``back`` (indices, for
    python-can's general decoding). ``accounted[k]``: row k's bits were counted. ``st``: n_got,
    n_conflict, imu_seen, imu_status."""
    m = 0
    for k in range(k0, n):
        r = out[k]
        v = r[VERDICT]
        b = b0 if bus_col < 0 else r[bus_col]
        c = cnt[b]
        accounted[k] = 0
        if v == FOREIGN:
            c[C_FOREIGN_SRC] += 1
            continue
        if v == OWN:
            c[C_OWN] += 1
            continue
        if v != FAST and v != REMOTE_OR_ERROR:
            back[m] = k
            m += 1
            continue
        c[C_RX] += 1
        aid = r[AID]
        ext = r[EXT] != 0
        ln = r[DLC]
        d = ln if ln <= 8 else 8
        t = 2 if ext else 0
        if v == REMOTE_OR_ERROR or ext:
            c[C_BITS_NOM] += _BITS[t, d]
            c[C_BITS_WORST] += _BITS[t + 1, d]
            accounted[k] = 1
            if ext and v == FAST:
                c[C_UNKNOWN] += 1
            else:
                c[C_MALFORMED] += 1
            continue
        at = slots0 + k * SLOT + r[DATA_AT]
        if aid == master_id:
            c[C_BITS_NOM] += _BITS[0, d]
            c[C_BITS_WORST] += _BITS[1, d]
            accounted[k] = 1
            if ln == 0:
                c[C_MALFORMED] += 1
                continue
            j = tables[b, T_REPLY, mem[at]]
            if j < 0:
                c[C_UNKNOWN] += 1
                continue
            if ln != reply_len[j]:
                c[C_MALFORMED] += 1
                continue
            if pending[j] == 0:  # no request outstanding: a second device answers as this motor
                c[C_DUPLICATE] += 1
                st[S_EVENTS] += 1
                c[C_LAST_DUPLICATE] = mem[at]
                if gathering and got[j] and conflict[j] == 0:
                    conflict[j] = 1
                    st[S_N_CONFLICT] += 1
                continue
            pending[j] -= 1
            if not gathering:
                c[C_LATE] += 1
                continue
            if got[j]:  # the answers to this cycle's command and to a late one: keep the newer
                c[C_LATE] += 1
            else:
                got[j] = True
                st[S_N_GOT] += 1
            for q in range(ln):
                rows[j, q] = mem[at + q]
            continue
        j = tables[b, T_CMD, aid]
        if j >= 0:
            if echo[b] and echo_set[j] and ln == 8:
                same = True
                for q in range(8):
                    if mem[at + q] != echo_rows[j, q]:
                        same = False
                        break
                if same:  # our own frame, looped back by multicast: already accounted on send
                    echo_set[j] = 0
                    c[C_ECHOES] += 1
                    c[C_RX] -= 1
                    continue
            c[C_BITS_NOM] += _BITS[0, d]
            c[C_BITS_WORST] += _BITS[1, d]
            accounted[k] = 1
            c[C_FOREIGN] += 1
            st[S_EVENTS] += 1
            c[C_LAST_FOREIGN] = aid
            continue
        c[C_BITS_NOM] += _BITS[0, d]
        c[C_BITS_WORST] += _BITS[1, d]
        accounted[k] = 1
        s = tables[b, T_SENSOR, aid]
        if s == NO_SENSOR:
            c[C_UNKNOWN] += 1
            continue
        if s < IMU_QUAT:  # a load cell: force int16 0.1 N, counter, status
            if ln != nodes.LOADCELL_DLC:
                c[C_MALFORMED] += 1
                continue
            load[s] = _i16(mem, at) * nodes.FORCE_SCALE
            load_status[s] = mem[at + 3]
            continue
        if ln != nodes.IMU_DLC:
            c[C_MALFORMED] += 1
            continue
        st[S_IMU_SEEN] += 1
        if s == IMU_QUAT:
            for q in range(4):
                quat[q] = _i16(mem, at + 2 * q) * nodes.QUAT_SCALE
            nrm = np.sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3])
            if nrm > 0.5:
                for q in range(4):
                    quat[q] /= nrm
        else:
            vec = gyro if s == IMU_GYRO else accel
            scale = nodes.GYRO_SCALE if s == IMU_GYRO else nodes.ACCEL_SCALE
            for q in range(3):
                vec[q] = _i16(mem, at + 2 * q) * scale
            st[S_IMU_STATUS] = mem[at + 7]
    return m


@njit(cache=True)
def handle_datagrams(n, depth, net, mask, own_ip, own_port, out, mem, gathering, b0, master_id, tables, reply_len,
                     echo, echo_rows, echo_set, pending, got, conflict, rows, load, load_status, quat, gyro, accel,
                     st, cnt, back, accounted) -> int:
    """:func:`udp_wire.parse_batch` of the ``n`` datagrams a receiver's ``recvmmsg`` left in
    ``mem``, then :func:`handle` of them as bus ``b0``'s: one compiled call a drain."""
    parse_batch(n, depth, mem, out, net, mask, own_ip, own_port)
    return handle(out, mem, depth * (HDR + 16 + CTRL), 0, n, gathering, b0, -1, master_id, tables, reply_len, echo,
                  echo_rows, echo_set, pending, got, conflict, rows, load, load_status, quat, gyro, accel, st, cnt,
                  back, accounted)


@njit(cache=True)
def finish(rows, lo, full, span, temp_offset, got, conflict, expected, has_temp, direction, offset, pm, vm, tm,
           temp, err, q, dq, tau, temperature, error, miss_run, miss, st) -> int:
    """The end of a gather: the runs of missed replies (``miss[j]``: expected, not got), then the
    replies got (and not answered twice: ``conflict``) decoded into joint space. Returns the
    number missed; ``st[S_MISS_MAX]``, ``st[S_ERRORS]`` updated."""
    n = got.shape[0]
    nmiss = 0
    longest = 0
    for j in range(n):
        miss[j] = False
        if got[j]:
            miss_run[j] = 0
        elif expected[j]:
            miss[j] = True
            miss_run[j] += 1
            nmiss += 1
        if miss_run[j] > longest:
            longest = miss_run[j]
    st[S_MISS_MAX] = longest
    if st[S_N_GOT] > 0:
        unpack_replies(rows, lo, full, span, pm, vm, tm, temp, err, temp_offset)
        for j in range(n):
            if got[j] and conflict[j] == 0:
                q[j] = direction[j] * pm[j] + offset[j]
                dq[j] = direction[j] * vm[j]
                tau[j] = direction[j] * tm[j]
                if has_temp[j]:
                    temperature[j] = temp[j]
                    error[j] = err[j]
    e = 0
    for j in range(n):
        if error[j] != 0:
            e += 1
    st[S_ERRORS] = e
    return nmiss


class Rows:
    """python-can ``Message`` objects as :func:`handle`'s rows (payloads, 8 bytes at most, kept)."""

    def __init__(self, depth: int = 64):
        self.depth = depth
        self.out = np.zeros((depth, 9), dtype=np.int64)
        self.mem = np.zeros(depth * SLOT, dtype=np.uint8)
        self.mv = memoryview(self.mem)
        self.msgs: list = [None] * depth
        self.n = 0

    def add(self, msg, bus: int) -> bool:
        """Add one frame of bus ``bus``; False when the rows are full (handle them, then :meth:`clear`)."""
        k = self.n
        r = self.out[k]
        data = msg.data
        ln = len(data)
        r[BUS] = bus
        r[AID] = msg.arbitration_id
        r[EXT] = msg.is_extended_id
        if msg.is_remote_frame or msg.is_error_frame:
            r[VERDICT], r[DLC] = REMOTE_OR_ERROR, msg.dlc
        else:
            r[VERDICT], r[DLC] = FAST, ln
            o = k * SLOT
            w = ln if ln <= 8 else 8
            self.mv[o:o + w] = data[:w]
        self.msgs[k] = msg
        self.n = k + 1
        return self.n < self.depth

    def clear(self) -> None:
        self.n = 0


def warm_up() -> None:
    """Compile (or load) the kernels now, not when the first frame comes (the argument types as
    :class:`footfall.hal.can.bus.BusManager` passes them)."""
    r = Rows(2)
    z8, zb = np.zeros(12, dtype=np.uint8), np.zeros(12, dtype=np.bool_)
    handle(r.out, r.mem, 0, 0, 0, True, 0, BUS, 0, np.full((1, 3, 0x800), -1, dtype=np.int64),
           np.zeros(12, dtype=np.int64), np.zeros(1, dtype=np.uint8), np.zeros((12, 8), dtype=np.uint8), z8.copy(),
           z8.copy(), zb, z8.copy(), np.zeros((12, 8), dtype=np.uint8), np.zeros(4), np.zeros(4, dtype=np.int32),
           np.zeros(4), np.zeros(3), np.zeros(3), np.zeros(N_STATE, dtype=np.int64),
           np.zeros((1, N_COUNTS), dtype=np.int64), np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.uint8))
    handle_datagrams(0, 1, 0, 0, 0, 0, np.zeros((2, 9), dtype=np.int64), np.zeros(HDR + 16 + CTRL + SLOT, dtype=np.uint8),
                     True, 0, 0, np.full((1, 3, 0x800), -1, dtype=np.int64), np.zeros(12, dtype=np.int64),
                     np.zeros(1, dtype=np.uint8), np.zeros((12, 8), dtype=np.uint8), z8.copy(), z8.copy(), zb, z8.copy(),
                     np.zeros((12, 8), dtype=np.uint8), np.zeros(4), np.zeros(4, dtype=np.int32), np.zeros(4),
                     np.zeros(3), np.zeros(3), np.zeros(N_STATE, dtype=np.int64), np.zeros((1, N_COUNTS), dtype=np.int64),
                     np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.uint8))
    f32, f64 = np.zeros((3, 12), dtype=np.float32), np.zeros(12)
    finish(np.zeros((12, 8), dtype=np.uint8), f32, np.ones((3, 1), dtype=np.float32), f32, 0.0, zb, z8.copy(), zb,
           zb, f64, f64, f64, f64, f64, f64, np.zeros(12, dtype=np.int32), f64, f64, f64, f64,
           np.zeros(12, dtype=np.int32), np.zeros(12, dtype=np.int64), zb.copy(), np.zeros(N_STATE, dtype=np.int64))
