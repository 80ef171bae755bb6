"""Cyclic synchronous velocity mode (CSV, CiA 402 mode 9): 0x60FF + the velocity offset
0x60B1 is the velocity demand at every cycle (limited to 0x6080), the torque offset
0x60B2 is added to the command."""
from __future__ import annotations

from drive_emulator.node.features.modes import OperationMode
from drive_emulator.node.features.profile_velocity import limit_speed
from protocol.od import Index, Loop, ModeOfOperation, State402, Statusword


class CyclicSynchronousVelocity(OperationMode):
    """The target velocity goes into the velocity loop at each cycle."""

    code = ModeOfOperation.CYCLIC_SYNC_VELOCITY
    label = "CSV"
    loop = Loop.VELOCITY
    position_mode = False
    torque_offset = True

    def power_on(self) -> None:
        self._limited = False

    def _follow(self) -> None:
        v = self.node.values
        target, self._limited = limit_speed(
            float(v[(Index.TARGET_VELOCITY, 0)]) + float(v[(Index.VELOCITY_OFFSET, 0)]),
            float(v[(Index.MAX_MOTOR_SPEED, 0)]))
        self.node.drive.set_velocity_setpoint(target / self.control.increments)

    def enabled(self) -> None:
        if self.active:
            self._follow()

    def before_cycle(self) -> None:
        if self.control.state is State402.OPERATION_ENABLED and self.active:
            self._follow()

    def status_bits(self) -> int:
        # the drive follows the command value
        return Statusword.SETPOINT_ACK if self.control.state is State402.OPERATION_ENABLED \
            else 0

    def limited(self) -> bool:
        return self._limited
