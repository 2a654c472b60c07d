"""The emulated drives' frames in batches, compiled: what :class:`~footfall.sim_backends.
can_emulator.Emulator` does with a lean udp bus's parsed datagrams (``LeanUdpMulticastBus.
take_rows``) instead of one ``can.Message`` a frame, and the arrays its replies and sensor frames
are queued from (:class:`footfall.hal.can.udp_pack.SendGroup`).

:func:`take` keeps the per-frame rules of ``Emulator._handle`` / ``_reject`` (the order of the
reject reasons included) for the datagrams the compiled parser read; what it cannot decide (a
GENERAL datagram: python-can's general rules) and enter / exit / zero frames (device state the
emulator changes) go back to the caller as entries, in arrival order.
"""
from __future__ import annotations

import time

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


UNKNOWN, DEVICE = -1, -2  # lookup's entries for an id no motor answers to: anyone's, the devices' own


@njit(cache=True)
def take(out, mem, slots0, k0, n, lookup, b, rows, got, last_wall, now, scratch) -> int:
    """Rows ``k0 .. n - 1`` of a receiver's ``out`` (datagrams in ``mem``, slots from ``slots0``)
    on bus ``b``: ``lookup[b, id]`` the joint commanded by a standard id, else UNKNOWN or DEVICE
    (the devices' own ids). A command's payload goes to ``rows[j]`` (``got[j]``, ``last_wall[j] =
    now``); returns the number of entries (``scratch[0]`` their joint or row, ``scratch[1]`` their
    kind): COMMAND (joint), ENTER / EXIT / ZERO (joint), GENERAL_ROW (row index). ``scratch[2,
    :N_COUNTS]`` (the counts) is added to. One scratch array and one lookup: each array argument
    costs a compiled call ~650 instructions."""
    res_j, res_kind, counts = scratch[0], scratch[1], scratch[2]
    cmd_map = lookup[b]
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
            counts[REJ_DEVICE if j == DEVICE else REJ_UNKNOWN_ID] += 1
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

    def __init__(self, cfg, buses, group, device_ids):
        nb = len(buses)
        self.buses, self.group = buses, group
        self.lookup = np.full((nb, 0x800), UNKNOWN, dtype=np.int64)
        for aid in device_ids:
            if 0 <= aid < 0x800:
                self.lookup[:, aid] = DEVICE
        for j in range(len(cfg.motor_id)):
            self.lookup[int(cfg.bus_of_joint[j]), int(cfg.motor_id[j])] = j
        self.depth = max(bus.batch_receiver.depth for bus in buses)
        self.scratch = np.zeros((3, max(self.depth, N_COUNTS)), dtype=np.int64)  # take's entries, counts
        self.res_j, self.res_kind, self.counts = self.scratch[0], self.scratch[1], self.scratch[2, :N_COUNTS]
        # the frames to queue: replies (row j = joint j) and the sensor nodes' (row k = k-th frame)
        n = len(cfg.motor_id)
        self.bus_of_joint = np.asarray(cfg.bus_of_joint, dtype=np.int64)
        self.reply_aid = np.full(n, cfg.master_id, dtype=np.int64)
        self.reply_rows = np.zeros((n, 8), dtype=np.uint8)
        self.reply_buf = memoryview(self.reply_rows).cast("B")
        self.sel = np.zeros(max(4 * n, 64), dtype=np.int64)
        self.sens_data = np.zeros((16, 8), dtype=np.uint8)
        warm_up()


