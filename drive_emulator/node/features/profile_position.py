"""Profile position mode (PP, CiA 402 mode 1): the set-point handshake, relative moves,
halt (controlword bit 8, decelerating as the halt option code 0x605D says), target
reached with the position window (0x6067, 0x6068); a target past the software position
limits 0x607D is limited to them (statusword bit 11 while that target runs); on a
modulo axis (0x607B) an absolute target is reached the shortest way, a relative one by
its distance."""
from __future__ import annotations

import math

from drive_emulator.node.features.modes import OperationMode
from protocol.od import Controlword, Index, ModeOfOperation, State402, Statusword


class ProfilePosition(OperationMode):
    """A trapezoid move to 0x607A on each new set-point (controlword bit 4 edge)."""

    code = ModeOfOperation.PROFILE_POSITION
    label = "PP"

    def power_on(self) -> None:
        self._target: float | None = None         # the move's end [plant unit]
        self._reached = True
        self._window_time = 0.0
        self._ack = False
        self._limited = False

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
                c = self.control
                decel = c.stop_deceleration(int(self.node.values[(Index.HALT_OPTION, 0)]))
                self.node.drive.quick_stop(decel if decel is not None else math.inf)
        if not cw & Controlword.NEW_SETPOINT:
            self._ack = False

    def _start(self, relative: bool) -> None:
        v = self.node.values
        c = self.control
        inc = c.increments
        target = int(v[(Index.TARGET_POSITION, 0)])
        if relative:          # from the last target (or the demand), by the distance
            base = self._target if self._target is not None else self.node.drive.reference
            x, self._limited = c.limit_position(base + target / inc)
        else:
            x, self._limited = c.target_position(target)
        self.node.drive.start_move(x, v[(Index.PROFILE_VELOCITY, 0)] / inc,
                                   v[(Index.PROFILE_ACCELERATION, 0)] / inc,
                                   v[(Index.PROFILE_DECELERATION, 0)] / inc)
        self._target = x
        self._reached = False
        self._window_time = 0.0
        self._ack = True
        self.node.mirror()                 # a "move" trigger may have started the recorder

    def after_cycle(self, position: float, dt: float) -> None:
        if self._target is None:
            return
        v = self.node.values
        done = self.node.drive.move_done
        within = abs(self.control.actual - self._target) * self.control.increments \
            <= v[(Index.POSITION_WINDOW, 0)]
        self._window_time = self._window_time + dt if (done and within) else 0.0
        self._reached = done and within and \
            self._window_time * 1000.0 >= v[(Index.POSITION_WINDOW_TIME, 0)]

    def limited(self) -> bool:
        return self._limited and self._target is not None and not self._reached

    def status_bits(self) -> int:
        sw = 0
        if self._reached:
            sw |= Statusword.TARGET_REACHED
        if self._ack:
            sw |= Statusword.SETPOINT_ACK
        return sw
