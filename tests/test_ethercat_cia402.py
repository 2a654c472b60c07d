"""CiA 402: every transition of the table and the statusword of every state."""
import pytest

from footfall.hal.ethercat import cia402
from footfall.hal.ethercat.cia402 import (CONTROLWORD, TRANSITIONS, Cia402StateMachine, Command, Event,
                                          State, decode_controlword, next_controlword,
                                          state_from_statusword, statusword)

# statusword per state as a drive reports it (remote bit 9 set), worked out by hand from the profile:
# bit 0 ready, 1 switched on, 2 op enabled, 3 fault, 4 voltage enabled, 5 quick stop (low active),
# 6 switch on disabled, 9 remote
STATUSWORDS = {
    State.NOT_READY_TO_SWITCH_ON: 0x0200,  # xxxx xxxx x0xx 0000
    State.SWITCH_ON_DISABLED: 0x0240,  # x1xx 0000
    State.READY_TO_SWITCH_ON: 0x0231,  # x01x 0001 + voltage
    State.SWITCHED_ON: 0x0233,  # x01x 0011 + voltage
    State.OPERATION_ENABLED: 0x0237,  # x01x 0111 + voltage
    State.QUICK_STOP_ACTIVE: 0x0217,  # x00x 0111 + voltage
    State.FAULT_REACTION_ACTIVE: 0x021F,  # x0xx 1111 + voltage
    State.FAULT: 0x0208,  # x0xx 1000
}


@pytest.mark.parametrize("state", list(State))
def test_statusword_per_state(state):
    assert statusword(state) == STATUSWORDS[state]
    assert state_from_statusword(STATUSWORDS[state]) == state
    # manufacturer / target-reached / warning bits do not change the decoded state
    assert state_from_statusword(STATUSWORDS[state] | 0xC480) == state


def test_controlword_commands_by_hand():
    assert CONTROLWORD[Command.SHUTDOWN] == 0b0110
    assert CONTROLWORD[Command.SWITCH_ON] == 0b0111
    assert CONTROLWORD[Command.ENABLE_OPERATION] == 0b1111
    assert CONTROLWORD[Command.DISABLE_VOLTAGE] == 0b0000
    assert CONTROLWORD[Command.QUICK_STOP] == 0b0010
    assert CONTROLWORD[Command.FAULT_RESET] == 0x80
    assert decode_controlword(0x0006) == Command.SHUTDOWN
    assert decode_controlword(0x000E) == Command.SHUTDOWN  # x110: bit 3 is don't care
    assert decode_controlword(0x0007) == Command.SWITCH_ON == Command.DISABLE_OPERATION
    assert decode_controlword(0x000F) == Command.ENABLE_OPERATION
    assert decode_controlword(0x000D) == Command.DISABLE_VOLTAGE  # xx0x
    assert decode_controlword(0x000B) == Command.QUICK_STOP  # x01x
    assert decode_controlword(0x0080, previous=0x0000) == Command.FAULT_RESET
    assert decode_controlword(0x0080, previous=0x0080) == Command.DISABLE_VOLTAGE  # no edge


def _machine_in(state: State, quick_stop_option: int = 2) -> Cia402StateMachine:
    m = Cia402StateMachine(quick_stop_option)
    m.state = state
    m._sw = statusword(state)
    return m


def _apply(m: Cia402StateMachine, trigger):
    if trigger == Event.FAULT:
        m.fault(0x2310)
    elif trigger == Event.SELF_TEST_DONE:
        m.step(0)
    elif trigger == Event.FAULT_REACTION_DONE:
        m.step(0, stopped=True)
    elif trigger == Event.QUICK_STOP_DONE:
        m.step(CONTROLWORD[Command.ENABLE_OPERATION], stopped=True)
    elif trigger == Event.POWER_ON:
        return
    else:
        m.step(CONTROLWORD[trigger], stopped=False)


ROWS = [t for t in TRANSITIONS if t.number != 0]


