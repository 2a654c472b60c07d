"""The emulated ESCs command by command against the Beckhoff ESC datasheet (section I): the ADP
and working counter each command type comes back with, the data it reads and writes, and the
SII EEPROM interface's busy flag (0x0502) that a master must wait for."""
from collections import deque

import pytest

from footfall.hal.ethercat.frames import MAX_FRAME, Cmd, Datagram, auto_increment_address, decode_frame, encode_frame
from footfall.hal.ethercat.esc import (REG_SII_CONTROL, REG_SII_DATA, SII_BUSY, SII_ERROR_ACK, SII_READ, SII_VENDOR_WORD,
    STATION_BASE)
from footfall.hal.ethercat.segment import segment_for
from footfall.hal.ethercat.master import Master
from footfall.hal.interface import HalError
from footfall.sim_backends.ethercat_emulator import EmulatedSegment, IntegratorPhysics

N = 14  # HyQ: 12 drives, IMU, load cells
RAM = 0x0F00  # user RAM: no side effects
STATION = 0x0010


class Loopback:
    """A master's transport that hands each frame straight to the segment (no sockets)."""

    def __init__(self, seg):
        self.seg, self.q, self.url = seg, deque(), "loopback"

    def send(self, data):
        buf = bytearray(MAX_FRAME)
        buf[:len(data)] = data
        m = self.seg.process(buf, len(data))
        if m:
            self.q.append(bytes(buf[:m]))

    def recv_into(self, buf, timeout):
        if not self.q:
            return 0
        d = self.q.popleft()
        buf[:len(d)] = d
        return len(d)

    def drain(self):
        self.q.clear()

    def close(self):
        pass


@pytest.fixture
def seg(cfg):
    s = EmulatedSegment.for_robot(cfg, IntegratorPhysics(cfg))
    assert len(s.slaves) == N
    for i in range(N):  # station addresses 0x1001.., and a marker in each slave's user RAM
        exchange(s, Datagram(Cmd.APWR, 1, auto_increment_address(i), STATION,
                             (STATION_BASE + i).to_bytes(2, "little")))
        s.slaves[i].mem[RAM:RAM + 2] = bytes([0x10 + i, 0x01 << (i % 8)])
    return s


def exchange(seg, *datagrams):
    buf = bytearray(MAX_FRAME)
    raw = encode_frame(list(datagrams))
    buf[:len(raw)] = raw
    n = seg.process(buf, len(raw))
    assert n == len(raw)
    return decode_frame(buf[:n])


def ram(seg, i):
    return bytes(seg.slaves[i].mem[RAM:RAM + 2])


def marker(i):
    return bytes([0x10 + i, 0x01 << (i % 8)])


def or_all():
    lo = hi = 0
    for i in range(N):
        lo |= 0x10 + i
        hi |= 0x01 << (i % 8)
    return bytes([lo, hi])


W = b"\xAA\x55"
P3 = auto_increment_address(3)
S5 = STATION_BASE + 5
# command, ADP sent, data sent, ADP back, WKC back, data back, slaves whose RAM then holds W
# (None: not checked here; BRW, ARMW and FRMW have tests of their own below)
TABLE = [
    (Cmd.NOP, 0x1234, W, 0x1234, 0, W, ()),
    (Cmd.APRD, P3, b"", (P3 + N) & 0xFFFF, 1, marker(3), ()),
    (Cmd.APWR, P3, W, (P3 + N) & 0xFFFF, 1, W, (3,)),
    (Cmd.APRW, P3, W, (P3 + N) & 0xFFFF, 3, marker(3), (3,)),
    (Cmd.APRD, auto_increment_address(N), b"", 0, 0, bytes(2), ()),  # past the last slave
    (Cmd.FPRD, S5, b"", S5, 1, marker(5), ()),
    (Cmd.FPWR, S5, W, S5, 1, W, (5,)),
    (Cmd.FPRW, S5, W, S5, 3, marker(5), (5,)),
    (Cmd.FPRD, 0x7777, b"", 0x7777, 0, bytes(2), ()),  # no such station
    (Cmd.BRD, 0, b"", N, N, or_all(), ()),
    (Cmd.BWR, 0, W, N, N, W, tuple(range(N))),
    (Cmd.BRW, 0, W, N, 3 * N, None, None),
]


