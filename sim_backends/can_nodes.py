"""The emulated CAN sensor nodes: the IMU node and the four load-cell nodes, one cycle's frames."""
from __future__ import annotations

import numpy as np
from numba import njit

from footfall.hal.can import nodes
from footfall.hal.can.udp_pack import queue_frames
from footfall.hal.can.udp_wire import SLOT
from footfall.hal.can.buses import frame
from footfall.hal.can.config import CanConfig
from footfall.hal.types import N_LEGS, SensorFrame


class SensorNodes:
    """What the sensor nodes send each device cycle: the IMU node one frame in turn (rate,
    acceleration, orientation, per ``cfg.imu_schedule``), each load-cell node its force, all
    with one rolling counter.

    The IMU node sends each rate as the mean since its last frame of that kind (a real IMU's
    decimation filter): an instantaneous sample every third cycle aliases the simulator's
    contact impulses into the accelerometer, several degrees of roll error in the EKF."""

    def __init__(self, cfg: CanConfig):
        self.cfg = cfg
        self._imu_msgs = {aid: frame(arbitration_id=aid, data=bytearray(nodes.IMU_DLC), is_extended_id=False)
                          for aid in cfg.imu_ids().values()}
        self._lc_msgs = [frame(arbitration_id=cfg.loadcell_id(leg), data=bytearray(nodes.LOADCELL_DLC),
                               is_extended_id=False) for leg in range(N_LEGS)]
        # every cycle's frames as rows (``pack``); the ids and buses are fixed but the IMU's
        self._sched = np.array([nodes.IMU_KINDS[k] for k in cfg.imu_schedule], dtype=np.int64)
        by_kind = {nodes.IMU_KINDS[k]: aid for k, aid in cfg.imu_ids().items()}
        self._imu_aid = np.array([by_kind.get(k, -1) for k in range(3)], dtype=np.int64)
        # rows of one table (one argument for the compiled pack_queue)
        self._table = np.array([[cfg.imu_bus] + [int(b) for b in cfg.loadcell_bus],
                                [0] + [cfg.loadcell_id(leg) for leg in range(N_LEGS)],
                                [nodes.IMU_DLC] + [nodes.LOADCELL_DLC] * N_LEGS], dtype=np.int64)
        self.bus, self.aid, self.lens = self._table
        self.sel = np.arange(1 + N_LEGS, dtype=np.int64)
        self._state = np.zeros(2, dtype=np.int64)  # the schedule's index, the rolling counter
        self._sums = np.zeros((2, 3))  # gyro, accel sums since their last frames
        self._ns = np.zeros(2, dtype=np.int64)
        self._data = np.zeros((1 + N_LEGS, 8), dtype=np.uint8)
        self.warm_up()

    def warm_up(self) -> None:
        """Compile (or load) :meth:`pack`'s kernel now, not at the first cycle (state untouched)."""
        z3 = np.zeros(3)
        _pack_cycle(self._state.copy(), self._sched, self._imu_aid, self._sums.copy(), self._ns.copy(),
                    np.array([0.0, 0.0, 0.0, 1.0]), z3, z3, np.zeros(N_LEGS), np.zeros((1 + N_LEGS, 8), np.uint8))
        nb = 1  # a send group's buffers, full: nothing is queued
        _pack_queue(self._state.copy(), self._sched, self._imu_aid, self._sums.copy(), self._ns.copy(),
                    np.array([0.0, 0.0, 0.0, 1.0]), z3, z3, np.zeros(N_LEGS), np.zeros((16, 8), np.uint8),
                    self._table.copy(), self.sel, np.zeros((nb, 1, SLOT), np.uint8), np.zeros((nb, 1, 2), np.uint64),
                    np.ones(nb, np.int64), np.zeros((nb, 256), np.uint8), np.zeros(nb, np.int64))

    def pack(self, f: SensorFrame, data: np.ndarray) -> int:
        """One cycle's frames from the sensor frame ``f`` in one compiled call (hal/can/nodes.py's
        layouts): payloads into ``data`` rows (IMU first, then the legs' load cells), their buses,
        ids and lengths in ``bus``, ``aid`` (row 0 set here: this cycle's IMU frame) and ``lens``.
        Returns the number of frames."""
        imu = f.imu
        self.aid[0] = _pack_cycle(self._state, self._sched, self._imu_aid, self._sums, self._ns,
                                  imu.orientation, imu.angular_velocity, imu.linear_acceleration,
                                  f.load_cells.values, data)
        return len(self.lens)

    def pack_queue(self, f: SensorFrame, data: np.ndarray, group) -> int:
        """:meth:`pack` and ``group.queue`` of every frame (a :class:`footfall.hal.can.udp_pack.SendGroup`)
        in one compiled call; returns how many were queued (fewer: a bus's slots were full)."""
        imu = f.imu
        return _pack_queue(self._state, self._sched, self._imu_aid, self._sums, self._ns, imu.orientation,
                           imu.angular_velocity, imu.linear_acceleration, f.load_cells.values, data, self._table,
                           self.sel, group.slots, group.iov, group.queued, group.chan, group.chan_n)

    def send(self, f: SensorFrame, send) -> None:
        """One cycle's frames from the sensor frame ``f``; ``send[b](msg)`` puts a frame on bus b."""
        for b, m in self.frames(f):
            send[b](m)

    def frames(self, f: SensorFrame):
        """One cycle's frames (:meth:`pack`) as (bus, frame) pairs, the frames reused."""
        data = self._data
        self.pack(f, data)
        m = self._imu_msgs[int(self.aid[0])]
        m.data[:] = data[0, :nodes.IMU_DLC].tobytes()
        yield int(self.bus[0]), m
        for leg in range(N_LEGS):
            m = self._lc_msgs[leg]
            m.data[:] = data[1 + leg, :nodes.LOADCELL_DLC].tobytes()
            yield int(self.bus[1 + leg]), m


