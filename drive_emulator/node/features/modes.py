"""The interface of a CiA 402 mode of operation (0x6060), as the device control calls it.

A mode is one class with a ``code`` (the 0x6060 value) and the hooks below; every mode
sees every hook and acts when it is the one shown in 0x6061 (:attr:`OperationMode.active`)
where the profile says so. Profile position is :mod:`.profile_position`, cyclic
synchronous position :mod:`.cyclic_position`, interpolated position
:mod:`.interpolated_position`, profile velocity :mod:`.profile_velocity`,
cyclic synchronous velocity and torque :mod:`.cyclic_velocity` and :mod:`.cyclic_torque`;
a new mode is a new module with one such class, given to
:class:`~.device_control.DeviceControl`.

Each mode names the loop the drive closes for it (:attr:`OperationMode.loop`): the
position loop, the velocity loop (its own set, 0x2110; on a plant without a velocity
set the position loop follows the integral of the velocity demand) or the torque
"loop" (the demand goes to the plant).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from protocol.od import Index, Loop, State402, Statusword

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
    #: the loop the mode runs on (:meth:`DeviceControl.loop_wanted` resolves VELOCITY)
    loop: ClassVar[Loop] = Loop.POSITION
    #: the mode commands positions: the following error monitor (0x6065) applies
    position_mode: ClassVar[bool] = True
    #: the mode takes the torque offset 0x60B2 (the cyclic synchronous modes)
    torque_offset: ClassVar[bool] = False
    #: the software position limits 0x607D apply (a fault past them)
    software_limits: ClassVar[bool] = True
    #: an active limit switch stops the demand (not in homing, which looks for them)
    switch_stop: ClassVar[bool] = True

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
        """The drive entered an enabled state (the loop closes), or this mode was
        selected while it was enabled: the mode sets the drive's demand."""

    def controlword(self, cw: int, previous: int) -> None:
        """A controlword was applied (after the state machine stepped)."""

    def before_cycle(self) -> None:
        """Before a cycle: set-points into the drive."""

    def after_cycle(self, position: float, dt: float) -> None:
        """After a cycle; ``position`` actual [increments, as 0x6064], ``dt`` the cycle
        [s] (the plant position is ``control.actual``)."""

    def status_bits(self) -> int:
        """Mode-specific statusword bits (10, 12, 13) while this mode is active."""
        return 0

    def limited(self) -> bool:
        """A set-point of this mode is being limited (statusword bit 11)."""
        return False


class CyclicSynchronousMode(OperationMode):
    """The cyclic synchronous modes (CSP, CSV, CST): the target object is taken into the
    drive when the loop closes and before every cycle while operation is enabled, and the
    statusword acknowledges the set-point (the drive follows the command value)."""

    torque_offset = True

    def _follow(self) -> None:
        """Take this mode's target objects into the drive."""
        raise NotImplementedError

    def enabled(self) -> None:
        if self.active:
            self._follow()

    def before_cycle(self) -> None:
        if self.control.state is State402.OPERATION_ENABLED and self.active:
            self._follow()

    def status_bits(self) -> int:
        return Statusword.SETPOINT_ACK if self.control.state is State402.OPERATION_ENABLED \
            else 0
