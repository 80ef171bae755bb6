"""Homing mode (HM, CiA 402 mode 6): find the home position on the axis switches of the
drive configuration (:class:`drive_emulator.sim.switches.AxisSwitches`) and make the
position values count from it.

A rising edge of controlword bit 4 starts the method of 0x6098; a falling edge of bit
4, or halt (bit 8), interrupts it (the axis stops on the homing acceleration 0x609A).
The methods (CiA 402), with s the direction of the switch (-1 for 1 / 17, +1 for 2 /
18):

* 1 / 2: move at the switch search speed 0x6099:1 in s until the limit switch is
  active, turn round at the zero search speed 0x6099:2 until it is inactive again,
  on to the first index pulse: that is home;
* 17 / 18: the same without the index pulse: home is the switch's edge;
* 35 / 37: home is where the axis is, nothing moves.

Every speed change is a ramp at 0x609A on the position loop (the demand is the integral
of the velocity ramp, the real plant follows it through the servo loop). Once home is
found the demand stops, then moves back onto the home position at the zero search
speed; standing there within the position window 0x6067 the drive sets its origin so
that the position actual value 0x6064 at home is the home offset 0x607C (docs/drive-
node.md), and the statusword shows homing attained (bit 12) and target reached (bit
10). A limit switch that is missing from the configuration, or the opposite limit
switch reached first, is a homing error (bit 13; bit 10 once the axis stands).
Statusword bits 13 / 12 / 10: 0 0 0 homing in progress, 0 0 1 interrupted or not
started, 0 1 1 attained, 1 0 x error. The software position limits do not apply in
homing, nor does the stop at a limit switch.
"""
from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Any

from drive_emulator.node.features.base import abort
from drive_emulator.node.features.modes import OperationMode
from drive_emulator.node.frame import Frame
from protocol.od import (HOMING_METHODS, Controlword, Entry, Index, ModeOfOperation, SdoAbort,
                         State402, Statusword)

if TYPE_CHECKING:
    from drive_emulator.node.features.device_control import DeviceControl

#: the homing methods that look for the index pulse after the switch
_WITH_INDEX = (1, 2)
#: the current position is home
_HERE = (35, 37)


class Phase(enum.Enum):
    IDLE = "idle"                    # not started (or interrupted, stopped)
    SEARCH = "search switch"         # towards the limit switch at 0x6099:1
    OFF_SWITCH = "leave switch"      # back at 0x6099:2 until the switch is inactive
    INDEX = "search index"           # on to the index pulse at 0x6099:2
    STOPPING = "stopping"            # home found: the demand stops on 0x609A
    TO_HOME = "to home"              # onto the home position at 0x6099:2
    ATTAINED = "attained"
    ERROR = "error"

    @property
    def moving(self) -> bool:
        return self in (Phase.SEARCH, Phase.OFF_SWITCH, Phase.INDEX, Phase.STOPPING,
                        Phase.TO_HOME)


