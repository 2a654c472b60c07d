"""ESC command semantics: what the slaves of a segment do to a passing datagram (physical and
broadcast addressing), as the Beckhoff ESC datasheet (section I, "EtherCAT Datagram",
"Working Counter") and ETG.1000.4 say.

The datagram passes the slaves in wiring order; a slave that does not answer (unplugged) passes it
untouched. ``ADP`` is what comes back in the address field; WKC is what each executing slave adds
to the working counter (read +1, write +1; the read-write commands: read +1, write +2, both +3):

=======  ============================================  =====================  ==================
command  slaves that execute it                        ADP on return          WKC per slave
=======  ============================================  =====================  ==================
NOP      none                                          unchanged              0
APRD     the one that sees ADP 0 (reads)               + 1 per slave          1
APWR     the one that sees ADP 0 (writes)              + 1 per slave          1
APRW     the one that sees ADP 0 (reads, then writes)  + 1 per slave          3
FPRD     the one whose station address is ADP          unchanged              1
FPWR     the one whose station address is ADP          unchanged              1
FPRW     the one whose station address is ADP          unchanged              3
BRD      every slave (ORs its memory into the data)    + 1 per slave          1
BWR      every slave (writes)                          + 1 per slave          1
BRW      every slave (ORs, writes the data it got)     + 1 per slave          3
ARMW     the one that sees ADP 0 reads, all others     + 1 per slave          1
         write the data as it reaches them
FRMW     the one whose station address is ADP reads,   unchanged              1
         all others write
LRD      slaves with a read FMMU in the area           unchanged (address)    1
LWR      slaves with a write FMMU in the area          unchanged (address)    1
LRW      slaves with a read and/or write FMMU in       unchanged (address)    read 1, write 2,
         the area                                                             both 3
=======  ============================================  =====================  ==================

So for the 14 slaves of HyQ's segment: BRD/BWR 14, BRW 42, ARMW/FRMW 14 (the DC reference
clock's time: 1 read + 13 writes), APRW/FPRW 3. The logical commands go through the FMMUs and
are executed by :class:`footfall.sim_backends.ethercat_emulator.EmulatedSegment`; the rest by
:func:`execute` here. A slave is anything with ``present``, ``station``, ``read(ado, n)`` (bytes or
a view, ``n`` long) and ``write(ado, data)``.
"""
from __future__ import annotations

from footfall.hal.ethercat.frames import Cmd

AUTO_INCREMENT = frozenset((Cmd.APRD, Cmd.APWR, Cmd.APRW, Cmd.ARMW))
CONFIGURED = frozenset((Cmd.FPRD, Cmd.FPWR, Cmd.FPRW, Cmd.FRMW))
BROADCAST = frozenset((Cmd.BRD, Cmd.BWR, Cmd.BRW))
PHYSICAL = AUTO_INCREMENT | CONFIGURED
READ_MULTIPLE_WRITE = frozenset((Cmd.ARMW, Cmd.FRMW))
_READS = frozenset((Cmd.APRD, Cmd.FPRD, Cmd.BRD))
_WRITES = frozenset((Cmd.APWR, Cmd.FPWR, Cmd.BWR))

# working counter per executing slave, per the datasheet (logical: per FMMU direction, see above)
WKC_PER_SLAVE = {Cmd.NOP: 0, Cmd.APRD: 1, Cmd.APWR: 1, Cmd.APRW: 3, Cmd.FPRD: 1, Cmd.FPWR: 1,
                 Cmd.FPRW: 3, Cmd.BRD: 1, Cmd.BWR: 1, Cmd.BRW: 3, Cmd.ARMW: 1, Cmd.FRMW: 1}


def _or_into(buf, d0: int, ln: int, data) -> None:
    if ln:
        acc = int.from_bytes(buf[d0:d0 + ln], "little") | int.from_bytes(data, "little")
        buf[d0:d0 + ln] = acc.to_bytes(ln, "little")


def execute(slaves, cmd: int, adp: int, ado: int, buf: bytearray, d0: int, ln: int,
            wkc: int) -> tuple[int, int]:
    """Pass the physical or broadcast datagram whose data is ``buf[d0:d0 + ln]`` through
    ``slaves`` (in wiring order): the data is changed in place; returns (ADP, WKC) as the
    datagram comes back. Any other command passes untouched."""
    end = d0 + ln
    if cmd in BROADCAST:
        for s in slaves:
            if not s.present:
                continue
            adp = (adp + 1) & 0xFFFF
            if cmd == Cmd.BWR:
                s.write(ado, bytes(buf[d0:end]))
                wkc += 1
            elif cmd == Cmd.BRD:
                _or_into(buf, d0, ln, s.read(ado, ln))
                wkc += 1
            else:  # BRW: OR the memory into the data, write the data as it reached this slave
                incoming = bytes(buf[d0:end])
                _or_into(buf, d0, ln, bytes(s.read(ado, ln)))
                s.write(ado, incoming)
                wkc += 3
        return adp, wkc
    if cmd not in PHYSICAL:
        return adp, wkc
    auto = cmd in AUTO_INCREMENT
    rmw = cmd in READ_MULTIPLE_WRITE
    for s in slaves:
        if not s.present:
            continue
        hit = (adp == 0) if auto else (adp == s.station)
        if auto:
            adp = (adp + 1) & 0xFFFF
        if rmw:
            if hit:
                buf[d0:end] = s.read(ado, ln)
            else:
                s.write(ado, bytes(buf[d0:end]))
            wkc += 1
            continue
        if not hit:
            continue
        if cmd in _READS:
            buf[d0:end] = s.read(ado, ln)
            wkc += 1
        elif cmd in _WRITES:
            s.write(ado, bytes(buf[d0:end]))
            wkc += 1
        else:  # APRW/FPRW: the old content comes back, the datagram's data is written
            old = bytes(s.read(ado, ln))
            s.write(ado, bytes(buf[d0:end]))
            buf[d0:end] = old
            wkc += 3
    return adp, wkc
