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

A fault while the loop is closed reacts as the fault reaction option code 0x605E says
(0 the loop opens at once; 1-4 the stop ramp of :meth:`DeviceControl.stop_deceleration`
in FAULT REACTION ACTIVE, then FAULT once the axis stands); a runaway or a non-finite
state opens the loop at once.

The position values: the drive reports positions relative to its origin (the plant
position where 0x6064 shows 0; homing sets it, see docs/drive-node.md), and on a modulo
axis (0x607B narrower than INTEGER32) wraps them into the position range, every position
target taken modulo the range and reached the shortest way. :meth:`position_out` and
:meth:`target_position` are the one conversion between 0x607A / 0x6064 and the plant.

Limit switches (:class:`drive_emulator.sim.switches.AxisSwitches`, shown in 0x60FD):
outside homing, a limit switch that becomes active while the demand moves into it
stops the demand on the quick stop deceleration 0x6085; no demand goes further that way
while the switch is active (bit 11; the torque mode only shows it).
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
#: 0x607D / 0x607B sub-indices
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
        self._reacting = False          # a fault reaction ramp runs (0x605E 1-4)
        self.origin = 0.0               # the plant position 0x6064 shows as 0
        self.actual = 0.0               # the position actual of the last cycle [plant]
        self._switch_lo, self._switch_hi = -math.inf, math.inf   # limit switch stops
        self._at_switch = False
        node.add_write_callback(Index.CONTROLWORD, self._write_controlword)
        node.add_write_callback(Index.MODES_OF_OPERATION, self._write_mode)
        node.add_read_callback(Index.SUPPORTED_MODES, self._read_supported_modes)
        node.add_write_callback(Index.SOFTWARE_POSITION_LIMIT, self._write_limit)
        node.add_write_callback(Index.POSITION_RANGE_LIMIT, self._write_limit)

    # -------------------------------------------------------------- helpers
    @property
    def increments(self) -> float:
        """Position increments per plant output unit."""
        return self.node.config.increments_per_unit

    @property
    def enabled(self) -> bool:
        """The loop is closed (OPERATION ENABLED, QUICK STOP ACTIVE, or a fault reaction
        ramp)."""
        return self._closed(self.state)

    def _closed(self, state: State402) -> bool:
        return state in cia402.ENABLED_STATES or (
            state is S.FAULT_REACTION_ACTIVE and self._reacting)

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
        if loop is Loop.TORQUE and self.state in (S.QUICK_STOP_ACTIVE,
                                                  S.FAULT_REACTION_ACTIVE):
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
        """Where the demand may go [plant unit]: inside the software position limits
        0x607D and short of an active limit switch's stop."""
        v = self.node.values
        o, inc = self.origin, self.increments
        return (max(o + v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MIN)] / inc,
                    self._switch_lo),
                min(o + v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MAX)] / inc,
                    self._switch_hi))

    def _range(self) -> tuple[int, int] | None:
        """The position range 0x607B of a modulo axis (None: the whole INTEGER32)."""
        v = self.node.values
        lo = int(v[(Index.POSITION_RANGE_LIMIT, _LIMIT_MIN)])
        hi = int(v[(Index.POSITION_RANGE_LIMIT, _LIMIT_MAX)])
        return None if (lo, hi) == _I32 else (lo, hi)

    @property
    def modulo(self) -> bool:
        """A modulo axis: 0x607B narrower than INTEGER32 (the positions wrap)."""
        return self._range() is not None

    def position_out(self, x: float) -> int:
        """The position value [inc] (0x6062, 0x6064) of plant position ``x``."""
        r = (x - self.origin) * self.increments
        span = self._range()
        if span is None or not math.isfinite(r):
            return saturate(r, *_I32)
        lo, hi = span
        return lo + (round(r) - lo) % (hi - lo + 1)

    def set_origin(self, x: float, value: int) -> None:
        """From now on plant position ``x`` shows as ``value`` [inc] (homing)."""
        self.origin = x - value / self.increments

    def target_position(self, target: int) -> tuple[float, bool]:
        """The plant position an absolute position target [inc] (0x607A, 0x60C1) is,
        and whether it was limited (bit 11): on a modulo axis the equivalent position
        nearest the present demand (limited: outside the range); else clipped to
        :meth:`position_limits`."""
        inc = self.increments
        span = self._range()
        if span is not None:
            lo, hi = span
            m = hi - lo + 1
            wrapped = lo + (int(target) - lo) % m
            x = self.origin + wrapped / inc
            x += round((self.node.drive.reference - x) * inc / m) * m / inc
            return x, wrapped != target
        return self.limit_position(self.origin + int(target) / inc)

    def limit_position(self, x: float) -> tuple[float, bool]:
        """Plant position ``x`` inside :meth:`position_limits`, and whether it was
        limited."""
        lo, hi = self.position_limits()
        clipped = min(max(x, lo), hi)
        return clipped, clipped != x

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
        self.origin = 0.0                # a new plant: the position values start over
        self.actual = 0.0
        self._switch_lo, self._switch_hi = -math.inf, math.inf
        self._at_switch = False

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
        was = self._closed(old)
        if new is not S.FAULT_REACTION_ACTIVE:
            self._reacting = False
        self.state = new
        d = self.node.drive
        if self._closed(new) and not was:
            self._apply_loop()
            self._shared_setpoints()
            d.enabled = True
            for m in self.modes.values():
                m.enabled()
        elif not self._closed(new) and was:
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

    def fault(self, code: EmcyCode, register: ErrorRegister, react: bool = True
              ) -> list[Frame]:
        """Fault reaction (transitions 13, 14) with its EMCY; once until a reset. With
        the loop closed and ``react``, the fault reaction option code 0x605E 1-4 stops
        the axis on its ramp in FAULT REACTION ACTIVE first (transition 14 once it
        stands, :meth:`after_cycle`); 0, an axis that stands already, or not ``react``
        (the loop state is lost): the loop opens at once."""
        if self.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return []
        v = self.node.values
        d = self.node.drive
        stands = d.move_done and d.demand_velocity == 0.0 and \
            abs(v[(Index.VELOCITY_ACTUAL, 0)]) <= v[(Index.VELOCITY_THRESHOLD, 0)]
        decel = self.stop_deceleration(int(v[(Index.FAULT_REACTION_OPTION, 0)])) \
            if react and self.enabled and not stands else None
        self._reacting = decel is not None
        self.set_state(S.FAULT_REACTION_ACTIVE)         # transition 13
        self.node.values[(Index.ERROR_CODE, 0)] = int(code)
        frame = self.node.emcy(code, register)
        if decel is not None:
            self.node.drive.quick_stop(decel)
            self.update_statusword()
        else:
            self.set_state(S.FAULT)                      # transition 14: drive disabled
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
            if self.enabled and (mode.limited() or self.node.drive.saturated
                                 or self._at_switch):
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
        """0x607D and 0x607B: min <= max (0x607B min < max); a modulo axis (0x607B
        narrower than INTEGER32) and software limits at once are refused: the drive
        wraps a modulo axis, it does not limit it."""
        v = self.node.values
        lo, hi = v[(e.index, _LIMIT_MIN)], v[(e.index, _LIMIT_MAX)]
        lo, hi = (int(value), hi) if e.subindex == _LIMIT_MIN else (lo, int(value))
        soft = e.index == Index.SOFTWARE_POSITION_LIMIT
        what = "software position limits" if soft else "position range limit"
        if lo > hi or (not soft and lo == hi):
            raise abort(SdoAbort.INVALID_VALUE, f"{what}: min (={lo}) must be "
                                                f"{'<=' if soft else '<'} max (={hi})")
        other = Index.POSITION_RANGE_LIMIT if soft else Index.SOFTWARE_POSITION_LIMIT
        if (lo, hi) != _I32 and (int(v[(other, _LIMIT_MIN)]),
                                 int(v[(other, _LIMIT_MAX)])) != _I32:
            both = "position range limit 0x607B" if soft else \
                "software position limits 0x607D"
            raise abort(SdoAbort.INVALID_VALUE,
                        f"{what} (={lo}, {hi}): not with the {both} set (a modulo axis "
                        f"wraps, it is not limited): put 0x{other:04X} back to "
                        f"[{_I32[0]}, {_I32[1]}] first")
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
            out.extend(self.fault(runaway, ErrorRegister.DEVICE_PROFILE, react=False))
            self.node.rebuild_drive(self.node.plant_overrides)    # the plant at rest
            pos = ref = cmd = vel = 0.0
        self._pos_prev = pos
        self.actual = pos
        fe = ref - pos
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
        # software position limits (0x607D) while the loop is closed (not in homing:
        # the limits count from the home it looks for)
        tol = v[(Index.POSITION_WINDOW, 0)]
        rel = (pos - self.origin) * inc
        if self.enabled and (mode is None or mode.software_limits) and not \
                v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MIN)] - tol <= rel \
                <= v[(Index.SOFTWARE_POSITION_LIMIT, _LIMIT_MAX)] + tol:
            out.extend(self.fault(EmcyCode.POSITION_CONTROL, ErrorRegister.DEVICE_PROFILE))
        self._limit_switches(pos)
        # quick stop completion (transition 12 for option codes 1-4), a shutdown or
        # disable operation after its slow down ramp: the ramp is over and the axis
        # stands (|0x606C| within the velocity threshold 0x606F)
        stands = self.node.drive.move_done and \
            abs(vel * inc) <= v[(Index.VELOCITY_THRESHOLD, 0)]
        if self.state is S.QUICK_STOP_ACTIVE and stands \
                and v[(Index.QUICK_STOP_OPTION, 0)] not in cia402.STAY_IN_QUICK_STOP:
            self.set_state(S.SWITCH_ON_DISABLED)
        elif self.state is S.FAULT_REACTION_ACTIVE and stands:
            self.set_state(S.FAULT)                      # transition 14 after the ramp
        elif self._pending is not None and stands and self.state is S.OPERATION_ENABLED:
            self.set_state(self._pending[1])
        for m in self.modes.values():
            m.after_cycle(self.position_out(pos), dt)
        # homing may have moved the origin in this cycle
        v[(Index.POSITION_ACTUAL, 0)] = self.position_out(pos)
        v[(Index.POSITION_DEMAND, 0)] = self.position_out(ref)
        self.update_statusword()
        return out

    def _limit_switches(self, pos: float) -> None:
        """0x60FD, and outside homing the stop at an active limit switch: a demand
        moving into it stops on 0x6085 (the stop point becomes the limit of that side
        while the switch is active, :meth:`position_limits`)."""
        sw = self.node.config.switches
        self.node.values[(Index.DIGITAL_INPUTS, 0)] = sw.inputs(pos)
        mode = self.mode
        watch = self.enabled and (mode is None or mode.switch_stop)
        d = self.node.drive
        qs = float(self.node.values[(Index.QUICK_STOP_DECELERATION, 0)]) / self.increments
        at = False
        for direction in (-1, 1):
            if not (watch and sw.active(direction, pos)):
                if direction < 0:
                    self._switch_lo = -math.inf
                else:
                    self._switch_hi = math.inf
                continue
            at = True
            if math.isfinite(self._switch_lo if direction < 0 else self._switch_hi):
                continue                     # stopped for this switch already
            x, vel = d.reference, d.demand_velocity
            stop = x
            if vel * direction > 0 and d.loop != Loop.TORQUE.value:
                stop = x + direction * vel * vel / (2.0 * qs)
                d.quick_stop(qs)
            if direction < 0:
                self._switch_lo = stop
            else:
                self._switch_hi = stop
        self._at_switch = at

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
