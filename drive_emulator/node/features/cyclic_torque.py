"""Cyclic synchronous torque mode (CST, CiA 402 mode 10): 0x6071 + the torque offset
0x60B2 (thousandths of the rated torque 0x6076) is the command at every cycle, limited
to the max torque 0x6072; the current loop is ideal, so the torque actual 0x6077 is the
command that reaches the plant after the computation delay."""
from __future__ import annotations

from drive_emulator.node.features.modes import CyclicSynchronousMode
from protocol.od import Index, Loop, ModeOfOperation


class CyclicSynchronousTorque(CyclicSynchronousMode):
    """The target torque goes to the plant at each cycle."""

    code = ModeOfOperation.CYCLIC_SYNC_TORQUE
    label = "CST"
    loop = Loop.TORQUE
    position_mode = False

    def _follow(self) -> None:
        v = self.node.values
        self.node.drive.set_torque_setpoint(
            float(v[(Index.TARGET_TORQUE, 0)]) * v[(Index.RATED_TORQUE, 0)] / 1e6)
