"""Profile position mode (PP, CiA 402 mode 1): the set-point handshake, relative moves,
halt, and target reached with the position window (0x6067, 0x6068)."""
from __future__ import annotations

from drive_emulator.node.features.device_control import saturate
from drive_emulator.node.features.modes import OperationMode
from protocol.od import Controlword, Index, ModeOfOperation, State402, Statusword

_I32 = (-(1 << 31), (1 << 31) - 1)


class ProfilePosition(OperationMode):
    """A trapezoid move to 0x607A on each new set-point (controlword bit 4 edge)."""

    code = ModeOfOperation.PROFILE_POSITION
    label = "PP"

    def power_on(self) -> None:
        self._target: int | None = None
        self._reached = True
        self._window_time = 0.0
        self._ack = False

    def selected(self) -> None:
        self._target = None
        self._reached = True

    def enabled(self) -> None:
        self._target = None
        self._reached = True

    def controlword(self, cw: int, previous: int) -> None:
        if self.control.state is State402.OPERATION_ENABLED and self.active:
            if cw & Controlword.NEW_SETPOINT and not previous & Controlword.NEW_SETPOINT:
                self._start(bool(cw & Controlword.RELATIVE))
            if cw & Controlword.HALT and not previous & Controlword.HALT:
                self.node.drive.quick_stop(self.node.values[(Index.PROFILE_DECELERATION, 0)]
                                           / self.control.increments)
        if not cw & Controlword.NEW_SETPOINT:
            self._ack = False

    def _start(self, relative: bool) -> None:
        v = self.node.values
        inc = self.control.increments
        target = int(v[(Index.TARGET_POSITION, 0)])
        if relative:
            base = self._target if self._target is not None else v[(Index.POSITION_DEMAND, 0)]
            target = saturate(base + target, *_I32)
        self.node.drive.start_move(target / inc, v[(Index.PROFILE_VELOCITY, 0)] / inc,
                                   v[(Index.PROFILE_ACCELERATION, 0)] / inc,
                                   v[(Index.PROFILE_DECELERATION, 0)] / inc)
        self._target = target
        self._reached = False
        self._window_time = 0.0
        self._ack = True
        self.node.mirror()                 # a "move" trigger may have started the recorder

    def after_cycle(self, position: float, dt: float) -> None:
        if self._target is None:
            return
        v = self.node.values
        done = self.node.drive.move_done
        within = abs(position - self._target) <= v[(Index.POSITION_WINDOW, 0)]
        self._window_time = self._window_time + dt if (done and within) else 0.0
        self._reached = done and within and \
            self._window_time * 1000.0 >= v[(Index.POSITION_WINDOW_TIME, 0)]

    def status_bits(self) -> int:
        sw = 0
        if self._reached:
            sw |= Statusword.TARGET_REACHED
        if self._ack:
            sw |= Statusword.SETPOINT_ACK
        return sw
