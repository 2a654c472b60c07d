"""EtherCAT frame layout against hand-worked bytes."""
import pytest

from footfall.hal.ethercat.frames import (ETHERCAT_UDP_PORT, Cmd, CyclicFrame, Datagram,
                                          auto_increment_address, decode_frame, encode_frame)


def test_udp_port_is_88a4():
    assert ETHERCAT_UDP_PORT == 0x88A4 == 34980


def test_brd_al_status_bytes():
    # header: length 10 + 2 + 2 = 14 = 0x00E, type 1 -> 0x100E, little-endian 0E 10
    # datagram: cmd 07 BRD, idx 2A, ADP 0000, ADO 0130 -> 30 01, len 2 (last: no M bit), IRQ 0,
    #           data 00 00, WKC 00 00
    expected = bytes([0x0E, 0x10,
                      0x07, 0x2A, 0x00, 0x00, 0x30, 0x01, 0x02, 0x00, 0x00, 0x00,
                      0x00, 0x00,
                      0x00, 0x00])
    got = encode_frame([Datagram(Cmd.BRD, 0x2A, 0x0000, 0x0130, length=2)])
    assert got == expected


def test_two_datagrams_more_follows_and_logical_address():
    # APWR to position 1 (ADP = -1 = FFFF), register 0x0010 (station address) <- 0x1002,
    # then LRW at logical 0x00010000 with 4 bytes 01 02 03 04.
    # first len/flags: 2 | 0x8000 (more follows) = 0x8002 -> 02 80
    # logical address 0x00010000 little-endian: 00 00 01 00
    # total datagram bytes 14 + 16 = 30 = 0x1E -> header 1E 10
    expected = bytes([0x1E, 0x10,
                      0x02, 0x01, 0xFF, 0xFF, 0x10, 0x00, 0x02, 0x80, 0x00, 0x00,
                      0x02, 0x10,
                      0x00, 0x00,
                      0x0C, 0x02, 0x00, 0x00, 0x01, 0x00, 0x04, 0x00, 0x00, 0x00,
                      0x01, 0x02, 0x03, 0x04,
                      0x00, 0x00])
    got = encode_frame([
        Datagram(Cmd.APWR, 1, auto_increment_address(1), 0x0010, bytes([0x02, 0x10])),
        Datagram.logical_cmd(Cmd.LRW, 0x00010000, bytes([1, 2, 3, 4]), idx=2),
    ])
    assert got == expected


def test_fprd_bytes():
    # FPRD station 0x1001, AL status 0x0130, 6 bytes, idx 5: 10 + 6 + 2 = 18 = 0x12
    expected = bytes([0x12, 0x10,
                      0x04, 0x05, 0x01, 0x10, 0x30, 0x01, 0x06, 0x00, 0x00, 0x00,
                      0, 0, 0, 0, 0, 0,
                      0x00, 0x00])
    assert encode_frame([Datagram(Cmd.FPRD, 5, 0x1001, 0x0130, length=6)]) == expected


def test_decode_reply_with_working_counter():
    # the BRD above as it comes back from 14 slaves all in OP: data 08 00, WKC 14 = 0E 00
    reply = bytes([0x0E, 0x10, 0x07, 0x2A, 0x00, 0x00, 0x30, 0x01, 0x02, 0x00, 0x00, 0x00,
                   0x08, 0x00, 0x0E, 0x00])
    (d,) = decode_frame(reply)
    assert (d.cmd, d.idx, d.adp, d.ado, d.data, d.wkc) == (Cmd.BRD, 0x2A, 0, 0x0130, b"\x08\x00", 14)


def test_decode_two_datagrams_and_logical():
    raw = bytes([0x1E, 0x10,
                 0x02, 0x01, 0x0D, 0x00, 0x10, 0x00, 0x02, 0x80, 0x00, 0x00, 0x02, 0x10, 0x01, 0x00,
                 0x0C, 0x02, 0x00, 0x00, 0x01, 0x00, 0x04, 0x00, 0x00, 0x00, 0x0A, 0x0B, 0x0C, 0x0D,
                 0x26, 0x00])
    a, b = decode_frame(raw)
    assert a.cmd == Cmd.APWR and a.adp == 0x000D and a.wkc == 1 and a.data == b"\x02\x10"
    assert b.cmd == Cmd.LRW and b.logical == 0x00010000 and b.data == bytes([10, 11, 12, 13])
    assert b.wkc == 38


def test_round_trip_and_circulating_bit():
    dgs = [Datagram(Cmd.FPWR, 9, 0x1003, 0x0120, b"\x08\x00"),
           Datagram(Cmd.LRD, 9, 0x0000, 0x0001, length=5, circulating=True)]
    raw = encode_frame(dgs)
    assert raw[2 + 10 + 2 + 2 + 6:2 + 10 + 2 + 2 + 8] == bytes([0x05, 0x40])  # len 5 | C bit
    back = decode_frame(raw)
    assert [(d.cmd, d.adp, d.ado, d.size) for d in back] == [(5, 0x1003, 0x0120, 2), (10, 0, 1, 5)]
    assert back[1].circulating and not back[0].circulating


@pytest.mark.parametrize("raw", [b"\x0e", bytes([0x0E, 0x20]) + bytes(14), bytes([0x20, 0x10]) + bytes(14),
                                 bytes([0x0E, 0x10, 0x07, 0, 0, 0, 0x30, 0x01, 0x08, 0x00, 0, 0, 0, 0, 0, 0])])
def test_malformed_frames_raise(raw):
    with pytest.raises(ValueError):
        decode_frame(raw)


def test_cyclic_frame_offsets():
    f = CyclicFrame([Datagram.logical_cmd(Cmd.LRW, 0x10000, length=4),
                     Datagram(Cmd.BRD, 0, 0, 0x0130, length=2)])
    assert f.size == 2 + 16 + 14
    assert f.data_offset == [12, 28] and f.wkc_offset == [16, 30] and f.idx_offset == [3, 19]
    f.set_index(0x7E)
    assert decode_frame(bytes(f.buf))[1].idx == 0x7E
