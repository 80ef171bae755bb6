"""The CiA 402 transition table, cross-checked with the `canopen` library's own table."""
from __future__ import annotations

import pytest
from canopen.profiles.p402 import State402 as CanopenState402
from hypothesis import given, settings, strategies as st

from drive_emulator.node import cia402
from protocol.od import Command402 as C
from protocol.od import State402 as S

NAMES = {"NOT READY TO SWITCH ON": S.NOT_READY_TO_SWITCH_ON,
         "SWITCH ON DISABLED": S.SWITCH_ON_DISABLED,
         "READY TO SWITCH ON": S.READY_TO_SWITCH_ON, "SWITCHED ON": S.SWITCHED_ON,
         "OPERATION ENABLED": S.OPERATION_ENABLED, "QUICK STOP ACTIVE": S.QUICK_STOP_ACTIVE,
         "FAULT REACTION ACTIVE": S.FAULT_REACTION_ACTIVE, "FAULT": S.FAULT}


AUTOMATIC = ("START", "NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE")  # 0, 1, 14
COMMANDED = sorted((p, cw) for p, cw in CanopenState402.TRANSITIONTABLE.items()
                   if p[0] not in AUTOMATIC)


def test_the_canopen_table_has_the_commanded_transitions():
    assert len(COMMANDED) == 13


@pytest.mark.parametrize("pair,cw", COMMANDED)
def test_every_commanded_transition_of_the_canopen_table(pair, cw):
    src, dst = pair
    prev = 0x00
    option = 6 if (src, dst) == ("QUICK STOP ACTIVE", "OPERATION ENABLED") else 2
    new, taken = cia402.step(NAMES[src], cia402.decode_command(cw, prev), option)
    assert new is NAMES[dst], (src, dst, hex(cw), taken)


@pytest.mark.parametrize("state", list(S))
def test_statusword_bits_decode_back_with_the_canopen_masks(state):
    sw = cia402.state_bits(state)
    assert cia402.state_from_statusword(sw) is state
    name = [n for n, (mask, bits) in CanopenState402.SW_MASK.items() if sw & mask == bits]
    assert [NAMES[n] for n in name] == [state]


def test_command_decoding_table():
    assert cia402.decode_command(0x06) is C.SHUTDOWN
    assert cia402.decode_command(0x07) is C.SWITCH_ON
    assert cia402.decode_command(0x0F) is C.ENABLE_OPERATION
    assert cia402.decode_command(0x00) is C.DISABLE_VOLTAGE
    assert cia402.decode_command(0x0D) is C.DISABLE_VOLTAGE      # bit 1 low wins
    assert cia402.decode_command(0x02) is C.QUICK_STOP
    assert cia402.decode_command(0x0B) is C.QUICK_STOP
    assert cia402.decode_command(0x80, 0x00) is C.FAULT_RESET
    assert cia402.decode_command(0x80, 0x80) is None              # level, not edge


def test_enable_from_ready_runs_3_then_4_and_quick_stop_option():
    assert cia402.step(S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION) == (S.OPERATION_ENABLED, (3, 4))
    assert cia402.step(S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, 2) == (S.QUICK_STOP_ACTIVE, ())
    assert cia402.step(S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, 6) == (S.OPERATION_ENABLED, (16,))


@pytest.mark.slow
@given(st.lists(st.integers(0, 0xFFFF), max_size=40), st.sampled_from([2, 6]))
@settings(max_examples=300, deadline=None)
def test_random_controlwords_only_take_table_transitions(cws, option):
    state, prev = S.SWITCH_ON_DISABLED, 0
    allowed = {(src, n): dst for (src, _), (dst, n) in cia402.TRANSITIONS.items()}
    for cw in cws:
        new, taken = cia402.step(state, cia402.decode_command(cw, prev), option)
        s = state
        for n in taken:
            assert (s, n) in allowed, (s, n)
            s = allowed[(s, n)]
        assert s is new
        assert new not in (S.FAULT, S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON)
        state, prev = new, cw