@pytest.mark.parametrize("cmd, adp, data, adp_back, wkc, data_back, written", TABLE,
                         ids=[f"{r[0].name}-{k}" for k, r in enumerate(TABLE)])
def test_physical_and_broadcast_commands(seg, cmd, adp, data, adp_back, wkc, data_back, written):
    (d,) = exchange(seg, Datagram(cmd, 9, adp, RAM, data, length=2))
    assert (d.cmd, d.idx, d.adp, d.ado, d.wkc) == (cmd, 9, adp_back, RAM, wkc)
    if data_back is not None:
        assert d.data == data_back
    for i in range(N if written is not None else 0):
        assert ram(seg, i) == (W if i in written else marker(i)), f"slave {i}"


def test_brw_ors_every_slave_and_writes_what_reached_it(seg):
    (d,) = exchange(seg, Datagram(Cmd.BRW, 1, 0, RAM, b"\x00\x00", length=2))
    assert (d.adp, d.wkc) == (N, 42)  # 14 slaves x (read 1 + write 2)
    assert d.data == or_all()
    acc = 0
    for i in range(N):  # slave i got the OR of the slaves before it
        assert int.from_bytes(ram(seg, i), "little") == acc
        acc |= int.from_bytes(marker(i), "little")


@pytest.mark.parametrize("reader", [0, 5])
def test_armw_one_reads_all_others_write(seg, reader):
    sent = b"\x77\x66"
    (d,) = exchange(seg, Datagram(Cmd.ARMW, 1, auto_increment_address(reader), RAM, sent))
    assert (d.adp, d.wkc) == ((auto_increment_address(reader) + N) & 0xFFFF, N)  # 1 read + 13 writes
    assert d.data == marker(reader)
    for i in range(N):  # before the reader: the master's data; after it: the reader's
        assert ram(seg, i) == (marker(i) if i == reader else sent if i < reader else marker(reader))


def test_frmw_distributes_the_reference_clock(seg):
    (d,) = exchange(seg, Datagram(Cmd.FRMW, 1, STATION_BASE, RAM, b"\x00\x00"))
    assert (d.adp, d.wkc) == (STATION_BASE, N)
    assert d.data == marker(0)
    assert all(ram(seg, i) == marker(0) for i in range(N))


def test_brd_of_al_status_counts_every_slave_and_increments_adp(seg):
    (d,) = exchange(seg, Datagram(Cmd.BRD, 1, 0, 0x0130, length=2))
    assert (d.adp, d.wkc, d.data) == (N, N, b"\x01\x00")  # all in INIT


def test_unplugged_slave_neither_counts_nor_increments(seg):
    seg.unplug(4)
    (b,) = exchange(seg, Datagram(Cmd.BRW, 1, 0, RAM, length=2))
    assert (b.adp, b.wkc) == (N - 1, 3 * (N - 1))
    (a,) = exchange(seg, Datagram(Cmd.APRD, 1, auto_increment_address(4), STATION, length=2))
    assert (a.wkc, a.data) == (1, (STATION_BASE + 5).to_bytes(2, "little"))  # position 4: the slave after the gap


# --------------------------------------------------------------------------- logical commands
@pytest.fixture
def op(cfg, seg):
    m = Master(segment_for(cfg), Loopback(seg), timeout_s=0.01)
    m.open()
    yield m, seg
    m.close()


