"""CiA 402 device control: the power drive state machine, controlword and statusword,
modes of operation, the actual values and the monitors (following error, quick stop).

The state machine itself is the table of :mod:`drive_emulator.node.cia402`; this
feature applies it to the controlword (0x6040), keeps the drive's loop open or closed
with the state, and writes the statusword (0x6041). Each mode of operation (0x6060) is
an :class:`~drive_emulator.node.features.modes.OperationMode` given to the constructor
(profile position and cyclic synchronous position by default); a new mode is a new
module with one such class.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from drive_emulator.node import cia402
from drive_emulator.node.features.base import Feature, Key, Stored, abort
from drive_emulator.node.frame import Frame
from protocol.od import (
    FOLLOWING_ERROR_OFF, EmcyCode, Entry, ErrorRegister, Index, ModeOfOperation, SdoAbort,
    State402, Statusword,
)

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode
    from drive_emulator.node.features.modes import OperationMode
    from drive_emulator.sim.drive import CycleResult

S = State402
#: CiA 402 transition 15 (fault reset)
_FAULT_RESET = 15
_I32 = (-(1 << 31), (1 << 31) - 1)
_I16 = (-(1 << 15), (1 << 15) - 1)


def saturate(x: float, lo: int, hi: int) -> int:
    """``x`` rounded and clipped to [lo, hi] (a non-finite value to the bound it points
    at, NaN to 0)."""
    if not math.isfinite(x):
        return hi if x > 0 else lo if x < 0 else 0
    return int(max(lo, min(hi, round(x))))


class DeviceControl(Feature):
    """The CiA 402 state machine around the drive, with its modes of operation.

    Parameters
    ----------
    node : DriveNode
    modes : sequence of OperationMode classes
        The modes this drive runs; each is built with this feature.
    """

    def __init__(self, node: "DriveNode", modes: Sequence[type["OperationMode"]]) -> None:
        super().__init__(node)
        self.modes: dict[int, OperationMode] = {}
        for cls in modes:
            m = cls(self)
            if m.code in self.modes or m.code == ModeOfOperation.NO_MODE:
                raise ValueError(f"mode of operation {m.code} given twice (or 0)")
            self.modes[int(m.code)] = m
        self.state = S.NOT_READY_TO_SWITCH_ON
        self._cw_prev = 0
        self._fe_time = 0.0
        self._fe_flag = False
        self._no_set = False            # enable refused for want of a controller set
        self._pos_prev: float | None = None
        node.add_write_callback(Index.CONTROLWORD, self._write_controlword)
        node.add_write_callback(Index.MODES_OF_OPERATION, self._write_mode)
        node.add_read_callback(Index.SUPPORTED_MODES, self._read_supported_modes)

    # -------------------------------------------------------------- helpers
    @property
    def increments(self) -> float:
        """Position increments per plant output unit."""
        return self.node.config.increments_per_unit

    @property
    def enabled(self) -> bool:
        """The loop is closed (OPERATION ENABLED or QUICK STOP ACTIVE)."""
        return self.state in cia402.ENABLED_STATES

    @property
    def mode(self) -> "OperationMode | None":
        """The mode shown in 0x6061 (None for no mode)."""
        return self.modes.get(int(self.node.values.get((Index.MODES_DISPLAY, 0), 0)))

    # ----------------------------------------------------------- life cycle
    def drive_built(self) -> None:
        self._pos_prev = None

    def drive_rebuilt(self, saved: Mapping[Key, Any]) -> None:
        self.node.drive.enabled = False

    def reset_application(self, stored: Stored) -> None:
        self.state = S.NOT_READY_TO_SWITCH_ON
        self._cw_prev = 0
        self._fe_time = 0.0
        self._fe_flag = False
        self._no_set = False
        for m in self.modes.values():
            m.power_on()
        self.node.drive.enabled = False
        self.set_state(S.SWITCH_ON_DISABLED)            # transition 1 (automatic)

    # --------------------------------------------------------------- states
    def set_state(self, new: State402) -> None:
        """Enter ``new``: open or close the loop, start a quick stop, statusword."""
        old = self.state
        self.state = new
        d = self.node.drive
        if new in cia402.ENABLED_STATES and old not in cia402.ENABLED_STATES:
            d.enabled = True
            for m in self.modes.values():
                m.enabled()
        elif new not in cia402.ENABLED_STATES and old in cia402.ENABLED_STATES:
            d.enabled = False
        if new is S.QUICK_STOP_ACTIVE and old is not S.QUICK_STOP_ACTIVE:
            d.quick_stop(self.node.values[(Index.QUICK_STOP_DECELERATION, 0)]
                         / self.increments)
        self.update_statusword()

    def fault(self, code: EmcyCode, register: ErrorRegister) -> list[Frame]:
        """Fault reaction (transitions 13, 14) with its EMCY; once until a reset."""
        if self.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return []
        self.set_state(S.FAULT_REACTION_ACTIVE)         # transition 13
        self.node.values[(Index.ERROR_CODE, 0)] = int(code)
        frame = self.node.emcy(code, register)
        self.set_state(S.FAULT)                          # transition 14: drive disabled
        return [frame]

    def update_statusword(self) -> None:
        v = self.node.values
        sw = cia402.state_bits(self.state) | Statusword.REMOTE
        mode = self.mode
        if mode is not None:
            sw |= mode.status_bits()
        if self._fe_flag:
            sw |= Statusword.FOLLOWING_ERROR
        if v.get((Index.ERROR_REGISTER, 0), 0) and self.state is not S.FAULT:
            sw |= Statusword.WARNING       # an error was reported by EMCY (0x1001 != 0)
        v[(Index.STATUSWORD, 0)] = int(sw)

    # -------------------------------------------------------------- objects
    def _write_controlword(self, e: Entry, value: Any) -> list[Frame]:
        cw = int(value)
        out: list[Frame] = []
        prev = self._cw_prev
        self._cw_prev = cw
        cmd = cia402.decode_command(cw, prev)
        new, taken = cia402.step(self.state, cmd,
                                 int(self.node.values[(Index.QUICK_STOP_OPTION, 0)]))
        self.node.values[(Index.CONTROLWORD, 0)] = cw
        if new in cia402.ENABLED_STATES and not self.enabled \
                and not self.node.drive.has_params:
            # refused, visibly and the same by SDO or RPDO: the state stays, 0x603F
            # and the EMCY say why, the statusword warning bit stays on until a commit
            out.extend(self._refuse_without_set())
            for m in self.modes.values():
                m.controlword(cw, prev)
            self.update_statusword()
            return out
        if taken:
            if _FAULT_RESET in taken:
                self.node.values[(Index.ERROR_CODE, 0)] = 0
                self._fe_flag = False
                out.append(self.node.emcy(EmcyCode.ERROR_RESET, 0))
            self.set_state(new)
        for m in self.modes.values():          # every mode sees the controlword
            m.controlword(cw, prev)
        self.update_statusword()
        return out

    def _refuse_without_set(self) -> list[Frame]:
        """Enable operation asked for, but no controller set is active: the drive stays
        where it is, 0x603F = 0x6320 (parameter error), EMCY 0x6320 once (until a
        commit clears it), statusword bit 7 (warning) through 0x1001."""
        if self._no_set:
            return []
        self._no_set = True
        self.node.values[(Index.ERROR_CODE, 0)] = int(EmcyCode.PARAMETER_ERROR)
        return [self.node.emcy(EmcyCode.PARAMETER_ERROR, ErrorRegister.GENERIC)]

    def set_available(self) -> list[Frame]:
        """A controller set was committed: clear the 'no set' warning (EMCY error reset)."""
        if not self._no_set:
            return []
        self._no_set = False
        if self.state is not S.FAULT:
            self.node.values[(Index.ERROR_CODE, 0)] = 0
        frame = self.node.emcy(EmcyCode.ERROR_RESET, 0)
        self.update_statusword()
        return [frame]

    def _write_mode(self, e: Entry, value: Any) -> list[Frame]:
        code = int(value)
        if code != ModeOfOperation.NO_MODE and code not in self.modes:
            known = ", ".join(f"{m.code} {m.label}" for m in self.modes.values())
            raise abort(SdoAbort.INVALID_VALUE, f"mode {value} not supported (0, {known})")
        self.node.values[(Index.MODES_OF_OPERATION, 0)] = code
        self.node.values[(Index.MODES_DISPLAY, 0)] = code
        for m in self.modes.values():
            m.selected()
        self.update_statusword()
        return []

    def _read_supported_modes(self, e: Entry) -> int:
        """0x6502: bit (code - 1) for each mode this drive runs (CiA 402)."""
        bits = 0
        for code in self.modes:
            bits |= 1 << (code - 1)
        return bits

    # ----------------------------------------------------------------- cycle
    def before_cycle(self) -> None:
        for m in self.modes.values():
            m.before_cycle()

    def after_cycle(self, result: "CycleResult", now: float) -> list[Frame]:
        out: list[Frame] = []
        v = self.node.values
        inc = self.increments
        pos = float(result.position_actual)
        ref = float(result.reference)
        dt = self.node.cycle_period
        vel = 0.0 if self._pos_prev is None or dt <= 0 else (pos - self._pos_prev) / dt
        self._pos_prev = pos
        fe = ref - pos
        v[(Index.POSITION_ACTUAL, 0)] = saturate(pos * inc, *_I32)
        v[(Index.POSITION_DEMAND, 0)] = saturate(ref * inc, *_I32)
        v[(Index.TORQUE_DEMAND, 0)] = saturate(float(result.command) * 1e6
                                               / v[(Index.RATED_TORQUE, 0)], *_I16)
        v[(Index.VELOCITY_ACTUAL, 0)] = saturate(vel * inc, *_I32)
        v[(Index.FOLLOWING_ERROR_ACTUAL, 0)] = saturate(fe * inc, *_I32)
        v[(Index.FOLLOWING_ERROR_16, 0)] = saturate(fe * inc, *_I16)
        # following error monitor (0x6065 window, 0x6066 time out)
        window = v[(Index.FOLLOWING_ERROR_WINDOW, 0)]
        if self.state is S.OPERATION_ENABLED and window != FOLLOWING_ERROR_OFF \
                and abs(fe * inc) > window:
            self._fe_time += dt
            self._fe_flag = True
            if self._fe_time * 1000.0 >= v[(Index.FOLLOWING_ERROR_TIMEOUT, 0)] - 1e-9:
                out.extend(self.fault(EmcyCode.FOLLOWING_ERROR, ErrorRegister.DEVICE_PROFILE))
        else:
            self._fe_time = 0.0
            self._fe_flag = False
        # quick stop completion (transition 12 for option codes 0-4)
        if self.state is S.QUICK_STOP_ACTIVE and self.node.drive.move_done \
                and v[(Index.QUICK_STOP_OPTION, 0)] not in cia402.STAY_IN_QUICK_STOP:
            self.set_state(S.SWITCH_ON_DISABLED)
        for m in self.modes.values():
            m.after_cycle(pos * inc, dt)
        self.update_statusword()
        return out
