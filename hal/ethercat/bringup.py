"""The master's acyclic access during bring-up: every slave's SII EEPROM read as a real master
must (busy flag, error flags, 4- or 8-byte chunks), AL status read, and AL state requests waited
for, naming the slaves that lag or refuse."""
from __future__ import annotations

import struct
import time

from footfall.hal.interface import HalError

from .esc import (AL_ERROR, AL_STATE_NAMES, REG_AL_CONTROL, REG_AL_STATUS, REG_SII_CONTROL, REG_SII_DATA, SII_BUSY,
                  SII_ERROR_ACK, SII_ERROR_MASK, SII_R64, SII_READ, AlState, al_code_text, al_state_name)
from .frames import Cmd


class BringUpAccess:
    """Mixed into :class:`footfall.hal.ethercat.master.Master`: uses its ``_txrx`` (a frame of
    datagrams out and back, retried), ``_fp`` (an FP datagram to slave ``i``), ``describe``,
    ``exchange``, ``n`` and its time-outs ``sii_timeout_s`` and ``state_timeout_s``."""

    def _sii_idle(self, what: str) -> list[int]:
        """Poll every slave's EEPROM control/status (0x0502) until none is busy; returns them.
        HalError naming the slave that does not answer or stays busy past the deadline."""
        deadline = time.perf_counter() + self.sii_timeout_s
        while True:
            reply = self._txrx([self._fp(Cmd.FPRD, i, REG_SII_CONTROL, length=2) for i in range(self.n)])
            for i, d in enumerate(reply):
                if d.wkc != 1:
                    raise HalError(f"EtherCAT: {self.describe(i)} does not answer (reading its SII EEPROM "
                                   f"status {what})")
            status = [struct.unpack("<H", d.data)[0] for d in reply]
            busy = [i for i, st in enumerate(status) if st & SII_BUSY]
            if not busy:
                return status
            if time.perf_counter() > deadline:
                i = busy[0]
                raise HalError(f"EtherCAT: {self.describe(i)}: SII EEPROM still busy {what} after "
                               f"{self.sii_timeout_s * 1e3:.0f} ms (0x0502 = 0x{status[i]:04X})")
            self.sii_busy_polls += 1

    def read_sii(self, word: int, nbytes: int = 8) -> list[bytes]:
        """``nbytes`` of every slave's SII EEPROM from word address ``word``, as a master must
        read it: wait until the interface is not busy (clearing old error flags), write the read
        command and address to 0x0502/0x0504, wait until the busy bit (0x0502 bit 15) clears,
        check the error flags, then take the data from 0x0508 (8 bytes per command where the ESC
        says so in bit 6, else 4). HalError naming the slave on an error flag or a time-out."""
        status = self._sii_idle("before a read")
        stale = [i for i, st in enumerate(status) if st & SII_ERROR_MASK]
        if stale:  # writing command 0 clears the error flags of an earlier access
            self._txrx([self._fp(Cmd.FPWR, i, REG_SII_CONTROL, bytes(2)) for i in stale])
        chunk = 8 if all(st & SII_R64 for st in status) else 4
        out = [b""] * self.n
        for k in range(0, nbytes, chunk):
            addr = word + k // 2
            self._txrx([self._fp(Cmd.FPWR, i, REG_SII_CONTROL, struct.pack("<HI", SII_READ, addr))
                        for i in range(self.n)])
            status = self._sii_idle("after a read command")
            for i, st in enumerate(status):
                if st & SII_ERROR_MASK:
                    raise HalError(f"EtherCAT: {self.describe(i)}: SII EEPROM read of word 0x{addr:04X} "
                                   f"failed (0x0502 = 0x{st:04X}"
                                   + (": missing acknowledge or invalid command)" if st & SII_ERROR_ACK else ")"))
            reply = self._txrx([self._fp(Cmd.FPRD, i, REG_SII_DATA, length=chunk) for i in range(self.n)])
            for i, d in enumerate(reply):
                if d.wkc != 1:
                    raise HalError(f"EtherCAT: {self.describe(i)} does not answer (reading its SII EEPROM)")
                out[i] += d.data
        return [o[:nbytes] for o in out]

    def read_al_status(self) -> list[tuple[int, int]]:
        """(AL status, AL status code) of every slave (one frame of FPRDs)."""
        reply = self._txrx([self._fp(Cmd.FPRD, i, REG_AL_STATUS, length=6) for i in range(self.n)])
        out = []
        for d in reply:
            if d.wkc != 1:
                out.append((0, 0xFFFF))  # did not answer
            else:
                st, _, code = struct.unpack("<HHH", d.data)
                out.append((st, code))
        return out

    def request_state(self, state: AlState, ack: bool = True, cyclic: bool = False) -> None:
        """Ask every slave for ``state`` and wait for all of them; HalError names the laggards."""
        value = int(state) | (AL_ERROR if ack else 0)
        self._txrx([self._fp(Cmd.FPWR, i, REG_AL_CONTROL, struct.pack("<H", value)) for i in range(self.n)])
        deadline = time.perf_counter() + self.state_timeout_s
        while True:
            if cyclic:
                self.exchange(count_faults=False)
            status = self.read_al_status()
            bad = [(i, st, code) for i, (st, code) in enumerate(status) if st != int(state)]
            if not bad:
                return
            errored = [b for b in bad if b[1] & AL_ERROR or b[2] == 0xFFFF]
            if errored or time.perf_counter() > deadline:
                lines = []
                for i, st, code in (errored or bad):
                    if code == 0xFFFF:
                        lines.append(f"{self.describe(i)} does not answer")
                    else:
                        lines.append(f"{self.describe(i)} is in {al_state_name(st)}, AL status code "
                                     f"{al_code_text(code)}")
                raise HalError(f"EtherCAT: slaves did not reach {AL_STATE_NAMES[int(state)]}: "
                               + "; ".join(lines))
            time.sleep(0.001)
