"""The EtherCAT-style master: bring-up INIT -> PRE-OP -> SAFE-OP -> OP, process image, cyclic LRW.

The segment is described up front (:mod:`.segment`, what an ENI file does for a commercial master):
:func:`segment_for` lists the slaves of a robot (12 CiA 402 drives, an IMU, a load-cell box)
with their identity and PDO layouts. :class:`Master` then

1. counts the slaves (BRD of register 0x0000: the working counter is the number of slaves),
   resets them to INIT, gives each a configured station address (APWR 0x0010), checks each one's
   identity in its SII EEPROM (vendor id, product code) against the description (the EEPROM is
   read as a real master must: the data at 0x0508 only once the busy flag in 0x0502 has cleared);
2. requests PRE-OP, writes the sync managers (SM2 outputs, SM3 inputs) and FMMUs that map each
   slave's PDOs into one logical process image, requests SAFE-OP, starts the cyclic exchange and
   requests OP; a slave that does not follow raises :class:`HalError` naming it, its state and its
   AL status code;
3. cycles: one frame = LRW over the whole process image + BRD of AL status (0x0130) + FPRD of the
   reference clock's system time (0x0910) + FPRD of the first slave's diagnosis registers
   (:data:`REG_DIAG`). The LRW working counter must equal its expected value (+1 per slave with
   inputs, +2 per slave with outputs) and the ORed AL status must read OP. A frame that does not
   come back within ``timeout_s`` is sent again (``cycle_retries`` times; the segment executes a
   repeated frame without a second physics step); a cycle whose frames were all lost, or a wrong
   count, is one fault; ``max_faults_in_row`` of them in a row trip the master
   (:attr:`Master.tripped`), and a slave seen leaving OP trips it at once (a drive whose
   sync-manager watchdog expired is named so, and counted in :attr:`Master.watchdog_trips`).
   The robot object above turns a trip into ``latch()``, i.e. damping.

Wire faults trip at once: a datagram from another address than the segment's (a second sender
answering for it: :attr:`UdpTransport.foreign_frames`), a returning frame that answers no frame
of this master (an index it did not send or was already answered, or outputs that are not the
ones it sent), and frames from a second master reaching the segment (the segment counts them in
the diagnosis registers the cyclic frame reads).

Bring-up survives lost frames: every acyclic exchange is sent up to ``retries`` times (all of
them idempotent: reads, and writes of the same values), the state requests poll until their
deadline.

The hot path (:meth:`Master.exchange`) does no allocation beyond what the socket does: the frame
is preallocated, outputs are written through numpy structured views onto its bytes, inputs are
read through views onto the receive buffer.
"""
from __future__ import annotations

import struct
import time

import numpy as np

from footfall.hal.interface import HalError

from .esc import (AL_CODE_SM_WATCHDOG, AL_ERROR, DIAG, FMMU, FMMU_READ, FMMU_WRITE, REG_AL_CONTROL, REG_AL_STATUS,
                  REG_DC_SYSTEM_TIME, REG_DIAG, REG_FMMU, REG_SM, REG_STATION_ADDRESS, REG_TYPE, SII_VENDOR_WORD, SM,
                  SM2_START, SM3_START, SM_CONTROL_IN, SM_CONTROL_OUT, STATION_BASE, AlState, al_code_text,
                  al_state_name)
from .bringup import BringUpAccess
from .segment import ProcessImage, SlaveDescription
from .frames import (DATAGRAM_HEADER_SIZE, DATAGRAM_OVERHEAD, FLAG_MORE, HEADER_SIZE, LEN_MASK, MAX_FRAME,
                     Cmd, CyclicFrame, Datagram, UdpTransport, auto_increment_address, decode_frame,
                     encode_frame)

_HDR = struct.Struct("<H")
_DGH = struct.Struct("<BBHHHH")  # cmd, idx, adp, ado, len/flags, irq
_WKC = struct.Struct("<H")

def drive_label(name: str) -> str:
    """``rf_hfe_joint`` -> ``RF_HFE``: how fault messages name a drive."""
    return (name[:-6] if name.endswith("_joint") else name).upper()


def _ip(v: int) -> str:
    return ".".join(str((v >> s) & 0xFF) for s in (24, 16, 8, 0))


