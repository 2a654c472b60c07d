"""BusManager: several python-can buses as one 12-motor MIT-mode cycle.

One cycle: drain what is left from the last one (late replies), pack all commands (vectorized),
send each on its motor's bus, then :meth:`BusManager.gather` the replies against a deadline and
decode them (vectorized). Every frame seen is accounted:

- ``missing``: a motor that did not answer before the deadline; ``late``: a reply that came
  after its cycle's deadline (found when the next cycle starts);
- ``malformed``: wrong length, remote or error frames; ``unknown``: an id nobody configured
  (or a reply carrying a motor id that is not on that bus);
- ``duplicate``: a reply without a pending request -- a second reply to one command (two
  devices answer as one motor id), or a reply to a command never sent. Each command frame
  allows one reply, in its own cycle or ``late`` (drained when the next cycle starts, or the
  second reply of the next cycle): a request left unanswered stays pending for one more cycle,
  no longer, so a lost reply never licenses a second device for good (what came before a cycle
  starts is taken before its requests are clamped: a drive catching up is late, not a second
  device, whenever the host reads its replies). A wire fault, not noise:
  :class:`CanRobot` latches on it; the joint's value of that cycle is not used;
- ``foreign``: a command frame this process did not send -- a second commander on the bus;
  ``foreign_sources``: datagrams a udp_multicast bus dropped because their source is not on its
  interface (another host sending to the robot's buses);
- bus load per bus from every frame's bit length at the configured bitrate and control period
  (``load_nominal`` without stuff bits, ``load_worst`` with worst-case stuffing, and with
  ``exact_bits`` on, the exact stuffing of the frames actually sent).

Wire-fault injection for tests and ``footfall run --fault`` (:meth:`BusManager.set_frame_loss`,
:meth:`BusManager.set_silent`): frames lost host-side in both directions (commands never sent,
received frames discarded, from a seeded RNG) and motors whose replies never arrive.

The hot path allocates nothing beyond what python-can allocates per frame, and logs nothing.
"""
from __future__ import annotations

import select
import time

import numpy as np

from footfall.hal.interface import HalError
from footfall.hal.types import GRAVITY, CommandMode, JointCommand, N_JOINTS, N_LEGS

from . import mit, rx_kernel, udp_pack
from .bits import CMD_BITS_NOMINAL, CMD_BITS_WORST, frame_bits_exact
from .rx_kernel import C_BITS_NOM, C_BITS_WORST, C_FOREIGN_SRC, C_OWN, S_IMU_SEEN, S_IMU_STATUS, S_N_CONFLICT, S_N_GOT
from .buses import _SELECTABLE, BusState, _fileno, frame, open_buses, rx_dropped, wait_any
from .config import CanConfig
from .wire_faults import WireFaults

