"""Cyclic synchronous velocity mode (CSV, CiA 402 mode 9): 0x60FF + the velocity offset
0x60B1 is the velocity demand at every cycle (limited to 0x6080), the torque offset
0x60B2 is added to the command; before a software position limit 0x607D the demand
stops on 0x6085 so as to end on the limit, and stays there while the target velocity
points beyond it (bit 11)."""
from __future__ import annotations

from drive_emulator.node.features.modes import CyclicSynchronousMode
from drive_emulator.node.features.profile_velocity import limit_speed
from protocol.od import Index, Loop, ModeOfOperation


class CyclicSynchronousVelocity(CyclicSynchronousMode):
    """The target velocity goes into the velocity loop at each cycle."""

    code = ModeOfOperation.CYCLIC_SYNC_VELOCITY
    label = "CSV"
    loop = Loop.VELOCITY
    position_mode = False

    def power_on(self) -> None:
        self._limited = False
        self._at_limit: int | None = None

    def _follow(self) -> None:
        v = self.node.values
        target, self._limited = limit_speed(
            float(v[(Index.TARGET_VELOCITY, 0)]) + float(v[(Index.VELOCITY_OFFSET, 0)]),
            float(v[(Index.MAX_MOTOR_SPEED, 0)]))
        if self._at_limit is not None:
            if target * self._at_limit > 0:
                self._limited = True
                return
            self._at_limit = None
        d = self.node.drive
        if d.demand_velocity * target > 0 and self.control.stop_at_limit():
            self._at_limit = 1 if target > 0 else -1
            self._limited = True
            return
        d.set_velocity_setpoint(target / self.control.increments)

    def enabled(self) -> None:
        self._at_limit = None
        super().enabled()

    def limited(self) -> bool:
        return self._limited
