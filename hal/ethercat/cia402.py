"""The CiA 402 drive profile (IEC 61800-7-201): state machine, controlword, statusword, PDOs.

The power state machine is a table (:data:`TRANSITIONS`): each row is (transition number, from
state, trigger, to state), the numbers being the profile's own. A trigger is a controlword
command (decoded by :func:`decode_controlword`) or an internal event of the drive (self-test
done, a fault, fault reaction done, quick stop done). The drive side (the emulator) runs
:class:`Cia402StateMachine`; the master side uses :func:`state_from_statusword` and
:func:`next_controlword` to bring a drive to *Operation enabled*.

Modes of operation (0x6060): cyclic synchronous torque (CST, 10) is the default: the host runs
the joint law and sends a target torque. Cyclic synchronous position (CSP, 8) is the option: the
drive runs PD on its own feedback, the gains being manufacturer objects 0x2010/0x2011 mapped
into the RxPDO, so the hybrid command (q_des, dq_des, kp, kd, tau_ff) maps one to one.
"""
from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np


class State(enum.IntEnum):
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


STATE_NAMES = {
    State.NOT_READY_TO_SWITCH_ON: "Not ready to switch on",
    State.SWITCH_ON_DISABLED: "Switch on disabled",
    State.READY_TO_SWITCH_ON: "Ready to switch on",
    State.SWITCHED_ON: "Switched on",
    State.OPERATION_ENABLED: "Operation enabled",
    State.QUICK_STOP_ACTIVE: "Quick stop active",
    State.FAULT_REACTION_ACTIVE: "Fault reaction active",
    State.FAULT: "Fault",
}


class Command(enum.IntEnum):
    """Controlword commands; DISABLE_OPERATION has the same bits as SWITCH_ON (0b0111)."""

    SHUTDOWN = 0
    SWITCH_ON = 1
    ENABLE_OPERATION = 2
    DISABLE_VOLTAGE = 3
    QUICK_STOP = 4
    FAULT_RESET = 5
    DISABLE_OPERATION = 1  # alias of SWITCH_ON: same controlword, transition 5 from Operation enabled


class Event(enum.IntEnum):
    """Internal triggers of the drive (not commanded by the controlword)."""

    POWER_ON = 10  # transition 0
    SELF_TEST_DONE = 11  # transition 1
    FAULT = 12  # transition 13, from any state
    FAULT_REACTION_DONE = 13  # transition 14
    QUICK_STOP_DONE = 14  # transition 12 (quick stop option codes 1..4)


# controlword bits
CW_SWITCH_ON = 0x0001
CW_ENABLE_VOLTAGE = 0x0002
CW_QUICK_STOP = 0x0004  # active low
CW_ENABLE_OPERATION = 0x0008
CW_FAULT_RESET = 0x0080
CW_HALT = 0x0100

CONTROLWORD = {
    Command.SHUTDOWN: 0x0006,
    Command.SWITCH_ON: 0x0007,
    Command.ENABLE_OPERATION: 0x000F,
    Command.DISABLE_VOLTAGE: 0x0000,
    Command.QUICK_STOP: 0x0002,
    Command.FAULT_RESET: 0x0080,
}

# statusword bits
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # 0 = quick stop active
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800

# (mask, value) per state, as the profile tabulates them
STATUSWORD_PATTERN = {
    State.NOT_READY_TO_SWITCH_ON: (0x004F, 0x0000),  # xxxx xxxx x0xx 0000
    State.SWITCH_ON_DISABLED: (0x004F, 0x0040),  # x1xx 0000
    State.READY_TO_SWITCH_ON: (0x006F, 0x0021),  # x01x 0001
    State.SWITCHED_ON: (0x006F, 0x0023),  # x01x 0011
    State.OPERATION_ENABLED: (0x006F, 0x0027),  # x01x 0111
    State.QUICK_STOP_ACTIVE: (0x006F, 0x0007),  # x00x 0111
    State.FAULT_REACTION_ACTIVE: (0x004F, 0x000F),  # x0xx 1111
    State.FAULT: (0x004F, 0x0008),  # x0xx 1000
}

_VOLTAGE_STATES = frozenset((State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                             State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE))


def statusword(state: State, *, remote: bool = True, target_reached: bool = False,
               warning: bool = False, internal_limit: bool = False) -> int:
    """The statusword a drive reports in ``state`` (voltage-enabled bit set when powered)."""
    sw = STATUSWORD_PATTERN[state][1]
    if state in _VOLTAGE_STATES:
        sw |= SW_VOLTAGE_ENABLED
    if remote:
        sw |= SW_REMOTE
    if target_reached:
        sw |= SW_TARGET_REACHED
    if warning:
        sw |= SW_WARNING
    if internal_limit:
        sw |= SW_INTERNAL_LIMIT
    return sw


_DECODE_ORDER = (State.FAULT_REACTION_ACTIVE, State.FAULT, State.QUICK_STOP_ACTIVE,
                 State.OPERATION_ENABLED, State.SWITCHED_ON, State.READY_TO_SWITCH_ON,
                 State.SWITCH_ON_DISABLED, State.NOT_READY_TO_SWITCH_ON)


