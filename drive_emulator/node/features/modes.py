"""The interface of a CiA 402 mode of operation (0x6060), as the device control calls it.

A mode is one class with a ``code`` (the 0x6060 value) and the hooks below; every mode
sees every hook and acts when it is the one shown in 0x6061 (:attr:`OperationMode.active`)
where the profile says so. Profile position is :mod:`.profile_position`, cyclic
synchronous position :mod:`.cyclic_position`; a velocity, torque or homing mode is a new
module with one such class, given to :class:`~.device_control.DeviceControl`.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from protocol.od import Index

if TYPE_CHECKING:
    from drive_emulator.node.features.device_control import DeviceControl


class OperationMode:
    """One mode of operation.

    Parameters
    ----------
    control : DeviceControl
        The state machine the mode runs under (its node, state, increments).
    """

    #: 0x6060 value (:class:`protocol.od.ModeOfOperation`)
    code: ClassVar[int]
    #: short name for messages (PP, CSP, ...)
    label: ClassVar[str]

    def __init__(self, control: "DeviceControl") -> None:
        self.control = control
        self.node = control.node
        self.power_on()

    @property
    def active(self) -> bool:
        """This mode is the one shown in 0x6061."""
        return self.node.values.get((Index.MODES_DISPLAY, 0)) == self.code

    def power_on(self) -> None:
        """Reset node / power-on."""

    def selected(self) -> None:
        """0x6060 was written (this mode or another one)."""

    def enabled(self) -> None:
        """The drive entered an enabled state (the loop closes)."""

    def controlword(self, cw: int, previous: int) -> None:
        """A controlword was applied (after the state machine stepped)."""

    def before_cycle(self) -> None:
        """Before a cycle: set-points into the drive."""

    def after_cycle(self, position: float, dt: float) -> None:
        """After a cycle; ``position`` actual [increments], ``dt`` the cycle [s]."""

    def status_bits(self) -> int:
        """Mode-specific statusword bits (10, 12, 13) while this mode is active."""
        return 0
