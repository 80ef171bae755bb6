"""CiA 402 device control: the power drive state machine, controlword and statusword,
modes of operation, the actual values and the monitors (following error, quick stop,
runaway, software position limits), and the abort connection option code (0x6007).

The state machine itself is the table of :mod:`drive_emulator.node.cia402`; this
feature applies it to the controlword (0x6040), keeps the drive's loop open or closed
with the state, and writes the statusword (0x6041). Each mode of operation (0x6060) is
an :class:`~drive_emulator.node.features.modes.OperationMode` given to the constructor
(profile position, profile velocity and the cyclic synchronous position, velocity and
torque modes by default); a new mode is a new module with one such class. The feature
closes the loop the active mode runs on (:meth:`DeviceControl.loop_wanted`) and applies
what every mode shares: the max torque 0x6072, the torque offset 0x60B2 of the cyclic
synchronous modes, the actual values 0x6064, 0x606B, 0x606C, 0x6074, 0x6077, and
statusword bit 11 (internal limit active) while the command saturates or a set-point is
limited.

Fault reactions of the monitors:

* a non-finite loop state (position, reference or command NaN / inf): FAULT, EMCY 0x6100
  (internal software), the simulated plant reset to rest;
* a runaway: |position| or |velocity| past what 0x6064 / 0x606C can show (INTEGER32
  increments): FAULT, EMCY 0x8500 (position control), the plant reset;
* a following error past 0x6065 for 0x6066 ms in a position mode (PP, CSP): FAULT,
  EMCY 0x8611;
* the actual position past the software position limits 0x607D by more than the
  position window 0x6067 while enabled: FAULT, EMCY 0x8500 (the plant stays where it
  is). Before that the modes keep the demand inside them: PP and CSP limit the target,
  PV and CSV stop on the quick stop deceleration so as to end on the limit (bit 11);
* the master lost (heartbeat consumer timeout, or NMT STOP) while enabled: 0x6007.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from drive_emulator.control.trajectory import limit_stop
from drive_emulator.node import cia402
from drive_emulator.node.features.base import Feature, Key, Stored, abort
from drive_emulator.node.frame import Frame
from protocol.od import (
    FOLLOWING_ERROR_OFF, Command402, EmcyCode, Entry, ErrorRegister, Index, Loop,
    ModeOfOperation, NmtState, SdoAbort, State402, StopOption, Statusword,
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
#: 0x6007 abort connection option codes (CiA 402)
ABORT_NONE, ABORT_FAULT, ABORT_DISABLE_VOLTAGE, ABORT_QUICK_STOP = 0, 1, 2, 3
#: 0x607D sub-indices
_LIMIT_MIN, _LIMIT_MAX = 1, 2
#: 0x6072 at this value limits nothing besides the drive's configured torque limit
MAX_TORQUE_OFF = 0x7FFF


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
        self._torque_limit: float | None = None
        self._torque_offset = 0.0
        # a shutdown / disable operation waiting for the slow down ramp (0x605B / 0x605C)
        self._pending: tuple[Command402, State402] | None = None
        node.add_write_callback(Index.CONTROLWORD, self._write_controlword)
        node.add_write_callback(Index.MODES_OF_OPERATION, self._write_mode)
        node.add_read_callback(Index.SUPPORTED_MODES, self._read_supported_modes)
        node.add_write_callback(Index.SOFTWARE_POSITION_LIMIT, self._write_limit)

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

    def loop_wanted(self) -> str:
        """The loop the drive closes now: the active mode's; a velocity mode without a
        velocity loop set (or on a plant whose position does not integrate) runs the
        position loop on the integral of its velocity demand; a quick stop out of the
        torque mode stops on the position loop."""
        m = self.mode
        loop = m.loop if m is not None else Loop.POSITION
        if loop is Loop.VELOCITY and not self.node.drive.has_velocity_params:
            loop = Loop.POSITION
        if loop is Loop.TORQUE and self.state is S.QUICK_STOP_ACTIVE:
            loop = Loop.POSITION
        return loop.value

    def stop_deceleration(self, option: int) -> float | None:
        """The deceleration [unit/s^2] of a stop option (:class:`StopOption`; 5-8 as
        1-4): 0x6084, 0x6085, or for the current / voltage limit the deceleration the
        max torque gives at rest on the declared model (0x6085 when no torque limit is
        set or the model has no such figure); None for 0 (disable drive function)."""
        v = self.node.values
        kind = option - 4 if option > 4 else option
        if kind == StopOption.DISABLE:
            return None
        if kind == StopOption.SLOW_DOWN_RAMP:
            return float(v[(Index.PROFILE_DECELERATION, 0)]) / self.increments
        qs = float(v[(Index.QUICK_STOP_DECELERATION, 0)]) / self.increments
        if kind == StopOption.QUICK_STOP_RAMP:
            return qs
        d = self.node.drive
        a = d.acceleration_per_input
        limit = d.torque_limit
        if limit is None or not math.isfinite(a) or a == 0.0:
            return qs
        return abs(a) * limit

    def position_limits(self) -> tuple[float, float]:
        """The software position limits 0x607D [plant unit]."""
        v = self.node.values
        return (v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MIN)] / self.increments,
                v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MAX)] / self.increments)

    def limit_target(self, target: int) -> tuple[int, bool]:
        """A position target [inc] inside 0x607D, and whether it was limited."""
        v = self.node.values
        lo = int(v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MIN)])
        hi = int(v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MAX)])
        clipped = min(max(int(target), lo), hi)
        return clipped, clipped != target

    def stop_at_limit(self) -> bool:
        """Velocity modes: brake on 0x6085 when the demand would otherwise pass a
        software position limit within a cycle, so that it ends on the limit. True
        while the demand is held at a limit (the target velocity points beyond it)."""
        d = self.node.drive
        lo, hi = self.position_limits()
        x, vel = d.reference, d.demand_velocity
        if vel == 0.0:
            return False
        qs = float(self.node.values[(Index.QUICK_STOP_DECELERATION, 0)]) / self.increments
        decel = limit_stop(x, vel, lo, hi, qs, self.node.cycle_period)
        if decel is None:
            return False
        if math.isinf(decel):
            d.hold(min(max(x, lo), hi))
        else:
            d.quick_stop(decel)
        return True

    def _apply_loop(self) -> None:
        d = self.node.drive
        want = self.loop_wanted()
        if d.loop != want:
            d.set_loop(want)

    def _shared_setpoints(self) -> None:
        """Max torque 0x6072 and the torque offset 0x60B2 into the drive."""
        v = self.node.values
        d = self.node.drive
        rated = v[(Index.RATED_TORQUE, 0)]
        mt = int(v[(Index.MAX_TORQUE, 0)])
        limit = None if mt >= MAX_TORQUE_OFF else mt * rated / 1e6
        if limit != self._torque_limit:
            d.set_torque_limit(limit if limit is None or limit > 0 else 1e-12)
            self._torque_limit = limit
        m = self.mode
        offset = float(v[(Index.TORQUE_OFFSET, 0)]) * rated / 1e6 \
            if m is not None and m.torque_offset else 0.0
        if offset != self._torque_offset:
            d.set_torque_offset(offset)
            self._torque_offset = offset

    # ----------------------------------------------------------- life cycle
    def drive_built(self) -> None:
        self._pos_prev = None
        self._torque_limit = None
        self._torque_offset = 0.0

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
            self._apply_loop()
            self._shared_setpoints()
            d.enabled = True
            for m in self.modes.values():
                m.enabled()
        elif new not in cia402.ENABLED_STATES and old in cia402.ENABLED_STATES:
            d.enabled = False
        if new is not S.OPERATION_ENABLED:
            self._pending = None
        if new is S.QUICK_STOP_ACTIVE and old is not S.QUICK_STOP_ACTIVE:
            decel = self.stop_deceleration(int(self.node.values[(Index.QUICK_STOP_OPTION, 0)]))
            if decel is None:                # 0: disable drive function, the motor coasts
                self.set_state(S.SWITCH_ON_DISABLED)
                return
            d.quick_stop(decel)
        self._apply_loop()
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

    def connection_lost(self, code: EmcyCode, always_report: bool) -> list[Frame]:
        """The master is gone (``code``: heartbeat 0x8130, NMT STOP 0x8100): apply the
        abort connection option code 0x6007 while enabled, with one EMCY of ``code``
        (``always_report``: also when nothing else happens)."""
        option = int(self.node.values[(Index.ABORT_CONNECTION, 0)])
        if not self.enabled or option == ABORT_NONE:
            return [self.node.emcy(code, ErrorRegister.COMMUNICATION)] if always_report \
                else []
        if option == ABORT_FAULT:
            return self.fault(code, ErrorRegister.COMMUNICATION)
        frame = self.node.emcy(code, ErrorRegister.COMMUNICATION)
        if option == ABORT_DISABLE_VOLTAGE:
            self.set_state(S.SWITCH_ON_DISABLED)         # transition 9 (12 from quick stop)
        elif option == ABORT_QUICK_STOP and self.state is S.OPERATION_ENABLED:
            self.set_state(S.QUICK_STOP_ACTIVE)          # transition 11
        return [frame]

    def nmt_changed(self, old: NmtState, new: NmtState) -> list[Frame]:
        if new is NmtState.STOPPED and old is not NmtState.STOPPED:
            return self.connection_lost(EmcyCode.COMMUNICATION, always_report=False)
        return []

    def update_statusword(self) -> None:
        v = self.node.values
        sw = cia402.state_bits(self.state) | Statusword.REMOTE
        mode = self.mode
        if mode is not None:
            sw |= mode.status_bits()
            if self.enabled and (mode.limited() or self.node.drive.saturated):
                sw |= Statusword.INTERNAL_LIMIT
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
        if self._pending is not None and cmd is not self._pending[0]:
            self._pending = None             # another command: the ramp's state change is off
        if taken:
            if _FAULT_RESET in taken:
                self.node.values[(Index.ERROR_CODE, 0)] = 0
                self._fe_flag = False
                out.append(self.node.emcy(EmcyCode.ERROR_RESET, 0))
            option = {8: Index.SHUTDOWN_OPTION, 5: Index.DISABLE_OPERATION_OPTION}.get(
                taken[0]) if self.state is S.OPERATION_ENABLED else None
            if option is not None and cmd is not None \
                    and int(self.node.values[(option, 0)]) == 1:
                if self._pending is None:    # slow down ramp first, then the transition
                    self.node.drive.quick_stop(self.stop_deceleration(1) or 0.0)
                    self._pending = (cmd, new)
            else:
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
        v = self.node.values
        changed = code != v.get((Index.MODES_DISPLAY, 0))
        v[(Index.MODES_OF_OPERATION, 0)] = code
        v[(Index.MODES_DISPLAY, 0)] = code
        for m in self.modes.values():
            m.selected()
        if self.enabled and changed:
            # the new mode takes the running axis over: its loop closes bumplessly; a
            # position mode first stops the demand on the profile deceleration
            self._apply_loop()
            self._shared_setpoints()
            mode = self.mode
            if mode is None or mode.position_mode:
                self.node.drive.quick_stop(v[(Index.PROFILE_DECELERATION, 0)]
                                           / self.increments)
            if mode is not None:
                mode.enabled()
        self.update_statusword()
        return []

    def _write_limit(self, e: Entry, value: Any) -> list[Frame]:
        v = self.node.values
        lo, hi = v[(e.index, _LIMIT_MIN)], v[(e.index, _LIMIT_MAX)]
        lo, hi = (int(value), hi) if e.subindex == _LIMIT_MIN else (lo, int(value))
        if lo > hi:
            raise abort(SdoAbort.INVALID_VALUE, f"software position limits: min (={lo}) "
                                                f"must be <= max (={hi})")
        v[(e.index, e.subindex)] = int(value)
        return []

    def _read_supported_modes(self, e: Entry) -> int:
        """0x6502: bit (code - 1) for each mode this drive runs (CiA 402)."""
        bits = 0
        for code in self.modes:
            bits |= 1 << (code - 1)
        return bits

    # ----------------------------------------------------------------- cycle
    def before_cycle(self) -> None:
        if self.enabled:
            self._apply_loop()
            self._shared_setpoints()
        for m in self.modes.values():
            m.before_cycle()

    def after_cycle(self, result: "CycleResult", now: float) -> list[Frame]:
        out: list[Frame] = []
        v = self.node.values
        inc = self.increments
        pos = float(result.position_actual)
        ref = float(result.reference)
        cmd = float(result.command)
        dt = self.node.cycle_period
        vel = 0.0 if self._pos_prev is None or dt <= 0 else (pos - self._pos_prev) / dt
        runaway = self._runaway(pos, ref, cmd, vel)
        if runaway is not None:
            out.extend(self.fault(runaway, ErrorRegister.DEVICE_PROFILE))
            self.node.rebuild_drive(self.node.plant_overrides)    # the plant at rest
            pos = ref = cmd = vel = 0.0
        self._pos_prev = pos
        fe = ref - pos
        v[(Index.POSITION_ACTUAL, 0)] = saturate(pos * inc, *_I32)
        v[(Index.POSITION_DEMAND, 0)] = saturate(ref * inc, *_I32)
        rated = v[(Index.RATED_TORQUE, 0)]
        v[(Index.TORQUE_DEMAND, 0)] = saturate(cmd * 1e6 / rated, *_I16)
        v[(Index.TORQUE_ACTUAL, 0)] = saturate(float(result.plant_input) * 1e6 / rated, *_I16)
        v[(Index.VELOCITY_ACTUAL, 0)] = saturate(vel * inc, *_I32)
        v[(Index.VELOCITY_DEMAND, 0)] = saturate(float(result.demand_velocity) * inc, *_I32)
        v[(Index.FOLLOWING_ERROR_ACTUAL, 0)] = saturate(fe * inc, *_I32)
        v[(Index.FOLLOWING_ERROR_16, 0)] = saturate(fe * inc, *_I16)
        # following error monitor (0x6065 window, 0x6066 time out)
        window = v[(Index.FOLLOWING_ERROR_WINDOW, 0)]
        mode = self.mode
        if self.state is S.OPERATION_ENABLED and window != FOLLOWING_ERROR_OFF \
                and (mode is None or mode.position_mode) and abs(fe * inc) > window:
            self._fe_time += dt
            self._fe_flag = True
            if self._fe_time * 1000.0 >= v[(Index.FOLLOWING_ERROR_TIMEOUT, 0)] - 1e-9:
                out.extend(self.fault(EmcyCode.FOLLOWING_ERROR, ErrorRegister.DEVICE_PROFILE))
        else:
            self._fe_time = 0.0
            self._fe_flag = False
        # software position limits (0x607D) while the loop is closed
        tol = v[(Index.POSITION_WINDOW, 0)]
        if self.enabled and not v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MIN)] - tol \
                <= pos * inc <= v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MAX)] + tol:
            out.extend(self.fault(EmcyCode.POSITION_CONTROL, ErrorRegister.DEVICE_PROFILE))
        # quick stop completion (transition 12 for option codes 1-4), a shutdown or
        # disable operation after its slow down ramp: the ramp is over and the axis
        # stands (|0x606C| within the velocity threshold 0x606F)
        stands = self.node.drive.move_done and \
            abs(vel * inc) <= v[(Index.VELOCITY_THRESHOLD, 0)]
        if self.state is S.QUICK_STOP_ACTIVE and stands \
                and v[(Index.QUICK_STOP_OPTION, 0)] not in cia402.STAY_IN_QUICK_STOP:
            self.set_state(S.SWITCH_ON_DISABLED)
        elif self._pending is not None and stands and self.state is S.OPERATION_ENABLED:
            self.set_state(self._pending[1])
        for m in self.modes.values():
            m.after_cycle(pos * inc, dt)
        self.update_statusword()
        return out

    def _runaway(self, pos: float, ref: float, cmd: float, vel: float) -> EmcyCode | None:
        """Why the loop state cannot go on: non-finite (0x6100), or position / velocity
        past what an INTEGER32 in increments shows (0x8500); None when it is sound."""
        if not (math.isfinite(pos) and math.isfinite(ref) and math.isfinite(cmd)
                and math.isfinite(vel)):
            return EmcyCode.SOFTWARE_INTERNAL
        inc = self.increments
        if max(abs(pos), abs(ref), abs(vel)) * inc > _I32[1]:
            return EmcyCode.POSITION_CONTROL
        return None