def state_from_statusword(sw: int) -> State | None:
    """The state a statusword shows, None for a pattern the profile does not define."""
    for s in _DECODE_ORDER:
        m, v = STATUSWORD_PATTERN[s]
        if sw & m == v:
            return s
    return None


def decode_controlword(cw: int, previous: int = 0) -> Command:
    """The command in a controlword. Fault reset is the 0 -> 1 edge of bit 7."""
    if cw & CW_FAULT_RESET and not previous & CW_FAULT_RESET:
        return Command.FAULT_RESET
    if not cw & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE  # 0xxx xx0x
    if not cw & CW_QUICK_STOP:
        return Command.QUICK_STOP  # 0xxx x01x
    if not cw & CW_SWITCH_ON:
        return Command.SHUTDOWN  # 0xxx x110
    if not cw & CW_ENABLE_OPERATION:
        return Command.SWITCH_ON  # 0xxx 0111 (= disable operation)
    return Command.ENABLE_OPERATION  # 0xxx 1111


@dataclass(frozen=True)
class Transition:
    number: int
    source: State | None  # None: any state (transition 13)
    trigger: Command | Event
    target: State


S, C, E = State, Command, Event
TRANSITIONS: tuple[Transition, ...] = (
    Transition(0, None, E.POWER_ON, S.NOT_READY_TO_SWITCH_ON),
    Transition(1, S.NOT_READY_TO_SWITCH_ON, E.SELF_TEST_DONE, S.SWITCH_ON_DISABLED),
    Transition(2, S.SWITCH_ON_DISABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON),
    Transition(3, S.READY_TO_SWITCH_ON, C.SWITCH_ON, S.SWITCHED_ON),
    Transition(3, S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION, S.SWITCHED_ON),  # 3 then 4 next cycle
    Transition(4, S.SWITCHED_ON, C.ENABLE_OPERATION, S.OPERATION_ENABLED),
    Transition(5, S.OPERATION_ENABLED, C.DISABLE_OPERATION, S.SWITCHED_ON),
    Transition(6, S.SWITCHED_ON, C.SHUTDOWN, S.READY_TO_SWITCH_ON),
    Transition(7, S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    Transition(7, S.READY_TO_SWITCH_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED),
    Transition(8, S.OPERATION_ENABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON),
    Transition(9, S.OPERATION_ENABLED, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    Transition(10, S.SWITCHED_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    Transition(10, S.SWITCHED_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED),
    Transition(11, S.OPERATION_ENABLED, C.QUICK_STOP, S.QUICK_STOP_ACTIVE),
    Transition(12, S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    Transition(12, S.QUICK_STOP_ACTIVE, E.QUICK_STOP_DONE, S.SWITCH_ON_DISABLED),
    Transition(13, None, E.FAULT, S.FAULT_REACTION_ACTIVE),
    Transition(14, S.FAULT_REACTION_ACTIVE, E.FAULT_REACTION_DONE, S.FAULT),
    Transition(15, S.FAULT, C.FAULT_RESET, S.SWITCH_ON_DISABLED),
    Transition(16, S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, S.OPERATION_ENABLED),  # option codes 5..8
)
del S, C, E

_TABLE: dict[tuple, Transition] = {(t.source, t.trigger): t for t in TRANSITIONS}


def lookup(state: State, trigger) -> Transition | None:
    """The transition ``trigger`` fires in ``state``; None when it leaves the state as it is."""
    t = _TABLE.get((state, trigger))
    if t is None and trigger in (Event.FAULT, Event.POWER_ON):
        t = _TABLE.get((None, trigger))
    return t


class Cia402StateMachine:
    """The drive's power state machine, stepped once per cycle with the received controlword.

    ``quick_stop_option`` (0x605A): 1..4 leave Quick stop active for Switch on disabled once the
    motion has stopped (transition 12); 5..8 stay there, and Enable operation resumes (16).
    """

    def __init__(self, quick_stop_option: int = 2, self_test_cycles: int = 1):
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.quick_stop_option = quick_stop_option
        self._self_test = self_test_cycles
        self.previous_cw = 0
        self.error_code = 0  # 0x603F
        self.last_transition: int | None = 0
        self.history: list[int] = []  # transition numbers taken (for tests and reports)
        self._steady = False  # last step changed nothing and no internal event is pending
        self._sw = statusword(self.state)

    def _fire(self, trigger) -> bool:
        t = lookup(self.state, trigger)
        if t is None:
            return False
        if t.number == 16 and not 5 <= self.quick_stop_option <= 8:
            return False
        self.state = t.target
        self._sw = statusword(t.target)
        self._steady = False
        self.last_transition = t.number
        self.history.append(t.number)
        return True

    def fault(self, error_code: int) -> None:
        """A fault occurs (transition 13); ``error_code`` goes to 0x603F."""
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self.error_code = error_code
        self._fire(Event.FAULT)

    def step(self, controlword: int, stopped: bool = True) -> State:
        """One cycle: internal events first (self test, fault reaction, quick stop), then the command.

        ``stopped``: the motion has come to rest (ends fault reaction and quick stop).
        """
        if self._steady and controlword == self.previous_cw:
            return self.state  # the common cyclic case: same command, nothing to do
        s = self.state
        if s == State.NOT_READY_TO_SWITCH_ON:
            self._self_test -= 1
            if self._self_test <= 0:
                self._fire(Event.SELF_TEST_DONE)
            self.previous_cw = controlword
            return self.state
        if s == State.FAULT_REACTION_ACTIVE:
            if stopped:
                self._fire(Event.FAULT_REACTION_DONE)
            self.previous_cw = controlword
            return self.state
        cmd = decode_controlword(controlword, self.previous_cw)
        self.previous_cw = controlword
        if cmd == Command.FAULT_RESET and s == State.FAULT:
            self.error_code = 0
        fired = self._fire(cmd)
        if (not fired and s == State.QUICK_STOP_ACTIVE and stopped
                and 1 <= self.quick_stop_option <= 4):
            fired = self._fire(Event.QUICK_STOP_DONE)
        if not fired and self.state != State.QUICK_STOP_ACTIVE:
            self._steady = True
        return self.state

    @property
    def statusword(self) -> int:
        return self._sw


def next_controlword(state: State | None, previous: int) -> int:
    """What a master sends to move a drive towards Operation enabled from ``state``."""
    if state == State.FAULT:
        # fault reset is an edge: drop bit 7 first if it was already high
        return 0x0000 if previous & CW_FAULT_RESET else CONTROLWORD[Command.FAULT_RESET]
    if state == State.SWITCH_ON_DISABLED:
        return CONTROLWORD[Command.SHUTDOWN]
    if state == State.READY_TO_SWITCH_ON:
        return CONTROLWORD[Command.SWITCH_ON]
    if state in (State.SWITCHED_ON, State.OPERATION_ENABLED):
        return CONTROLWORD[Command.ENABLE_OPERATION]
    if state == State.QUICK_STOP_ACTIVE:
        return CONTROLWORD[Command.DISABLE_VOLTAGE]
    return 0x0000  # not ready / fault reaction: wait


# --------------------------------------------------------------------------- modes of operation
MODE_CSP = 8  # cyclic synchronous position
MODE_CSV = 9  # cyclic synchronous velocity
MODE_CST = 10  # cyclic synchronous torque
MODE_NAMES = {MODE_CSP: "CSP", MODE_CSV: "CSV", MODE_CST: "CST"}

# --------------------------------------------------------------------------- scaling (device units)
POSITION_UNIT = 1e-6  # rad per increment (0x6064, 0x607A: INTEGER32)
VELOCITY_UNIT = 1e-6  # rad/s per increment (0x606C, 0x60B1)
TORQUE_PER_MILLE = 1e-3  # 0x6071/0x6077/0x60B2 are per mille of the rated torque 0x6076
KP_UNIT = 0.1  # N m/rad per increment (0x2010, manufacturer-specific)
KD_UNIT = 0.01  # N m s/rad per increment (0x2011, manufacturer-specific)
DEFAULT_RATED_TORQUE = 10.0  # N m (0x6076): 0.01 N m resolution, +-327 N m range

# error codes (0x603F) the emulated drives raise
ERR_COMMUNICATION = 0x8130  # EtherCAT state left OP while enabled (life guard / heartbeat)
ERR_OVERCURRENT = 0x2310
ERR_POSITION_LIMIT = 0x8611


# --------------------------------------------------------------------------- PDO layouts
@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    name: str
    fmt: str  # struct code: H u16, h i16, b i8, i i32, I u32, f REAL32, Q u64


@dataclass(frozen=True)
class PdoLayout:
    """One PDO's mapping (0x1600.. RxPDO, 0x1A00.. TxPDO): packed little-endian entries."""

    index: int
    entries: tuple[PdoEntry, ...]

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct("<" + "".join(e.fmt for e in self.entries))

    @property
    def size(self) -> int:
        return self.struct.size

    @property
    def dtype(self) -> np.dtype:
        return np.dtype([(e.name, "<" + e.fmt.replace("f", "f4")) for e in self.entries])

    def names(self) -> list[str]:
        return [e.name for e in self.entries]


_E = PdoEntry
DRIVE_RXPDO = PdoLayout(0x1600, (
    _E(0x6040, 0, "controlword", "H"),
    _E(0x6060, 0, "mode", "b"),
    _E(0x6071, 0, "target_torque", "h"),
    _E(0x607A, 0, "target_position", "i"),
    _E(0x60B1, 0, "velocity_offset", "i"),
    _E(0x60B2, 0, "torque_offset", "h"),
    _E(0x2010, 0, "kp", "H"),
    _E(0x2011, 0, "kd", "H"),
))
DRIVE_TXPDO = PdoLayout(0x1A00, (
    _E(0x6041, 0, "statusword", "H"),
    _E(0x6061, 0, "mode_display", "b"),
    _E(0x6064, 0, "position", "i"),
    _E(0x606C, 0, "velocity", "i"),
    _E(0x6077, 0, "torque", "h"),
    _E(0x603F, 0, "error_code", "H"),
))
del _E