def _addr(a) -> str:
    return f"udp://{a[0]}:{a[1]}" if a else "an unknown source"


# --------------------------------------------------------------------------- master
class Master(BringUpAccess):
    """EtherCAT master over a :class:`UdpTransport` (or anything with send/recv_into/drain/close)."""

    def __init__(self, slaves: list[SlaveDescription], transport=None, *, host: str = "127.0.0.1",
                 port: int | None = None, timeout_s: float = 0.02, max_faults_in_row: int = 3,
                 state_timeout_s: float = 2.0, cycle_retries: int = 2, retries: int = 10):
        self.slaves = slaves
        self.n = len(slaves)
        self.timeout_s = timeout_s
        self.max_faults_in_row = max_faults_in_row
        self.state_timeout_s = state_timeout_s
        self.cycle_retries = cycle_retries
        self.retries = retries
        self.sii_timeout_s = 0.1  # an EEPROM read takes well under 1 ms on a real ESC
        self.sii_busy_polls = 0  # polls of 0x0502 that found the EEPROM interface busy
        if transport is None:
            transport = UdpTransport(host, port) if port is not None else UdpTransport(host)
        self.transport = transport
        self.url = getattr(transport, "url", "the EtherCAT transport")
        self.image = ProcessImage(slaves)
        self.stations = [STATION_BASE + i for i in range(self.n)]
        img = self.image
        # cyclic frame: LRW (process image) + BRD AL status + FPRD reference clock system time
        self.frame = CyclicFrame([
            Datagram.logical_cmd(Cmd.LRW, img.base, length=img.size),
            Datagram(Cmd.BRD, 0, 0, REG_AL_STATUS, length=2),
            Datagram(Cmd.FPRD, 0, self.stations[0], REG_DC_SYSTEM_TIME, length=8),
            Datagram(Cmd.FPRD, 0, self.stations[0], REG_DIAG, length=DIAG.size),
        ])
        self.expected_wkc = (img.expected_wkc, self.n, 1)
        self.rx = bytearray(MAX_FRAME)  # last accepted reply's inputs (the input views look here)
        self._scratch = bytearray(MAX_FRAME)  # every reply lands here first
        self._scratch_mv = memoryview(self._scratch)
        self._txmv = self.frame.view[:self.frame.size]
        self._lrw_data = self.frame.data_offset[0]
        self._lrw_wkc, self._al_data, self._al_wkc = (self.frame.wkc_offset[0], self.frame.data_offset[1],
                                                      self.frame.wkc_offset[1])
        self._dc_data, self._dc_wkc = self.frame.data_offset[2], self.frame.wkc_offset[2]
        self._diag_data, self._diag_wkc = self.frame.data_offset[3], self.frame.wkc_offset[3]
        self._diag = DIAG.unpack_from
        self._out_lo = self._lrw_data  # the outputs come back as they were sent
        self._out_hi = self._lrw_data + img.out_size
        self._u16 = struct.Struct("<H").unpack_from
        self._u64 = struct.Struct("<Q").unpack_from
        self.idx = 0
        self._sent = bytearray(256)  # per frame index: sends not yet answered
        # views: outputs onto the transmit frame, inputs onto the receive buffer
        self.out_views: list[np.ndarray | None] = []
        self.in_views: list[np.ndarray | None] = []
        for s, m in zip(slaves, img.mappings):
            self.out_views.append(np.frombuffer(self.frame.buf, s.rx.dtype, 1, self._lrw_data + m.out_offset)
                                  if s.rx else None)
            self.in_views.append(np.frombuffer(self.rx, s.tx.dtype, 1, self._lrw_data + m.in_offset)
                                 if s.tx else None)
        self.inputs_valid = np.zeros(1, dtype=bool)
        self._in_lo = self._lrw_data + img.out_size
        self._in_hi = self._lrw_data + img.size
        self._in_dst = memoryview(self.rx)[self._in_lo:self._in_hi]
        # health
        self.cycles = 0
        self.lost_frames = 0  # frames that did not come back (each try)
        self.lost_cycles = 0  # cycles none of whose tries came back
        self.retries_sent = 0
        self.wkc_errors = 0
        self.late_frames = 0  # answers to an earlier frame of this master (a retry's twin)
        self.unexpected_frames = 0  # frames answering no frame of this master
        self.watchdog_trips = 0
        self._foreign_seen = 0
        self.segment_foreign = 0  # the segment's count of frames from a second master
        self.segment_out_of_sequence = 0
        self._diag_base: tuple | None = None
        self._diag_last: tuple | None = None
        self.wire_fault = ""  # the first wire fault seen (also in tripped)
        self.faults_in_row = 0
        self.last_fault = ""
        self.tripped: str | None = None
        self.system_time_ns = 0
        self.fresh = False  # the last exchange brought new inputs (even if it also tripped)
        self.in_flight = False  # a cyclic frame sent whose answer is not taken yet (split cycle)
        self._tries = 0
        self._deadline = 0.0
        self.is_open = False

    # ----------------------------------------------------------------- views for a group of slaves
    def group_views(self, first: int, count: int):
        """Structured (count,) views over consecutive slaves with identical layouts (e.g. the drives)."""
        s0 = self.slaves[first]
        for s in self.slaves[first:first + count]:
            if s.rx != s0.rx or s.tx != s0.tx:
                raise ValueError("group_views needs consecutive slaves with the same PDO layouts")
        m = self.image.mappings[first]
        out = (np.frombuffer(self.frame.buf, s0.rx.dtype, count, self._lrw_data + m.out_offset)
               if s0.rx else None)
        inp = (np.frombuffer(self.rx, s0.tx.dtype, count, self._lrw_data + m.in_offset)
               if s0.tx else None)
        return out, inp

    def describe(self, i: int) -> str:
        return f"slave {i} '{self.slaves[i].name}' (station 0x{self.stations[i]:04X})"

    # ----------------------------------------------------------------- acyclic traffic
    def _txrx(self, datagrams: list[Datagram], retries: int | None = None) -> list[Datagram]:
        self.idx = (self.idx + 1) & 0xFF
        idx = self.idx
        for d in datagrams:
            d.idx = idx
        raw = encode_frame(datagrams)
        buf = bytearray(MAX_FRAME)
        refused = False
        self._sent[idx] = 0
        retries = self.retries if retries is None else retries
        for _ in range(retries):
            self.transport.send(raw)
            self._sent[idx] = min(self._sent[idx] + 1, 255)
            deadline = time.perf_counter() + max(self.timeout_s, 0.05)
            while True:
                n = self.transport.recv_into(buf, deadline - time.perf_counter())
                if n < 0:
                    refused = True
                    break
                if n == 0:
                    break
                try:
                    reply = decode_frame(buf[:n])
                except ValueError:
                    self._other_frame(-1)
                    continue
                if reply and reply[0].idx == idx and len(reply) == len(datagrams):
                    self._sent[idx] -= 1
                    return reply
                self._other_frame(reply[0].idx if reply else -1)
            if refused:
                break
        why = "connection refused: nothing listens there" if refused else f"no reply in {retries} tries"
        raise HalError(f"EtherCAT segment at {self.url} does not answer ({why}); "
                       f"is the emulator or the bus running?")

    def _fp(self, cmd, i, reg, data=b"", length=None) -> Datagram:
        return Datagram(cmd, 0, self.stations[i], reg, data, length=length)

    def _other_frame(self, idx: int) -> None:
        """A returning frame that is not the one awaited: an earlier frame's late answer, or none."""
        if 0 <= idx < 256 and self._sent[idx]:
            self._sent[idx] -= 1
            self.late_frames += 1
            return
        self.unexpected_frames += 1
        self._wire(f"EtherCAT: a frame came back that answers no frame of this master (index "
                   f"{idx if idx >= 0 else 'unreadable'}): a second sender on the segment")

    def _wire(self, what: str) -> None:
        if not self.wire_fault:
            self.wire_fault = what
        if self.is_open and self.tripped is None:
            self.tripped = what

    def _check_wire(self) -> None:
        """Foreign datagrams at the transport, the segment's count of a second master's frames."""
        tr = self.transport
        ff = getattr(tr, "foreign_frames", 0)
        if ff != self._foreign_seen:
            self._foreign_seen = ff
            src = getattr(tr, "last_foreign", None)
            self._wire(f"EtherCAT: frames from {_addr(src)}, not the segment at {self.url}: a second "
                       f"sender answers for the segment ({ff} so far)")
        d = self._diag_last
        b = self._diag_base
        if d is not None and b is not None and d != b:
            if d[0] != b[0]:
                self.segment_foreign = (d[0] - b[0]) & 0xFFFF
                k = self.segment_foreign
                self._wire(f"EtherCAT: a second EtherCAT master sends to the segment ({k} frame"
                           f"{'s' if k != 1 else ''} from {_addr((_ip(d[2]), d[3]))}, dropped there)")
            if d[1] != b[1]:
                self.segment_out_of_sequence = (d[1] - b[1]) & 0xFFFF
                self._wire(f"EtherCAT: {self.segment_out_of_sequence} frames with an index out of this "
                           f"master's sequence reached the segment (a second master)")

    def open(self) -> None:
        """Bring the segment to OP with the cyclic exchange running. Raises HalError."""
        self.transport.drain()
        n = self._txrx([Datagram(Cmd.BRD, 0, 0, REG_TYPE, length=1)])[0].wkc
        if n != self.n:
            names = ", ".join(s.name for s in self.slaves)
            raise HalError(f"EtherCAT segment at {self.url} has {n} slaves, the description needs "
                           f"{self.n} ({names})" + (f"; slave {n} '{self.slaves[n].name}' is the first missing"
                                                    if n < self.n else ""))
        self._txrx([Datagram(Cmd.BWR, 0, 0, REG_AL_CONTROL, struct.pack("<H", AlState.INIT | AL_ERROR)),
                    Datagram(Cmd.BWR, 0, 0, REG_FMMU, bytes(3 * FMMU.size)),
                    Datagram(Cmd.BWR, 0, 0, REG_SM, bytes(4 * SM.size))])
        self._txrx([Datagram(Cmd.APWR, 0, auto_increment_address(i), REG_STATION_ADDRESS,
                             struct.pack("<H", self.stations[i])) for i in range(self.n)])
        # identity from the SII EEPROM: vendor id and product code (words 8..11)
        for i, data in enumerate(self.read_sii(SII_VENDOR_WORD, 8)):
            vendor, product = struct.unpack("<II", data)
            s = self.slaves[i]
            if (vendor, product) != (s.vendor_id, s.product_code):
                raise HalError(f"EtherCAT: {self.describe(i)} is vendor 0x{vendor:08X} product "
                               f"0x{product:08X}; the description expects a {s.kind} (vendor "
                               f"0x{s.vendor_id:08X} product 0x{s.product_code:08X})")
        self.request_state(AlState.PRE_OP)
        self._configure_mapping()
        self.request_state(AlState.SAFE_OP)
        self.prepare_outputs()
        for _ in range(3):
            self.exchange(count_faults=False)
        self.request_state(AlState.OP, cyclic=True)
        self.faults_in_row = 0
        self.tripped = None
        self.rebase()
        self.is_open = True

    def rebase(self) -> None:
        """Take the wire-fault counters as they are now as the baseline (after bring-up, clear)."""
        self._diag_base = self._diag_last
        self._foreign_seen = getattr(self.transport, "foreign_frames", 0)
        self.wire_fault = ""

    def prepare_outputs(self) -> None:
        """Safe outputs before OP; a subclass or the robot fills them (drives: controlword 0)."""

    def _configure_mapping(self) -> None:
        dgs = []
        for i, (s, m) in enumerate(zip(self.slaves, self.image.mappings)):
            sm = bytearray(2 * SM.size)
            fm = bytearray(2 * FMMU.size)
            k = 0
            if s.out_size:
                SM.pack_into(sm, 0, SM2_START, s.out_size, SM_CONTROL_OUT, 0, 1, 0)
                FMMU.pack_into(fm, 0, m.out_logical, s.out_size, 0, 7, SM2_START, 0, FMMU_WRITE, 1)
                k = 1
            if s.in_size:
                SM.pack_into(sm, SM.size, SM3_START, s.in_size, SM_CONTROL_IN, 0, 1, 0)
                FMMU.pack_into(fm, k * FMMU.size, m.in_logical, s.in_size, 0, 7, SM3_START, 0, FMMU_READ, 1)
            dgs.append(self._fp(Cmd.FPWR, i, REG_SM + 2 * SM.size, bytes(sm)))
            dgs.append(self._fp(Cmd.FPWR, i, REG_FMMU, bytes(fm)))
        reply = self._txrx(dgs)
        for k, d in enumerate(reply):
            if d.wkc != 1:
                raise HalError(f"EtherCAT: {self.describe(k // 2)} did not take its "
                               f"{'sync manager' if k % 2 == 0 else 'FMMU'} configuration")

    # ----------------------------------------------------------------- the cycle
    def exchange(self, count_faults: bool = True) -> bool:
        """One cyclic frame, sent and waited for. True when every check passed; :attr:`fresh`
        when the inputs were taken."""
        if self.in_flight:  # a split cycle's frame still out: take its answer first
            self.receive_cycle(count_faults=False)
        self.send_cycle()
        return self.receive_cycle(count_faults)

    def send_cycle(self) -> None:
        """The first half of a cycle: the cyclic frame goes out (the outputs as they are now).
        :meth:`receive_cycle` takes its answer -- at once (:meth:`exchange`), or at the start of
        the next control period (a split cycle: the frame travels while the host sleeps)."""
        self.cycles += 1
        self.fresh = False
        self.idx = idx = (self.idx + 1) & 0xFF
        self.frame.set_index(idx)
        self._sent[idx] = 0
        self._tries = 0
        self._send_now()

    def _send_now(self) -> None:
        self.transport.send(self._txmv)
        self._sent[self.idx] += 1
        self._deadline = time.perf_counter() + self.timeout_s
        self.in_flight = True

    def receive_cycle(self, count_faults: bool = True) -> bool:
        """The second half: wait (until ``timeout_s`` after the send) for the frame to come back,
        resend it up to ``cycle_retries`` times, check it and take the inputs."""
        self.in_flight = False
        idx = self.idx
        tr = self.transport
        rx = self._scratch
        size = self.frame.size
        idx_off = self.frame.idx_offset[0]
        sent = self._sent
        while True:
            while True:
                n = tr.recv_into(rx, self._deadline - time.perf_counter())
                if n <= 0:
                    break
                if n == size and rx[idx_off] == idx:
                    break
                self._other_frame(rx[idx_off] if n > idx_off else -1)  # late, or no frame of ours
            if n > 0:
                break
            self.lost_frames += 1
            self._tries += 1
            if n < 0 or self._tries > self.cycle_retries:
                if self.is_open:
                    self._check_wire()
                self.lost_cycles += count_faults
                return self._fault(f"lost frame (no reply within {self.timeout_s * 1e3:.0f} ms, "
                                   f"{self._tries} tries)" if n == 0 else "lost frame (segment refused)",
                                   count_faults, lost=True)
            self.retries_sent += 1
            self._send_now()
            self.in_flight = False
        sent[idx] -= 1
        mv = self._scratch_mv
        if mv[self._out_lo:self._out_hi] != self._txmv[self._out_lo:self._out_hi]:
            self.unexpected_frames += 1
            self._wire(f"EtherCAT: a frame with this master's index {idx} came back with outputs it "
                       f"did not send: not the answer to its own frame")
            return False
        u16 = self._u16
        if u16(rx, self._diag_wkc)[0] == 1:
            self._diag_last = self._diag(rx, self._diag_data)
        if self.is_open:
            self._check_wire()
        al_ok = u16(rx, self._al_data)[0] == AlState.OP and u16(rx, self._al_wkc)[0] == self.n
        if not al_ok and count_faults and self.is_open and self.tripped is None:
            self._diagnose_al()  # trips at once, naming the slave; its inputs still count below
        wkc = u16(rx, self._lrw_wkc)[0]
        if wkc != self.expected_wkc[0]:
            return self._fault(f"working counter {wkc}, expected {self.expected_wkc[0]}", count_faults)
        self._in_dst[:] = mv[self._in_lo:self._in_hi]  # accept: inputs become current
        if u16(rx, self._dc_wkc)[0] == 1:
            self.system_time_ns = self._u64(rx, self._dc_data)[0]
        self.inputs_valid[0] = True
        self.fresh = True
        if al_ok and self.tripped is None:
            self.faults_in_row = 0
        return al_ok and self.tripped is None

    def _fault(self, what: str, count: bool, lost: bool = False) -> bool:
        if not count:
            return False
        if not lost:
            self.wkc_errors += 1
        self.faults_in_row += 1
        self.last_fault = what
        if self.faults_in_row >= self.max_faults_in_row and self.tripped is None:
            self.tripped = (f"EtherCAT: {self.faults_in_row} faulty cycles in a row at cycle {self.cycles} "
                            f"(last: {what})")
        return False

    def _diagnose_al(self) -> None:
        """Some slave is not in OP: find which (acyclic frame) and trip naming it."""
        try:
            status = self.read_al_status()
        except HalError as e:
            self._fault(f"AL status not OP and the segment stopped answering ({e})", True)
            return
        lines = []
        for i, (st, code) in enumerate(status):
            if st == AlState.OP:
                continue
            if code == 0xFFFF:
                lines.append(f"{self.describe(i)} does not answer")
            elif code == AL_CODE_SM_WATCHDOG and self.slaves[i].kind == "drive":
                self.watchdog_trips += 1
                lines.append(f"drive {drive_label(self.slaves[i].name)}: sync-manager watchdog expired "
                             f"({self.describe(i)} left OP: now {al_state_name(st)}, AL status code "
                             f"{al_code_text(code)})")
            else:
                lines.append(f"{self.describe(i)} left OP: now {al_state_name(st)}, AL status code "
                             f"{al_code_text(code)}")
        self.faults_in_row += 1
        self.last_fault = "; ".join(lines) or "AL status not OP"
        if self.tripped is None:
            self.tripped = "EtherCAT: " + self.last_fault

    def silence(self, buf, n: int, sent, i: int) -> None:
        """Make the returning frame in ``buf[:n]`` what it would be had slave ``i`` not processed
        it (a slave that stops answering): working counters without its share, its data as sent.
        For wire-fault injection; ``sent`` is the frame as the master sent it."""
        h = _HDR.unpack_from(buf, 0)[0]
        end = min(n, HEADER_SIZE + (h & LEN_MASK))
        off = HEADER_SIZE
        s, m, station = self.slaves[i], self.image.mappings[i], self.stations[i]
        same = len(sent) >= end
        while off + DATAGRAM_OVERHEAD <= end:
            cmd, _, adp, ado, lf, _ = _DGH.unpack_from(buf, off)
            ln = lf & LEN_MASK
            d0 = off + DATAGRAM_HEADER_SIZE
            w = d0 + ln
            if w + 2 > end:
                return
            wkc = _WKC.unpack_from(buf, w)[0]
            if cmd in (Cmd.LRW, Cmd.LRD, Cmd.LWR):
                a = adp | (ado << 16)
                if s.out_size and cmd != Cmd.LRD and a < m.out_logical + s.out_size and m.out_logical < a + ln:
                    wkc -= 2 if cmd == Cmd.LRW else 1
                if s.in_size and cmd != Cmd.LWR and a < m.in_logical + s.in_size and m.in_logical < a + ln:
                    wkc -= 1
                    lo, hi = max(a, m.in_logical) - a + d0, min(a + ln, m.in_logical + s.in_size) - a + d0
                    if same:
                        buf[lo:hi] = sent[lo:hi]
            elif cmd in (Cmd.BRD, Cmd.BWR, Cmd.BRW):  # every slave counts (BRW: 3) and increments ADP
                wkc -= 3 if cmd == Cmd.BRW else 1
                _WKC.pack_into(buf, off + 2, (adp - 1) & 0xFFFF)
            elif cmd == Cmd.FRMW:  # every slave counts 1; the reader's data is lost
                wkc -= 1
                if adp == station and same:
                    buf[d0:w] = sent[d0:w]
            elif cmd in (Cmd.FPRD, Cmd.FPWR, Cmd.FPRW) and adp == station:
                wkc = 0
                if same:
                    buf[d0:w] = sent[d0:w]
            _WKC.pack_into(buf, w, max(wkc, 0))
            off = w + 2
            if not lf & FLAG_MORE:
                return

    def close(self) -> None:
        if self.is_open:
            try:
                self._txrx([Datagram(Cmd.BWR, 0, 0, REG_AL_CONTROL, struct.pack("<H", AlState.INIT))],
                           retries=2)
            except HalError:
                pass
        self.is_open = False
        self.transport.close()