class Homing(OperationMode):
    """The homing methods 1, 2, 17, 18, 35, 37 on the configured switches."""

    code = ModeOfOperation.HOMING
    label = "HM"
    software_limits = False
    switch_stop = False

    def __init__(self, control: "DeviceControl") -> None:
        super().__init__(control)
        self.node.add_write_callback(Index.HOMING_METHOD, self._write_method)

    def power_on(self) -> None:
        self.phase = Phase.IDLE
        self._direction = 0
        self._home = 0.0                  # the home position found [plant unit]
        self._target = 0.0                # the index pulse looked for [plant unit]

    def _write_method(self, e: Entry, value: Any) -> list[Frame]:
        if int(value) not in HOMING_METHODS:
            raise abort(SdoAbort.INVALID_VALUE, f"homing method {value} not supported "
                        f"({', '.join(str(m) for m in HOMING_METHODS)})")
        self.node.values[(e.index, e.subindex)] = int(value)
        return []

    # ----------------------------------------------------------- helpers
    def _speed(self, sub: int) -> float:
        return float(self.node.values[(Index.HOMING_SPEEDS, sub)]) / self.control.increments

    def _accel(self) -> float:
        return float(self.node.values[(Index.HOMING_ACCELERATION, 0)]) / \
            self.control.increments

    def _jog(self, velocity: float) -> None:
        a = self._accel()
        self.node.drive.jog(velocity, a, a)

    def _stop(self, phase: Phase) -> None:
        """Ramp the demand to standstill on 0x609A and enter ``phase``."""
        if self.node.drive.demand_velocity != 0.0:
            self._jog(0.0)
        self.phase = phase

    # ----------------------------------------------------------- events
    def selected(self) -> None:
        if self.phase is not Phase.ATTAINED:
            self.phase = Phase.IDLE

    def enabled(self) -> None:
        if self.phase is not Phase.ATTAINED:
            self.phase = Phase.IDLE

    def controlword(self, cw: int, previous: int) -> None:
        if self.control.state is not State402.OPERATION_ENABLED or not self.active:
            return
        start = Controlword.HOMING_START
        halt = bool(cw & Controlword.HALT)
        if self.phase.moving and (halt or not cw & start):
            self._stop(Phase.IDLE)                       # interrupted
        elif cw & start and not previous & start and not halt:
            self._start()

    def _start(self) -> None:
        method = int(self.node.values[(Index.HOMING_METHOD, 0)])
        if method in _HERE:
            self._attain(self.control.actual)
            return
        sw = self.node.config.switches
        s = -1 if method in (1, 17) else 1
        self._direction = s
        if sw.limit(s) is None:
            self.phase = Phase.ERROR                     # no such switch on this axis
            return
        if sw.active(s, self.control.actual):
            self.phase = Phase.OFF_SWITCH                # on the switch already
            self._jog(-s * self._speed(2))
        else:
            self.phase = Phase.SEARCH
            self._jog(s * self._speed(1))
        self.node.mirror()                 # a "move" trigger may have started the recorder

    def _attain(self, home: float) -> None:
        self.control.set_origin(home, int(self.node.values[(Index.HOME_OFFSET, 0)]))
        self.phase = Phase.ATTAINED

    def after_cycle(self, position: float, dt: float) -> None:
        if not self.phase.moving or not self.active \
                or self.control.state is not State402.OPERATION_ENABLED:
            return
        x = self.control.actual
        s = self._direction
        sw = self.node.config.switches
        d = self.node.drive
        method = int(self.node.values[(Index.HOMING_METHOD, 0)])
        if self.phase in (Phase.SEARCH, Phase.OFF_SWITCH, Phase.INDEX) \
                and sw.active(-s, x):
            self._stop(Phase.ERROR)                      # the opposite switch first
            return
        if self.phase is Phase.SEARCH and sw.active(s, x):
            self.phase = Phase.OFF_SWITCH
            self._jog(-s * self._speed(2))
        elif self.phase is Phase.OFF_SWITCH and not sw.active(s, x) \
                and d.demand_velocity * s < 0:
            edge = sw.limit(s)
            assert edge is not None
            if method in _WITH_INDEX:
                pulse = sw.next_index(edge, -s)
                if pulse is not None:
                    self._target = pulse
                    self.phase = Phase.INDEX
                # no index pulse that way: on until the opposite switch (an error)
            else:
                self._home = edge
                self._stop(Phase.STOPPING)
        if self.phase is Phase.INDEX and (x - self._target) * -s >= 0.0:
            self._home = self._target
            self._stop(Phase.STOPPING)
        elif self.phase is Phase.STOPPING and d.move_done:
            speed = self._speed(2)
            self.node.drive.start_move(self._home, speed, self._accel())
            self.phase = Phase.TO_HOME
        elif self.phase is Phase.TO_HOME and d.move_done and abs(x - self._home) * \
                self.control.increments <= self.node.values[(Index.POSITION_WINDOW, 0)]:
            self._attain(self._home)

    def _stands(self) -> bool:
        d = self.node.drive
        return d.move_done and d.demand_velocity == 0.0

    def status_bits(self) -> int:
        p = self.phase
        if p is Phase.ATTAINED:
            return Statusword.HOMING_ATTAINED | Statusword.TARGET_REACHED
        if p is Phase.ERROR:
            return Statusword.HOMING_ERROR | (Statusword.TARGET_REACHED if self._stands()
                                              else 0)
        if p is Phase.IDLE:
            return Statusword.TARGET_REACHED if self._stands() else 0
        return 0
