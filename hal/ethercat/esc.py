"""The EtherCAT slave controller (ESC) as a master sees it: the register map, AL states and
status codes, the SII EEPROM's control bits, the FMMU and sync-manager layouts (names as in
Beckhoff's ESC datasheet, section II)."""
from __future__ import annotations

import enum
import struct

REG_TYPE = 0x0000
REG_STATION_ADDRESS = 0x0010
REG_AL_CONTROL = 0x0120
REG_AL_STATUS = 0x0130
REG_AL_STATUS_CODE = 0x0134
REG_SII_CONTROL = 0x0502  # u16 control/status, then u32 address at 0x0504, data at 0x0508
REG_SII_ADDRESS = 0x0504
REG_SII_DATA = 0x0508
REG_FMMU = 0x0600  # 16 bytes per FMMU
REG_SM = 0x0800  # 8 bytes per sync manager
REG_DC_SYSTEM_TIME = 0x0910  # u64 ns
# diagnosis of an EtherCAT-over-UDP segment, in the first slave's user RAM (the emulated gateway
# port): u16 frames from a source other than the segment's master (dropped, not executed),
# u16 frames of the master with an index out of its sequence, u32 + u16 the last foreign source
REG_DIAG = 0x0F80
DIAG = struct.Struct("<HHIH")
ESC_MEMORY = 0x2000
SM2_START = 0x1100  # process data outputs (master -> slave)
SM3_START = 0x1400  # process data inputs (slave -> master)
# 0x0502 EEPROM control/status (ESC datasheet section II): bit 6 the ESC reads 8 bytes per command
# (else 4), bits 8..10 the command (read 0x0100), bits 11..14 error flags (checksum, not loaded,
# missing acknowledge / invalid command, write enable), bit 15 busy
SII_R64 = 0x0040
SII_READ = 0x0100
SII_COMMAND = 0x0700
SII_ERROR_ACK = 0x2000
SII_ERROR_MASK = 0x7800
SII_BUSY = 0x8000
SII_VENDOR_WORD = 0x0008  # SII words 8..11: vendor id, product code (u32 each)
STATION_BASE = 0x1001
LOGICAL_BASE = 0x00010000

FMMU = struct.Struct("<IHBBHBBBxxx")  # log start, length, log start bit, log end bit, phys start, phys bit, type, activate
SM = struct.Struct("<HHBBBB")  # phys start, length, control, status, activate, PDI control
FMMU_READ = 1  # master reads: slave -> frame (inputs)
FMMU_WRITE = 2  # master writes: frame -> slave (outputs)
SM_CONTROL_OUT = 0x64  # buffered, ECAT writes, watchdog
SM_CONTROL_IN = 0x20  # buffered, ECAT reads


class AlState(enum.IntEnum):
    INIT = 0x01
    PRE_OP = 0x02
    BOOT = 0x03
    SAFE_OP = 0x04
    OP = 0x08


AL_ERROR = 0x10  # AL status bit 4: error indication; AL control bit 4: error acknowledge
AL_STATE_NAMES = {1: "INIT", 2: "PRE-OP", 3: "BOOT", 4: "SAFE-OP", 8: "OP"}


class AlCode(enum.IntEnum):
    """AL status codes (register 0x0134) a slave gives for a refused or left state (ETG.1000.6)."""
    NO_ERROR = 0x0000
    UNSPECIFIED = 0x0001
    INVALID_STATE_CHANGE = 0x0011
    UNKNOWN_STATE = 0x0012
    INVALID_MAILBOX_CONFIG = 0x0016
    INVALID_SM_CONFIG = 0x0017
    SM_WATCHDOG = 0x001B
    INVALID_OUTPUT_CONFIG = 0x001D
    INVALID_INPUT_CONFIG = 0x001E
    INVALID_DC_SYNC_CONFIG = 0x0030


AL_STATUS_CODES = {
    AlCode.NO_ERROR: "no error",
    AlCode.UNSPECIFIED: "unspecified error",
    AlCode.INVALID_STATE_CHANGE: "invalid requested state change",
    AlCode.UNKNOWN_STATE: "unknown requested state",
    AlCode.INVALID_MAILBOX_CONFIG: "invalid mailbox configuration",
    AlCode.INVALID_SM_CONFIG: "invalid sync manager configuration",
    AlCode.SM_WATCHDOG: "sync manager watchdog",
    AlCode.INVALID_OUTPUT_CONFIG: "invalid output configuration",
    AlCode.INVALID_INPUT_CONFIG: "invalid input configuration",
    AlCode.INVALID_DC_SYNC_CONFIG: "invalid DC SYNC configuration",
}


def al_state_name(status: int) -> str:
    name = AL_STATE_NAMES.get(status & 0x0F, f"state 0x{status & 0x0F:X}")
    return name + (" + ERROR" if status & AL_ERROR else "")


def al_code_text(code: int) -> str:
    return f"0x{code:04X} ({AL_STATUS_CODES.get(code, 'vendor specific')})"


AL_CODE_SM_WATCHDOG = AlCode.SM_WATCHDOG
