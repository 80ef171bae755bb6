"""Cyclic synchronous torque mode (CST, CiA 402 mode 10): 0x6071 + the torque offset
0x60B2 (thousandths of the rated torque 0x6076) is the command at every cycle, limited
to the max torque 0x6072; the current loop is ideal, so the torque actual 0x6077 is the
command that reaches the plant after the computation delay."""
from __future__ import annotations

from drive_emulator.node.features.modes import OperationMode
from protocol.od import Index, Loop, ModeOfOperation, State402, Statusword


class CyclicSynchronousTorque(OperationMode):
    """The target torque goes to the plant at each cycle."""

    code = ModeOfOperation.CYCLIC_SYNC_TORQUE
    label = "CST"
    loop = Loop.TORQUE
    position_mode = False
    torque_offset = True

    def _follow(self) -> None:
        v = self.node.values
        self.node.drive.set_torque_setpoint(
            float(v[(Index.TARGET_TORQUE, 0)]) * v[(Index.RATED_TORQUE, 0)] / 1e6)

    def enabled(self) -> None:
        if self.active:
            self._follow()

    def before_cycle(self) -> None:
        if self.control.state is State402.OPERATION_ENABLED and self.active:
            self._follow()

    def status_bits(self) -> int:
        return Statusword.SETPOINT_ACK if self.control.state is State402.OPERATION_ENABLED \
            else 0