@njit(cache=True)
def _i16(x: float) -> int:
    r = np.rint(x)
    if r < -32767.0:
        return -32767
    if r > 32767.0:
        return 32767
    return int(r)


@njit(cache=True)
def _put16(row, at: int, v: int) -> None:
    u = v & 0xFFFF
    row[at] = np.uint8(u & 0xFF)
    row[at + 1] = np.uint8(u >> 8)


@njit(cache=True)
def _pack_cycle(state, sched, imu_aid, sums, ns, quat, gyro, accel, loads, data) -> int:
    """One cycle of the sensor nodes (hal/can/nodes.py's packers, the IMU's decimation); returns
    the IMU frame's id. ``state``: schedule index, counter."""
    c = (state[1] + 1) & 0xFF
    state[1] = c
    kind = sched[state[0] % sched.shape[0]]
    state[0] += 1
    for i in range(3):
        sums[0, i] += gyro[i]
        sums[1, i] += accel[i]
    ns[0] += 1
    ns[1] += 1
    row = data[0]
    if kind == 0:  # IMU_QUAT
        for i in range(4):
            _put16(row, 2 * i, _i16(float(quat[i]) / (1.0 / 32767.0)))
    else:
        k = kind - 1  # IMU_GYRO 1 -> sums row 0, IMU_ACCEL 2 -> row 1
        scale = 0.001 if kind == 1 else 0.004
        for i in range(3):
            _put16(row, 2 * i, _i16((sums[k, i] / ns[k]) / scale))
            sums[k, i] = 0.0
        ns[k] = 0
        row[6] = np.uint8(c)
        row[7] = np.uint8(0)
    for leg in range(loads.shape[0]):
        r = data[1 + leg]
        raw = loads[leg] / 0.1
        status = 1 if abs(raw) > 32767 else 0
        _put16(r, 0, _i16(raw))
        r[2] = np.uint8(c)
        r[3] = np.uint8(status)
    return imu_aid[kind]


@njit(cache=True)
def _pack_queue(state, sched, imu_aid, sums, ns, quat, gyro, accel, loads, data, table, sel, slots, iov, queued,
                chan, chan_n) -> int:
    """:func:`_pack_cycle` then ``udp_pack.queue_frames`` of its frames (``table``: bus, id, length rows)."""
    table[1, 0] = _pack_cycle(state, sched, imu_aid, sums, ns, quat, gyro, accel, loads, data)
    return queue_frames(slots, iov, queued, sel, sel.shape[0], table[0], table[1], data, table[2], chan, chan_n)