class BatchFrames:
    """Mixed into the emulator (its ``_batch``, a :class:`BatchBuses`): the batch paths of its
    frame intake, its replies and its sensor frames."""

    def _file(self, b: int, msg, cmds, specials) -> None:
        """One frame from bus ``b`` handled (``_handle``): its joint appended to ``specials`` (an
        enter/exit/zero frame) or to ``cmds`` (a command; None: not wanted), or nothing."""
        h = self._handle(b, msg)
        if h is None:
            return
        if h[1]:
            specials.append(h[0])
        elif cmds is not None:
            cmds.append(h[0])

    def _take_batch(self, b: int, bus, cmds, specials) -> None:
        """A lean udp bus's waiting datagrams, taken in one compiled pass (``take``); the joints
        go to ``cmds`` and ``specials`` as in :meth:`_take`."""
        k0, n = bus.take_rows()
        if n <= k0:
            return
        bb = self._batch
        rx = bus.batch_receiver
        c = bb.counts
        c[:] = 0
        now = time.monotonic()
        m = take(rx.out, rx.mem, rx.slots0, k0, n, bb.lookup, b, self._rows, self.got, self.last_cmd_wall, now,
                 bb.scratch)
        cl = c.tolist()
        n_cmd = cl[N_COMMANDS]
        if n_cmd != n - k0:  # anything but commands: counted here
            if cl[N_FOREIGN] or cl[N_OWN]:
                bus.count_dropped(cl[N_FOREIGN], cl[N_OWN])
            for i, why in REJECTS:
                if cl[i]:
                    self.rejected[why] += cl[i]
            self.ignored += cl[REJ_WRONG_LENGTH]
        if n_cmd:
            self.commands += n_cmd
            if self._first_cmd_wall is None:
                self._first_cmd_wall = now
            self._last_cmd_wall = now
        if m == n_cmd:  # commands only (a cycle's burst): their joints in one go
            if cmds is not None and m:
                cmds += bb.res_j[:m].tolist()
            return
        res_j, res_kind = bb.res_j, bb.res_kind
        for i in range(m):
            kind, j = int(res_kind[i]), int(res_j[i])
            if kind == COMMAND:
                if cmds is not None:
                    cmds.append(j)
            elif kind == GENERAL_ROW:
                msg = bus.decode_row(j)
                if msg is not None:
                    self._file(b, msg, cmds, specials)
            else:
                self._special(j, SPECIAL_NAMES[kind], now)
                specials.append(j)

    # what a frame the devices do not act on is, in the order a controller's filter sees it
    REJECT_REASONS = ("extended", "remote", "error_frame", "fd", "wrong_length", "unknown_id", "device_traffic")

    def _reject(self, b: int, msg, j) -> None:
        if msg.is_extended_id:
            why = "extended"
        elif msg.is_remote_frame:
            why = "remote"
        elif msg.is_error_frame:
            why = "error_frame"
        elif msg.is_fd:
            why = "fd"
        elif j is not None:
            why = "wrong_length"
        elif msg.arbitration_id in self._device_ids:
            why = "device_traffic"  # replies and sensor frames: the devices' own (echoed) or a twin's
        else:
            why = "unknown_id"
        self.rejected[why] += 1
        if why == "wrong_length":
            self.ignored += 1

    def _emit_batch(self, joints, raw: bytes, rnd, drop: float) -> None:
        """:meth:`_emit` on lean udp buses: every reply queued in one compiled call, one
        ``sendmmsg`` a bus."""
        bb = self._batch
        if rnd is not None:  # entry k lost where rnd[k] < drop
            kept = [j for k, j in enumerate(joints) if not rnd[k] < drop]
            self.dropped_replies += len(joints) - len(kept)
            joints = kept
        m = len(joints)
        sel = bb.sel
        if m > len(sel):  # more replies than ever before at once
            sel = bb.sel = np.zeros(max(m, 2 * len(sel)), dtype=np.int64)
        sel[:m] = joints
        if m:
            bb.reply_buf[:] = raw  # the kernel's one array type, whatever the payloads came as
            bb.group.queue(sel, m, bb.bus_of_joint, bb.reply_aid, bb.reply_rows, self._reply_len)
            bb.group.flush()
            self.replies += m
        self.last_reply_wall = time.monotonic()

    def _send_sensors_batch(self, flush: bool = True) -> None:
        """The sensor nodes' frames of a cycle packed and queued in compiled calls; sent now
        (``flush``, one ``sendmmsg``) or with the replies that follow."""
        bb, nodes = self._batch, self.nodes
        n = len(nodes.lens)
        done = nodes.pack_queue(self.frame, bb.sens_data, bb.group)
        if done < n:  # a bus's slots were full: those sent, the rest queued (as SendGroup.queue does)
            bb.group.flush()
            bb.group.queue(nodes.sel[done:], n - done, nodes.bus, nodes.aid, bb.sens_data, nodes.lens)
        if flush:
            bb.group.flush()


def warm_up() -> None:
    """Compile (or load) :func:`take` now, not when the first frame comes."""
    out = np.zeros((2, 9), dtype=np.int64)
    take(out, np.zeros(SLOT, dtype=np.uint8), 0, 0, 0, np.full((1, 0x800), UNKNOWN, dtype=np.int64), 0,
         np.zeros((1, 8), dtype=np.uint8), np.zeros(1, dtype=np.bool_), np.zeros(1), 0.0,
         np.zeros((3, N_COUNTS), dtype=np.int64))
