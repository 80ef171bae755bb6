"""What a feature module is: the objects it serves and the node events it reacts to.

A feature registers per-object read and write handlers with the node
(:meth:`~drive_emulator.node.device.DriveNode.add_read_callback`,
:meth:`~drive_emulator.node.device.DriveNode.add_write_callback`, the way
``canopen.LocalNode`` takes callbacks) and overrides the hooks of :class:`Feature` it
needs; every hook has a do-nothing default, so a feature implements only its own part.
The node calls the hooks of all its features in their order.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from drive_emulator.node.frame import Frame
from protocol.od import Entry, NmtState, SdoAbort
from protocol.errors import SdoAbortError

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode
    from drive_emulator.sim.drive import CycleResult

Key = tuple[int, int]
#: ``read(entry) -> value``
ReadHandler = Callable[[Entry], Any]
#: ``write(entry, value) -> frames to send``; the handler stores the value itself (or
#: refuses it with :class:`SdoAbortError`, having changed nothing)
WriteHandler = Callable[[Entry, Any], Sequence[Frame]]
#: A store body as loaded (None: no store, or a corrupt one)
Stored = Mapping[str, Any] | None


def abort(code: SdoAbort | int, message: str = "") -> SdoAbortError:
    """The exception that refuses an access with a CiA 301 abort code."""
    return SdoAbortError(int(code), message)


class Feature:
    """One function of the drive (a group of objects and their behaviour).

    Parameters
    ----------
    node : DriveNode
        The object dictionary store the feature registers its handlers with.
    """

    def __init__(self, node: "DriveNode") -> None:
        self.node = node

    # ------------------------------------------------------------ life cycle
    def drive_built(self) -> None:
        """The drive was (re)built: publish what it declares into the dictionary."""

    def drive_rebuilt(self, saved: Mapping[Key, Any]) -> None:
        """The drive was rebuilt while the node runs (``saved``: the values before)."""

    def reset_application(self, stored: Stored) -> None:
        """NMT reset node / power-on, after the defaults and the store are applied."""

    def reset_communication(self, stored: Stored) -> None:
        """NMT reset communication (also part of reset node and power-on)."""

    def nmt_changed(self, old: NmtState, new: NmtState) -> list[Frame]:
        """The NMT state changed by an NMT command (not by a reset)."""
        return []

    def save(self, body: dict[str, Any]) -> None:
        """Add this feature's part to the body 0x1010 'save' stores."""

    # ----------------------------------------------------------------- time
    def before_cycle(self) -> None:
        """Just before the drive runs one communication cycle (set-points in)."""

    def after_cycle(self, result: "CycleResult", now: float) -> list[Frame]:
        """Just after a cycle (actual values out, monitors)."""
        return []

    def mirror(self) -> None:
        """Copy the drive's own state into the dictionary (after a cycle, after a
        command to the drive)."""

    def tick(self, now: float) -> list[Frame]:
        """Time-driven work between cycles."""
        return []

    def next_deadline(self, now: float) -> float | None:
        """When :meth:`tick` next has work, None for no deadline."""
        return None
