"""Profile velocity mode (PV, CiA 402 mode 3): the demand velocity ramps to the target
velocity 0x60FF at the profile acceleration 0x6083 (deceleration 0x6084 while |v|
shrinks), limited to the max motor speed 0x6080; halt (controlword bit 8) ramps it to 0
as the halt option code 0x605D says; before a software position limit 0x607D the demand
stops on the quick stop deceleration 0x6085 so as to end on the limit, and stays there
while the target velocity points beyond it (bit 11). Statusword bit 10 target reached:
|0x606C - target| within the velocity window 0x606D for 0x606E ms (target 0 while
halted); bit 12 speed = 0: |0x606C| within the velocity threshold 0x606F for 0x6070
ms."""
from __future__ import annotations

from drive_emulator.node.features.modes import OperationMode
from protocol.od import Controlword, Index, Loop, ModeOfOperation, State402, Statusword


def limit_speed(v: float, vmax: float) -> tuple[float, bool]:
    """``v`` clipped to +/- ``vmax`` and whether it was clipped (0x6080)."""
    if abs(v) > vmax:
        return (vmax if v > 0 else -vmax), True
    return v, False


class ProfileVelocity(OperationMode):
    """A velocity ramp to 0x60FF whenever it (or halt) changes."""

    code = ModeOfOperation.PROFILE_VELOCITY
    label = "PV"
    loop = Loop.VELOCITY
    position_mode = False

    def power_on(self) -> None:
        self._commanded: float | None = None      # the ramp's target [inc/s]
        self._at_limit: int | None = None         # +1 / -1: held at the max / min limit
        self._limited = False
        self._reached_time = 0.0
        self._zero_time = 0.0
        self._reached = False
        self._zero = True

    def selected(self) -> None:
        self._commanded = None
        self._at_limit = None

    def enabled(self) -> None:
        self._commanded = None
        self._at_limit = None
        if self.active:
            self.before_cycle()

    def _halted(self) -> bool:
        return bool(int(self.node.values[(Index.CONTROLWORD, 0)]) & Controlword.HALT)

    def _target(self) -> float:
        v = self.node.values
        if self._halted():
            self._limited = False
            return 0.0
        target, self._limited = limit_speed(float(v[(Index.TARGET_VELOCITY, 0)]),
                                            float(v[(Index.MAX_MOTOR_SPEED, 0)]))
        return target

    def before_cycle(self) -> None:
        if self.control.state is not State402.OPERATION_ENABLED or not self.active:
            return
        target = self._target()
        if self._at_limit is not None:
            if target * self._at_limit > 0:      # still towards the limit it stands at
                self._limited = True
                return
            self._at_limit = None
            self._commanded = None
        if target == self._commanded:
            if target and self.control.stop_at_limit():
                self._at_limit = 1 if target > 0 else -1
                self._limited = True
            return
        v = self.node.values
        inc = self.control.increments
        decel = v[(Index.PROFILE_DECELERATION, 0)] / inc
        if self._halted():
            halt = self.control.stop_deceleration(int(v[(Index.HALT_OPTION, 0)]))
            decel = halt if halt is not None else decel
        self.node.drive.jog(target / inc, v[(Index.PROFILE_ACCELERATION, 0)] / inc, decel)
        self._commanded = target
        self.node.mirror()                 # a "move" trigger may have started the recorder

    def after_cycle(self, position: float, dt: float) -> None:
        v = self.node.values
        actual = float(v[(Index.VELOCITY_ACTUAL, 0)])
        target = self._commanded if self._commanded is not None else 0.0
        within = abs(actual - target) <= v[(Index.VELOCITY_WINDOW, 0)]
        self._reached_time = self._reached_time + dt if within else 0.0
        self._reached = within and \
            self._reached_time * 1000.0 >= v[(Index.VELOCITY_WINDOW_TIME, 0)] - 1e-9
        still = abs(actual) <= v[(Index.VELOCITY_THRESHOLD, 0)]
        self._zero_time = self._zero_time + dt if still else 0.0
        self._zero = still and \
            self._zero_time * 1000.0 >= v[(Index.VELOCITY_THRESHOLD_TIME, 0)] - 1e-9

    def status_bits(self) -> int:
        sw = 0
        if self._reached:
            sw |= Statusword.TARGET_REACHED
        if self._zero:
            sw |= Statusword.SPEED_ZERO
        return sw

    def limited(self) -> bool:
        return self._limited