@pytest.mark.parametrize("t", ROWS, ids=[f"{t.number}:{t.source and t.source.name}-{t.trigger.name}" for t in ROWS])
def test_every_transition(t):
    sources = [t.source] if t.source is not None else [s for s in State if s not in
                                                       (State.FAULT, State.FAULT_REACTION_ACTIVE)]
    for src in sources:
        m = _machine_in(src, quick_stop_option=6 if t.number == 16 else 2)
        _apply(m, t.trigger)
        assert m.state == t.target, (src, t)
        assert m.statusword == STATUSWORDS[t.target]
        assert m.last_transition == t.number


def test_power_on_is_not_ready_then_switch_on_disabled():
    m = Cia402StateMachine()
    assert m.state == State.NOT_READY_TO_SWITCH_ON and m.statusword == 0x0200
    m.step(0)
    assert m.state == State.SWITCH_ON_DISABLED


def test_full_enable_sequence_and_switch_on_plus_enable():
    m = Cia402StateMachine()
    m.step(0)
    for cw, st in [(0x06, State.READY_TO_SWITCH_ON), (0x0F, State.SWITCHED_ON),  # 3, then 4 next cycle
                   (0x0F, State.OPERATION_ENABLED), (0x0F, State.OPERATION_ENABLED)]:
        assert m.step(cw) == st
    assert m.history == [1, 2, 3, 4]


def test_quick_stop_option_2_goes_to_switch_on_disabled_when_stopped():
    m = _machine_in(State.OPERATION_ENABLED)
    m.step(0x02)
    assert m.state == State.QUICK_STOP_ACTIVE
    m.step(0x02, stopped=False)
    assert m.state == State.QUICK_STOP_ACTIVE  # still braking
    m.step(0x02, stopped=True)
    assert m.state == State.SWITCH_ON_DISABLED and m.last_transition == 12


def test_enable_from_quick_stop_needs_option_5_to_8():
    m = _machine_in(State.QUICK_STOP_ACTIVE, quick_stop_option=2)
    m.step(0x0F, stopped=False)
    assert m.state == State.QUICK_STOP_ACTIVE


def test_fault_reset_needs_an_edge_and_clears_error_code():
    m = _machine_in(State.OPERATION_ENABLED)
    m.fault(0x2310)
    assert m.state == State.FAULT_REACTION_ACTIVE and m.error_code == 0x2310
    m.step(0x0F, stopped=False)
    assert m.state == State.FAULT_REACTION_ACTIVE
    m.step(0x0F, stopped=True)
    assert m.state == State.FAULT
    m.step(0x0F)  # enable does nothing in Fault
    assert m.state == State.FAULT
    m.step(0x80)
    assert m.state == State.SWITCH_ON_DISABLED and m.error_code == 0


def test_commands_without_a_transition_keep_the_state():
    m = _machine_in(State.SWITCH_ON_DISABLED)
    for cw in (0x07, 0x0F, 0x02, 0x00):
        m.step(cw)
        assert m.state == State.SWITCH_ON_DISABLED


def test_master_side_enable_helper_reaches_operation_enabled_from_fault():
    m = _machine_in(State.FAULT)
    cw = 0x80  # pretend bit 7 was already high: the helper must drop it first
    for _ in range(10):
        cw = next_controlword(state_from_statusword(m.statusword), cw)
        m.step(cw)
    assert m.state == State.OPERATION_ENABLED


def test_pdo_layout_sizes():
    assert cia402.DRIVE_RXPDO.size == 2 + 1 + 2 + 4 + 4 + 2 + 2 + 2
    assert cia402.DRIVE_TXPDO.size == 2 + 1 + 4 + 4 + 2 + 2
    assert cia402.DRIVE_RXPDO.dtype.itemsize == cia402.DRIVE_RXPDO.size
    assert [e.index for e in cia402.DRIVE_TXPDO.entries][:2] == [0x6041, 0x6061]