class BusManager(WireFaults):
    """All buses of one robot; the host side of the MIT-mode cycle."""

    def __init__(self, cfg: CanConfig, buses=None, peer=None, log_path=None, log_clock: str = "wall"):
        cfg.validate()
        self.cfg = cfg
        self.peer = peer  # an in-process emulator: .poll() is called after each send
        self.models = cfg.models()
        self.ranges = mit.Ranges(self.models)
        n = N_JOINTS
        self._owned = buses is None
        if buses is None:
            buses = open_buses(cfg)
        # multicast loops our own frames back to us, unless the bus drops them itself
        echo = [cfg.interface == "udp_multicast" and not getattr(bus, "drops_own_frames", False)
                for bus in buses]
        # the compiled frame rules' tables and counters, a row a bus (BusState holds views of its row)
        self._tables = np.full((cfg.n_buses, 3, 0x800), -1, dtype=np.int64)
        self._cnt = np.zeros((cfg.n_buses, rx_kernel.N_COUNTS), dtype=np.int64)
        self._echo = np.asarray(echo, dtype=np.uint8)
        self.buses = [BusState(b, cfg.bus_name(b), buses[b], cfg.joints_on_bus(b), echo[b], self._cnt[b],
                               self._tables[b]) for b in range(cfg.n_buses)]
        self._flush = [bs.bus.flush for bs in self.buses if bs.send != bs.bus.send]
        # file descriptors to select on: only for interfaces whose recv reads the socket itself
        # (others may hold frames in a user-space queue that select would not see)
        fds = [_fileno(bs.bus) if cfg.interface in _SELECTABLE else None for bs in self.buses]
        self._fds = None if None in fds or len(set(fds)) != len(fds) else fds
        self._bus_of_fd = {} if self._fds is None else dict(zip(fds, self.buses))
        self.bus_of_joint = np.asarray(cfg.bus_of_joint, dtype=int)
        self.direction = np.asarray(cfg.direction, dtype=float)
        self.offset = np.asarray(cfg.offset, dtype=float)
        self.reply_len = np.array([m.reply_len for m in self.models])
        self.has_temp = np.array([m.reply == "cubemars" for m in self.models])
        for bs in self.buses:
            for j in bs.joints:
                bs.reply_map[int(cfg.motor_id[j])] = j
                bs.cmd_ids[int(cfg.motor_id[j])] = j
        ids = cfg.imu_ids()
        imu_bus = self.buses[cfg.imu_bus]
        for kind, aid in ids.items():
            imu_bus.sensor[aid] = (kind, 0)
        for leg in range(N_LEGS):
            self.buses[int(cfg.loadcell_bus[leg])].sensor[cfg.loadcell_id(leg)] = ("load", leg)
        for bs in self.buses:
            for mid, j in bs.reply_map.items():
                bs.t_reply[mid & 0xFF] = j
            for aid, j in bs.cmd_ids.items():
                bs.t_cmd[aid] = j
            for aid, (kind, leg) in bs.sensor.items():
                bs.t_sensor[aid] = leg if kind == "load" else rx_kernel.IMU_CODES[kind]
        # preallocated command frames, sent interleaved across the buses
        self._msgs = [frame(arbitration_id=int(cfg.motor_id[j]), data=bytearray(8),
                            is_extended_id=False, channel=cfg.channels[self.bus_of_joint[j]])
                      for j in range(n)]
        per_bus = [bs.joints for bs in self.buses]
        order = []
        for k in range(max(len(p) for p in per_bus)):
            order += [p[k] for p in per_bus if k < len(p)]
        self._order = [(j, self.buses[self.bus_of_joint[j]], self._msgs[j], 8 * j) for j in order]
        # command scratch
        self._zeros = np.zeros(n)
        kd_damp = np.full(n, cfg.damping_kd)
        self._damp_raw = self.ranges.pack_commands(self._zeros, self._zeros, self._zeros, kd_damp, self._zeros)
        self._off_raw = self.ranges.pack_commands(self._zeros, self._zeros, self._zeros, self._zeros, self._zeros)
        # reply scratch: row j = joint j's last payload
        self._rows = np.zeros((n, 8), dtype=np.uint8)
        self.got = np.zeros(n, dtype=bool)
        # one reply allowed per command frame sent: joint j's requests still unanswered -- this
        # cycle's and at most one of an earlier cycle (a reply may come one cycle late, no later)
        self._pending = bytearray(n)
        self._pending_np = np.frombuffer(self._pending, dtype=np.uint8)
        self._no_pending = bytes(n)
        self._conflict = np.zeros(n, dtype=np.uint8)  # joints answered twice this cycle: their value is not used
        self._st = np.zeros(rx_kernel.N_STATE, dtype=np.int64)  # n_got, n_conflict, ... (rx_kernel.S_*)
        self._echo_rows = np.zeros((n, 8), dtype=np.uint8)  # our own commands a multicast bus loops back
        self._echo_set = np.zeros(n, dtype=np.uint8)
        self._in = rx_kernel.Rows()  # frames of a python-can bus, as the kernel's rows
        depth = max([self._in.depth] + [bs.bus.batch_receiver.depth for bs in self.buses if bs.batch])
        self._back = np.zeros(depth, dtype=np.int64)
        self._acc = np.zeros(depth, dtype=np.uint8)
        self._reply_len = np.asarray(self.reply_len, dtype=np.int64)
        rx_kernel.warm_up()
        # wire-fault injection (off: one attribute test per frame)
        self._faulty = False
        self.loss_p = 0.0
        self._rng = np.random.default_rng(0)
        self._silent: set = set()  # (bus index, motor id) whose replies never arrive
        self._lost = bytearray(n)  # joints whose command or reply this cycle was dropped
        self.n_lost = 0
        self.miss_run = np.zeros(n, dtype=np.int64)  # consecutive cycles without a reply
        self._miss = np.zeros(n, dtype=bool)
        self._all = np.ones(n, dtype=bool)
        self._pm, self._vm, self._tm = np.zeros(n), np.zeros(n), np.zeros(n)
        self._temp, self._err = np.zeros(n), np.zeros(n, dtype=np.int32)
        # decoded state (joint space)
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.tau = np.zeros(n)
        self.temperature = np.full(n, 25.0)
        self.error = np.zeros(n, dtype=np.int32)
        self.imu_quat = np.array([0.0, 0.0, 0.0, 1.0])
        self.imu_gyro = np.zeros(3)
        self.imu_accel = np.array([0.0, 0.0, GRAVITY])
        self.load = np.zeros(N_LEGS)
        self.load_status = np.zeros(N_LEGS, dtype=np.int32)
        # what every call of the compiled rules is given after its rows (rx_kernel.handle's order)
        self._kstate = (self._tables, self._reply_len, self._echo, self._echo_rows, self._echo_set, self._pending_np,
                        self.got, self._conflict, self._rows, self.load, self.load_status, self.imu_quat,
                        self.imu_gyro, self.imu_accel, self._st, self._cnt, self._back, self._acc)
        self.cycles = 0
        self.t_sent = 0.0
        # lean udp buses with sendmmsg: a cycle's commands queued by one compiled call
        self._group = None
        self._sel_all = np.asarray([j for j, _, _, _ in self._order], dtype=np.int64)
        self._bus64 = np.asarray(cfg.bus_of_joint, dtype=np.int64)
        self._ids64 = np.asarray(cfg.motor_id, dtype=np.int64)
        self._len8 = np.full(n, 8, dtype=np.int64)
        self._tx_rows = np.zeros((n, 8), dtype=np.uint8)  # a cycle's payloads (one array type for the kernel)
        self._tx_buf = memoryview(self._tx_rows).cast("B")
        if all(bs.batch and getattr(bs.bus, "batch_sender", None) is not None and not bs.echo for bs in self.buses):
            if self._owned:  # buses it opened send from one socket: one sendmmsg a cycle
                for bs in self.buses[1:]:
                    bs.bus.share_sender(self.buses[0].bus)
            self._group = udp_pack.SendGroup([bs.bus.batch_sender for bs in self.buses], list(cfg.channels))
        # wall clock (set by CanRobot.enable): replies count from read to read, not from the send
        self.replies_async = False
        self.exact_bits = False
        self._log = None
        if log_path is not None:  # .log (candump), .asc, .blf, ... by suffix; Tx/Rx, one time order
            from .canlog import CanTrafficLog
            self._log = CanTrafficLog(log_path, cfg.period_s, log_clock)

    # the compiled rules' state, by name
    n_got = property(lambda self: int(self._st[S_N_GOT]), lambda self, v: self._st.__setitem__(S_N_GOT, v))
    n_conflict = property(lambda self: int(self._st[S_N_CONFLICT]),
                          lambda self, v: self._st.__setitem__(S_N_CONFLICT, v))
    imu_seen = property(lambda self: int(self._st[S_IMU_SEEN]), doc="IMU frames received")
    imu_status = property(lambda self: int(self._st[S_IMU_STATUS]), doc="the IMU node's last status byte")

    # ----------------------------------------------------------------- frames in
    def _handle(self, bs: BusState, msg, gathering: bool) -> None:
        """One python-can frame through the compiled rules (a wait's first frame, a general row)."""
        rows = self._in
        rows.clear()
        self._admit(bs, msg, rows)
        self._run_rows(gathering)

    def _admit(self, bs: BusState, msg, rows) -> bool:
        """Injected losses and the traffic log, then ``msg`` into ``rows``; False: rows are full."""
        if self._faulty and self._drop_rx(bs, msg):
            return True
        if self._log is not None:
            self._log.received(msg, bs.index, bs.channel)
        return rows.add(msg, bs.index)

    def _run_rows(self, gathering: bool) -> None:
        """The python-can frames collected in ``_in`` (any buses) through the compiled rules."""
        rows = self._in
        n = rows.n
        if not n:
            return
        rows.clear()
        rx_kernel.handle(rows.out, rows.mem, 0, 0, n, gathering, 0, rx_kernel.BUS, self.cfg.master_id, *self._kstate)
        if self.exact_bits:
            for k in np.flatnonzero(self._acc[:n]):
                msg = rows.msgs[k]
                self.buses[rows.out[k, rx_kernel.BUS]].bits_exact += frame_bits_exact(
                    msg.arbitration_id, msg.data, msg.is_extended_id)

    def _after_batch(self, bs: BusState, m: int, gathering: bool) -> None:
        """After a lean udp bus's datagrams went through the compiled rules: the bus's counts of
        what it dropped, and its ``m`` general rows decoded by python-can's rules, one by one."""
        bus = bs.bus
        c = bs.cnt
        if c[C_FOREIGN_SRC] or c[C_OWN]:  # the bus's own counters of what it drops
            bus.count_dropped(int(c[C_FOREIGN_SRC]), int(c[C_OWN]))
            c[C_FOREIGN_SRC] = c[C_OWN] = 0
        if m:
            for k in self._back[:m].copy():  # _handle below reuses the scratch
                msg = bus.decode_row(int(k))
                if msg is not None:
                    self._handle(bs, msg, gathering)

    def drain(self, gathering: bool = False) -> int:
        """Handle every frame already waiting, without blocking (on buses with a file descriptor,
        one ``select`` picks the buses that have frames)."""
        if self._fds is None:
            return self._drain_msgs(self.buses, gathering)
        ready = select.select(self._fds, (), (), 0.0)[0]
        return sum(self._drain_bus(self._bus_of_fd[fd], gathering) for fd in ready)

    def _drain_bus(self, bs: BusState, gathering: bool) -> int:
        """Every frame waiting on one bus: a lean udp bus's parsed datagrams as they are, python-can
        frames collected into rows; then the compiled rules. Returns the number of datagrams or frames."""
        if bs.batch and not (self._faulty or self._log is not None or self.exact_bits):
            k = 0
            rx = bs.bus.batch_receiver
            while True:
                try:
                    n = rx.receive_raw()
                except OSError as e:
                    raise HalError(f"CAN bus '{bs.channel}': cannot receive: {e}") from e
                if n == 0:
                    return k
                m = rx_kernel.handle_datagrams(n, rx.depth, rx.net, rx.mask, rx.own_ip, rx.own_port, rx.out, rx.mem,
                                               gathering, bs.index, self.cfg.master_id, *self._kstate)
                self._after_batch(bs, m, gathering)
                k += n
                if n < rx.depth:
                    return k
        return self._drain_msgs((bs,), gathering)

    def _drain_msgs(self, buses, gathering: bool) -> int:
        """Every python-can frame waiting on ``buses``, collected into rows, one compiled pass."""
        k = 0
        rows = self._in
        rows.clear()
        for bs in buses:
            recv = bs.bus.recv
            while True:
                msg = recv(0.0)
                if msg is None:
                    break
                k += 1
                if not self._admit(bs, msg, rows):
                    self._run_rows(gathering)
        self._run_rows(gathering)
        return k

    # ----------------------------------------------------------------- frames out
    def _send_raw(self, raw: bytes, joints=None) -> None:
        log = self._log
        pend = self._pending
        if self._group is not None and joints is None and not (self._faulty or log is not None or self.exact_bits):
            self._send_batch(raw)
            return
        sent = [0] * len(self.buses)
        for j, bs, m, o in self._order:
            if joints is not None and not joints[j]:
                continue
            pend[j] += 1
            if self._faulty and self._drop_tx(bs, j):
                continue
            m.data[:] = raw[o:o + 8]
            bs.send(m)
            sent[bs.index] += 1
            if self.exact_bits:
                bs.bits_exact += frame_bits_exact(m.arbitration_id, m.data)
            if bs.echo:
                self._echo_rows[j] = np.frombuffer(raw, dtype=np.uint8, count=8, offset=o)
                self._echo_set[j] = 1
            if log is not None:
                log.sent(m, bs.index, bs.channel)
        for bs in self.buses:
            if sent[bs.index]:
                self._count_sent(bs, sent[bs.index])
        for flush in self._flush:  # buses that queue their frames send them now, one call each
            flush()

    @staticmethod
    def _count_sent(bs: BusState, k: int) -> None:
        """``k`` command frames sent on a bus: ``tx`` and their bits."""
        bs.tx += k
        c = bs.cnt
        c[C_BITS_NOM] += k * CMD_BITS_NOMINAL
        c[C_BITS_WORST] += k * CMD_BITS_WORST

    def _send_batch(self, raw: bytes) -> None:
        """A full command set on lean udp buses: queued by one compiled call, one sendmmsg a bus."""
        np.add(self._pending_np, 1, out=self._pending_np)
        self._tx_buf[:] = raw  # commands, damping and exit frames alike: the kernel's one array type
        self._group.queue(self._sel_all, N_JOINTS, self._bus64, self._ids64, self._tx_rows, self._len8)
        self._group.flush()
        for bs in self.buses:
            self._count_sent(bs, len(bs.joints))

    def _begin(self) -> None:
        if self.peer is None:  # (in process, the last gather took everything)
            # whatever is queued already is taken before the pending requests are clamped below:
            # in lock-step it belongs to an earlier cycle (late); on the wall clock it is the next
            # read's (a gather ends once every motor answered, so replies of a drive catching up
            # wait in the socket, and clamped first they would count as a second device's)
            self.drain(gathering=self.replies_async)
        if self._log is not None:
            self._log.cycle(self.cycles)
        self._echo_set[:] = 0
        # an unanswered request of an earlier cycle may still be answered, one at most: a lost
        # reply never adds up to a standing licence for a second device to answer
        np.minimum(self._pending_np, 1, out=self._pending_np)
        if not self.replies_async:
            self.consume()

    def consume(self) -> None:
        """Start a new set of replies: in lock-step at each send; with ``replies_async`` (the
        wall clock) after each read, so that a reply that comes after one read's deadline is the
        next read's (a drive answers when it answers; the host never waits a cycle for it)."""
        self.got[:] = False
        self._st[S_N_GOT] = 0
        if self._st[S_N_CONFLICT]:
            self._conflict[:] = 0
            self._st[S_N_CONFLICT] = 0
        if self.n_lost:
            self._lost[:] = self._no_pending
            self.n_lost = 0

    def settle(self, timeout_s: float) -> None:
        """Take every frame that comes within ``timeout_s`` as a late reply (after the start-up
        handshake, whose resent enter frames may each be answered), then reset the counters."""
        end = time.perf_counter() + max(0.0, timeout_s)
        while True:
            self._pending[:] = b"\x08" * N_JOINTS
            self.drain(gathering=False)
            rem = end - time.perf_counter()
            if rem <= 0:
                break
            wait_any([bs.bus for bs in self.buses], min(rem, 0.002))
        self._pending[:] = self._no_pending
        self.reset_stats()

    # ----------------------------------------------------------------- injected wire faults
    def send_commands(self, cmd: JointCommand) -> None:
        """Pack and send one command per motor (mode DAMPING / OFF become kp=0 frames)."""
        self._begin()
        if cmd.mode == CommandMode.NORMAL:
            raw = self.ranges.pack_joint_commands(cmd.q_des, cmd.dq_des, cmd.kp, cmd.kd, cmd.tau_ff, self.direction,
                                                  self.offset)
        elif cmd.mode == CommandMode.DAMPING:
            raw = self._damp_raw
        else:
            raw = self._off_raw
        self._send_raw(raw)
        self.cycles += 1
        self.t_sent = time.perf_counter()
        if self.peer is not None:
            self.peer.poll()

    def send_special(self, kind: str, joints=None) -> None:
        """Send enter / exit / zero frames to the given joints (all by default)."""
        payload = {"enter": mit.ENTER_MOTOR_MODE, "exit": mit.EXIT_MOTOR_MODE, "zero": mit.SET_ZERO}[kind]
        self._begin()
        mask = None if joints is None else np.isin(np.arange(N_JOINTS), joints)
        self._send_raw(payload * N_JOINTS, mask)
        self.t_sent = time.perf_counter()
        if self.peer is not None:
            self.peer.poll()

    # ----------------------------------------------------------------- replies
    def gather(self, timeout_s: float | None = None, expected=None, until: float | None = None) -> bool:
        """Collect replies until every motor answered or the deadline passes; decode them.

        Returns True when all expected motors answered. The deadline counts from the send;
        ``until`` (``time.perf_counter()`` time) ends the wait earlier.
        """
        if timeout_s is None:
            timeout_s = 0.0 if self.peer is not None else self.cfg.reply_timeout_s
        n_exp = N_JOINTS if expected is None else int(np.count_nonzero(expected))
        deadline = self.t_sent + timeout_s
        if until is not None and until < deadline:
            deadline = until
        fds = self._fds
        self.drain(gathering=True)
        while self.n_got + self.n_lost < n_exp:
            rem = deadline - time.perf_counter()
            if rem <= 0:
                break
            if fds is not None:  # wait for any bus, then read the ones that have frames
                for fd in select.select(fds, (), (), rem)[0]:
                    self._drain_bus(self._bus_of_fd[fd], True)
            elif len(self.buses) == 1:
                msg = self.buses[0].bus.recv(rem)
                if msg is not None:
                    self._handle(self.buses[0], msg, True)
                    self.drain(gathering=True)
            else:
                wait_any([bs.bus for bs in self.buses], rem)
                self.drain(gathering=True)
        self._finish(expected)
        return self.n_got >= n_exp

    def _finish(self, expected) -> None:
        rg = self.ranges
        nmiss = rx_kernel.finish(self._rows, rg._rlo, rg._rfull, rg._rspan, float(mit.TEMP_OFFSET), self.got,
                                 self._conflict, self._all if expected is None else expected, self.has_temp,
                                 self.direction, self.offset, self._pm, self._vm, self._tm, self._temp, self._err,
                                 self.q, self.dq, self.tau, self.temperature, self.error, self.miss_run, self._miss,
                                 self._st)
        if nmiss:
            for bs in self.buses:
                bs.missing += int(np.count_nonzero(self._miss[bs.joints]))

    @property
    def longest_miss(self) -> int:
        """The longest run of cycles without a reply, over the motors (at the last gather)."""
        return int(self._st[rx_kernel.S_MISS_MAX])

    @property
    def events(self) -> int:
        """Foreign command frames and replies without a request so far (a change: look at the buses)."""
        return int(self._st[rx_kernel.S_EVENTS])

    @property
    def motors_in_error(self) -> int:
        """Motors whose last reply carries an error code."""
        return int(self._st[rx_kernel.S_ERRORS])

    # ----------------------------------------------------------------- reports
    def reset_stats(self) -> None:
        for bs in self.buses:
            bs.reset()
        self.cycles = 0

    def bus_load(self) -> list:
        """Per bus: load at the configured bitrate and control period, from the counted frames."""
        out = []
        c = max(self.cycles, 1)
        cap = self.cfg.bitrate * self.cfg.period_s * c
        for bs in self.buses:
            d = {"bus": bs.index, "channel": bs.channel, "frames_per_cycle": (bs.tx + bs.rx) / c,
                 "load_nominal": bs.bits_nom / cap, "load_worst": bs.bits_worst / cap}
            if bs.bits_exact:
                d["load_exact"] = bs.bits_exact / cap
            out.append(d)
        return out

    def stats(self) -> dict:
        per_bus = []
        for bs, load in zip(self.buses, self.bus_load()):
            d = {c: getattr(bs, c) for c in BusState.COUNTERS}
            d["echoes"] += getattr(bs.bus, "own_dropped", 0)  # dropped by a lean udp bus itself
            d["malformed"] += getattr(bs.bus, "bad_datagrams", 0)
            d["foreign_sources"] = bs.foreign_sources()
            d["rx_overflow"] = rx_dropped(bs.bus)  # dropped by the kernel: the receive buffer was full
            d.update(load)
            per_bus.append(d)
        tot = {c: sum(p[c] for p in per_bus) for c in ("tx", "rx", "missing", "late", "malformed",
                                                        "unknown", "foreign", "duplicate",
                                                        "foreign_sources", "lost_tx", "lost_rx",
                                                        "rx_overflow")}
        return {"cycles": self.cycles, "interface": self.cfg.interface, "bitrate": self.cfg.bitrate,
                "per_bus": per_bus, **tot}

    def close(self) -> None:
        if self._log is not None:
            self._log.stop()
            self._log = None
        if self._owned:
            for bs in self.buses:
                try:
                    bs.bus.shutdown()
                except Exception:  # pragma: no cover
                    pass
            self._owned = False
