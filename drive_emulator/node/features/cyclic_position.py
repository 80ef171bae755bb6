"""Cyclic synchronous position mode (CSP, CiA 402 mode 8): 0x607A is the loop's
reference at every cycle (limited to the software position limits 0x607D, bit 11; on a
modulo axis 0x607B the equivalent position nearest the demand).
The velocity offset 0x60B1 is the velocity feedforward: the
reference moves on from 0x607A at it within the cycle (until the next set-point); the
torque offset 0x60B2 is added to the command."""
from __future__ import annotations

from drive_emulator.node.features.modes import CyclicSynchronousMode
from protocol.od import Index, ModeOfOperation


class CyclicSynchronousPosition(CyclicSynchronousMode):
    """The target position goes into the loop at each cycle while operation is enabled."""

    code = ModeOfOperation.CYCLIC_SYNC_POSITION
    label = "CSP"

    def power_on(self) -> None:
        self._limited = False

    def limited(self) -> bool:
        return self._limited

    def _follow(self) -> None:
        v = self.node.values
        c = self.control
        x, self._limited = c.target_position(int(v[(Index.TARGET_POSITION, 0)]))
        velocity = 0.0 if self._limited and not c.modulo \
            else v[(Index.VELOCITY_OFFSET, 0)] / c.increments
        self.node.drive.set_position_setpoint(x, velocity)
