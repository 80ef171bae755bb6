"""Interpolated position mode (IP, CiA 402 mode 7, linear interpolation): while
controlword bit 4 (enable IP) is set, each SYNC takes the set-point 0x60C1:1 and the
demand moves to it linearly in the interpolation period 0x60C2 (value x 10^index s);
statusword bit 12 shows interpolation active. The set-point is limited to the software
position limits 0x607D (bit 11). With bit 4 clear the demand holds where it is."""
from __future__ import annotations

from drive_emulator.node.features.modes import OperationMode
from protocol.od import Controlword, Index, ModeOfOperation, State402, Statusword


class InterpolatedPosition(OperationMode):
    """Linear interpolation between the set-points of consecutive SYNCs."""

    code = ModeOfOperation.INTERPOLATED_POSITION
    label = "IP"

    def power_on(self) -> None:
        self._ip = False
        self._limited = False

    def selected(self) -> None:
        self._ip = False

    def enabled(self) -> None:
        self._ip = False

    def period(self) -> float:
        """The interpolation period 0x60C2 [s]."""
        v = self.node.values
        return float(v[(Index.INTERPOLATION_PERIOD, 1)]) * \
            10.0 ** int(v[(Index.INTERPOLATION_PERIOD, 2)])

    def before_cycle(self) -> None:
        if self.control.state is not State402.OPERATION_ENABLED or not self.active:
            return
        v = self.node.values
        d = self.node.drive
        if int(v[(Index.CONTROLWORD, 0)]) & Controlword.ENABLE_IP:
            x, self._limited = self.control.target_position(
                int(v[(Index.INTERPOLATION_DATA, 1)]))
            d.interpolate(x, self.period())
            self._ip = True
        elif self._ip:
            d.hold(d.reference)
            self._ip = False
            self._limited = False

    def status_bits(self) -> int:
        return Statusword.IP_ACTIVE if self._ip else 0

    def limited(self) -> bool:
        return self._limited
