"""The emulated drives' frames in batches, compiled: what :class:`~footfall.sim_backends.
can_emulator.Emulator` does with a lean udp bus's parsed datagrams (``LeanUdpMulticastBus.
take_rows``) instead of one ``can.Message`` a frame, and the arrays its replies and sensor frames
are queued from (:class:`footfall.hal.can.udp_wire.SendGroup`).

:func:`take` keeps the per-frame rules of ``Emulator._handle`` / ``_reject`` (the order of the
reject reasons included) for the datagrams the compiled parser read; what it cannot decide (a
GENERAL datagram: python-can's general rules) and enter / exit / zero frames (device state the
emulator changes) go back to the caller as entries, in arrival order.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from footfall.hal.can.udp_wire import AID, DATA_AT, DLC, EXT, FAST, FOREIGN, OWN, SLOT, VERDICT

# take()'s entries: a command (taken), the three special frames, a row for the general path
COMMAND, ENTER, EXIT, ZERO, GENERAL_ROW = 0, 1, 2, 3, 4
SPECIAL_NAMES = {ENTER: "enter", EXIT: "exit", ZERO: "zero"}
# take()'s counters
N_COMMANDS, N_FOREIGN, N_OWN, REJ_EXTENDED, REJ_WRONG_LENGTH, REJ_UNKNOWN_ID, REJ_DEVICE = range(7)
N_COUNTS = 7
REJECTS = ((REJ_EXTENDED, "extended"), (REJ_WRONG_LENGTH, "wrong_length"), (REJ_UNKNOWN_ID, "unknown_id"),
           (REJ_DEVICE, "device_traffic"))


@njit(cache=True)
def take(out, mem, slots0, k0, n, cmd_map, device_id, rows, got, last_wall, now, res_j, res_kind, counts) -> int:
    """Rows ``k0 .. n - 1`` of a receiver's ``out`` (datagrams in ``mem``, slots from ``slots0``)
    on one bus: ``cmd_map[id]`` the joint commanded by a standard id (-1: none), ``device_id[id]``
    the devices' own ids. A command's payload goes to ``rows[j]`` (``got[j]``, ``last_wall[j] =
    now``); returns the number of entries (``res_j``, ``res_kind``): COMMAND (joint), ENTER /
    EXIT / ZERO (joint), GENERAL_ROW (row index). ``counts`` (N_COUNTS) is added to."""
    m = 0
    for k in range(k0, n):
        r = out[k]
        v = r[VERDICT]
        if v == FOREIGN:
            counts[N_FOREIGN] += 1
            continue
        if v == OWN:
            counts[N_OWN] += 1
            continue
        if v != FAST:
            res_j[m], res_kind[m] = k, GENERAL_ROW
            m += 1
            continue
        aid = r[AID]
        if r[EXT]:
            counts[REJ_EXTENDED] += 1
            continue
        j = cmd_map[aid]
        if j < 0:
            counts[REJ_DEVICE if device_id[aid] else REJ_UNKNOWN_ID] += 1
            continue
        if r[DLC] != 8:
            counts[REJ_WRONG_LENGTH] += 1
            continue
        at = slots0 + k * SLOT + r[DATA_AT]
        special = True
        for q in range(7):
            if mem[at + q] != 0xFF:
                special = False
                break
        last = mem[at + 7]
        if special and 0xFC <= last <= 0xFE:
            res_j[m], res_kind[m] = j, ENTER + (last - 0xFC)
            m += 1
            continue
        for q in range(8):
            rows[j, q] = mem[at + q]
        got[j] = True
        last_wall[j] = now
        counts[N_COMMANDS] += 1
        res_j[m], res_kind[m] = j, COMMAND
        m += 1
    return m


class BatchBuses:
    """An emulator's lookups and scratch for :func:`take` and its send group."""

    def __init__(self, cfg, buses, group):
        nb = len(buses)
        self.buses, self.group = buses, group
        self.cmd_map = np.full((nb, 0x800), -1, dtype=np.int64)
        for j in range(len(cfg.motor_id)):
            self.cmd_map[int(cfg.bus_of_joint[j]), int(cfg.motor_id[j])] = j
        self.device_id = np.zeros(0x800, dtype=np.bool_)
        self.depth = max(bus.batch_receiver.depth for bus in buses)
        self.res_j = np.zeros(self.depth, dtype=np.int64)
        self.res_kind = np.zeros(self.depth, dtype=np.int64)
        self.counts = np.zeros(N_COUNTS, dtype=np.int64)
        # the frames to queue: replies (row j = joint j) and the sensor nodes' (row k = k-th frame)
        n = len(cfg.motor_id)
        self.bus_of_joint = np.asarray(cfg.bus_of_joint, dtype=np.int64)
        self.reply_aid = np.full(n, cfg.master_id, dtype=np.int64)
        self.sel = np.zeros(max(4 * n, 64), dtype=np.int64)
        self.sens_bus = np.zeros(16, dtype=np.int64)
        self.sens_aid = np.zeros(16, dtype=np.int64)
        self.sens_len = np.zeros(16, dtype=np.int64)
        self.sens_data = np.zeros((16, 8), dtype=np.uint8)
        self.sens_sel = np.arange(16, dtype=np.int64)


def warm_up() -> None:
    """Compile (or load) :func:`take` now, not when the first frame comes."""
    out = np.zeros((2, 9), dtype=np.int64)
    take(out, np.zeros(SLOT, dtype=np.uint8), 0, 0, 0, np.full(0x800, -1, dtype=np.int64),
         np.zeros(0x800, dtype=np.bool_), np.zeros((1, 8), dtype=np.uint8), np.zeros(1, dtype=np.bool_),
         np.zeros(1), 0.0, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(N_COUNTS, dtype=np.int64))
