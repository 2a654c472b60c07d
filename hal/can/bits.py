"""CAN frame lengths on the wire: nominal, worst-case stuffing, and exact (CRC-15 and stuff bits)."""
from __future__ import annotations

# classic CAN, standard id: SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15 (stuffed
# region 34 + 8n), then CRC delim 1, ACK 2, EOF 7, intermission 3.
NOMINAL_BITS = [47 + 8 * n for n in range(9)]
WORST_BITS = [47 + 8 * n + (34 + 8 * n - 1) // 4 for n in range(9)]
NOMINAL_BITS_EXT = [67 + 8 * n for n in range(9)]
WORST_BITS_EXT = [67 + 8 * n + (54 + 8 * n - 1) // 4 for n in range(9)]


def frame_bits(dlc: int, extended: bool = False) -> tuple:
    """(nominal, worst-case) bits on the wire of one classic data frame, interframe space included."""
    dlc = min(dlc, 8)
    if extended:
        return NOMINAL_BITS_EXT[dlc], WORST_BITS_EXT[dlc]
    return NOMINAL_BITS[dlc], WORST_BITS[dlc]


def _crc15(bits) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def frame_bits_exact(arbitration_id: int, data, extended: bool = False) -> int:
    """Exact bits of one classic data frame: CRC-15 computed, stuff bits counted, IFS included."""
    n = len(data)
    bits = [0]
    if extended:
        bits += [(arbitration_id >> (28 - i)) & 1 for i in range(11)] + [1, 1]  # SRR, IDE
        bits += [(arbitration_id >> (17 - i)) & 1 for i in range(18)] + [0, 0, 0]  # RTR r1 r0
    else:
        bits += [(arbitration_id >> (10 - i)) & 1 for i in range(11)] + [0, 0, 0]
    bits += [(n >> (3 - i)) & 1 for i in range(4)]
    for byte in data:
        bits += [(byte >> (7 - i)) & 1 for i in range(8)]
    crc = _crc15(bits)
    bits += [(crc >> (14 - i)) & 1 for i in range(15)]
    stuff, run, last = 0, 0, None
    for b in bits:
        if b == last:
            run += 1
        else:
            last, run = b, 1
        if run == 5:
            stuff += 1
            last, run = 1 - b, 1  # the stuff bit starts a new run
    return len(bits) + stuff + 13


# one 8-byte command frame (standard id): what the bus manager counts per frame sent
CMD_BITS_NOMINAL, CMD_BITS_WORST = frame_bits(8)