def test_logical_commands_count_per_fmmu_direction(op):
    m, seg = op
    img = m.image
    n_in = sum(1 for s in m.slaves if s.in_size)  # 14
    n_out = sum(1 for s in m.slaves if s.out_size)  # 12 drives
    lrd, lwr, lrw = exchange(seg, Datagram.logical_cmd(Cmd.LRD, img.base, length=img.size),
                             Datagram.logical_cmd(Cmd.LWR, img.base, length=img.size),
                             Datagram.logical_cmd(Cmd.LRW, img.base, length=img.size))
    assert (lrd.wkc, lwr.wkc, lrw.wkc) == (n_in, n_out, 2 * n_out + n_in) == (14, 12, 38)
    assert lrw.wkc == img.expected_wkc
    assert (lrd.adp, lrd.ado) == (img.base & 0xFFFF, img.base >> 16)  # the address comes back as sent
    outs, = exchange(seg, Datagram.logical_cmd(Cmd.LRW, img.base, length=img.out_size))
    assert outs.wkc == 2 * n_out
    (none,) = exchange(seg, Datagram.logical_cmd(Cmd.LRW, img.base + img.size, length=8))
    assert none.wkc == 0


# --------------------------------------------------------------------------- SII EEPROM
def test_eeprom_is_busy_after_a_read_command(seg):
    cmd = Datagram(Cmd.FPWR, 1, S5, REG_SII_CONTROL, SII_READ.to_bytes(2, "little")
                   + SII_VENDOR_WORD.to_bytes(4, "little"))
    _, st = exchange(seg, cmd, Datagram(Cmd.FPRD, 1, S5, REG_SII_CONTROL, length=2))
    assert int.from_bytes(st.data, "little") & SII_BUSY
    st, data = exchange(seg, Datagram(Cmd.FPRD, 2, S5, REG_SII_CONTROL, length=2),
                        Datagram(Cmd.FPRD, 2, S5, REG_SII_DATA, length=8))
    assert int.from_bytes(st.data, "little") & SII_BUSY
    assert data.data == bytes(8)  # not there yet: a master that did not wait reads this
    st, data = exchange(seg, Datagram(Cmd.FPRD, 3, S5, REG_SII_CONTROL, length=2),
                        Datagram(Cmd.FPRD, 3, S5, REG_SII_DATA, length=8))
    assert not int.from_bytes(st.data, "little") & SII_BUSY
    d = seg.slaves[5].desc
    assert data.data == d.vendor_id.to_bytes(4, "little") + d.product_code.to_bytes(4, "little")


def test_master_waits_for_the_busy_flag(cfg, seg):
    m = Master(segment_for(cfg), Loopback(seg), timeout_s=0.01)
    m.open()
    assert m.sii_busy_polls > 0  # it saw the busy bit and waited: the check mattered
    m.close()


def test_master_reads_four_byte_escs(cfg, seg):
    for s in seg.slaves:
        s.sii_read_bytes = 4
        s._sii_status(0)
    m = Master(segment_for(cfg), Loopback(seg), timeout_s=0.01)
    m.open()
    m.close()


def test_eeprom_stuck_busy_is_named(cfg, seg):
    seg.slaves[2].sii_busy_frames = 10 ** 9
    m = Master(segment_for(cfg), Loopback(seg), timeout_s=0.01)
    m.sii_timeout_s = 0.02
    with pytest.raises(HalError, match=r"slave 2 .*SII EEPROM still busy after a read command"):
        m.open()


def test_eeprom_read_error_is_named(cfg, seg):
    m = Master(segment_for(cfg), Loopback(seg), timeout_s=0.01)
    m.open()
    with pytest.raises(HalError, match=r"slave 0 .*word 0x1000 failed.*missing acknowledge"):
        m.read_sii(0x1000)  # past the EEPROM: no acknowledge
    st = exchange(seg, Datagram(Cmd.FPRD, 1, STATION_BASE, REG_SII_CONTROL, length=2))[0]
    assert int.from_bytes(st.data, "little") & SII_ERROR_ACK
    assert len(m.read_sii(SII_VENDOR_WORD)[0]) == 8  # the next read clears the flag first
    m.close()
