"""The CiA 402 power drive state machine as data (pure).

:data:`TRANSITIONS` maps ``(state, command) -> (next state, transition number)``, keyed
by :class:`protocol.od.State402` and :class:`protocol.od.Command402` members; the
automatic transitions (0, 1, 12 after a quick stop completes, 13 on a fault, 14 at the
end of the fault reaction) are applied by the node. :func:`decode_command` reads a
controlword per the CiA 402 command table; :func:`step` applies a controlword until the
state is stable (so ``0x000F`` from READY TO SWITCH ON runs 3 then 4, as most drives do).
"""
from __future__ import annotations

from typing import Mapping

from protocol.od import STATE_BITS, Command402, State402, Statusword, state_from_statusword

S, C = State402, Command402

#: (from, command) -> (to, CiA 402 transition number)
TRANSITIONS: Mapping[tuple[State402, Command402], tuple[State402, int]] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): (S.SWITCHED_ON, 3),
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): (S.SWITCHED_ON, 3),
    (S.SWITCHED_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 4),
    (S.OPERATION_ENABLED, C.SWITCH_ON): (S.SWITCHED_ON, 5),
    (S.SWITCHED_ON, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, C.QUICK_STOP): (S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 12),
    (S.FAULT, C.FAULT_RESET): (S.SWITCH_ON_DISABLED, 15),
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 16),
}

#: States in which the servo loop is closed (the drive is "enabled").
ENABLED_STATES = frozenset({S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE})

#: Quick stop option codes (0x605A) after which the drive stays in QUICK STOP ACTIVE.
STAY_IN_QUICK_STOP = frozenset({5, 6, 7, 8})


def decode_command(controlword: int, previous: int = 0) -> Command402 | None:
    """The device control command of ``controlword`` (CiA 402 table 3).

    ``FAULT_RESET`` is a rising edge of bit 7 (needs the previous controlword).
    """
    cw = controlword & 0xFFFF
    if cw & 0x80 and not previous & 0x80:
        return C.FAULT_RESET
    if cw & 0x80:
        return None
    if cw & 0x02 == 0:
        return C.DISABLE_VOLTAGE
    if cw & 0x06 == 0x02:
        return C.QUICK_STOP
    if cw & 0x07 == 0x06:
        return C.SHUTDOWN
    if cw & 0x0F == 0x07:
        return C.SWITCH_ON
    if cw & 0x0F == 0x0F:
        return C.ENABLE_OPERATION
    return None


def step(state: State402, command: Command402 | None, quick_stop_option: int = 2
         ) -> tuple[State402, tuple[int, ...]]:
    """Apply ``command`` until stable; return the new state and the transitions taken.

    Transition 16 (quick stop active -> operation enabled) exists only for the quick
    stop option codes that stay in QUICK STOP ACTIVE (5-8).
    """
    taken: list[int] = []
    if command is None:
        return state, ()
    for _ in range(3):
        nxt = TRANSITIONS.get((state, command))
        if nxt is None:
            break
        if nxt[1] == 16 and quick_stop_option not in STAY_IN_QUICK_STOP:
            break
        state = nxt[0]
        taken.append(nxt[1])
        if command is C.FAULT_RESET:
            break
    return state, tuple(taken)


def state_bits(state: State402) -> int:
    """Statusword bits 0-6 for ``state`` (with bit 4 voltage enabled where powered)."""
    return STATE_BITS[state]


__all__ = ["TRANSITIONS", "ENABLED_STATES", "decode_command", "step", "state_bits",
           "state_from_statusword", "Statusword"]
