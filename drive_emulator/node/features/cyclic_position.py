"""Cyclic synchronous position mode (CSP, CiA 402 mode 8): 0x607A is the loop's
reference at every cycle."""
from __future__ import annotations

from drive_emulator.node.features.modes import OperationMode
from protocol.od import Index, ModeOfOperation, State402, Statusword


class CyclicSynchronousPosition(OperationMode):
    """The target position goes into the loop at each cycle while operation is enabled."""

    code = ModeOfOperation.CYCLIC_SYNC_POSITION
    label = "CSP"

    def _follow(self) -> None:
        self.node.drive.set_position_setpoint(self.node.values[(Index.TARGET_POSITION, 0)]
                                              / self.control.increments)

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
