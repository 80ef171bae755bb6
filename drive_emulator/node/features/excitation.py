"""The excitation generator (0x2300): chirp or multisine at the torque command or the
position reference."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

from drive_emulator.node.features.base import Feature, abort
from drive_emulator.node.frame import Frame
from protocol.errors import ConfigError
from protocol.od import Entry, ExcitationSub, Index, SdoAbort

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode

#: 0x2300:8 command
START = 1


class Excitation(Feature):
    """Start / stop from the dictionary; 0x2300:9 mirrors whether it runs."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        node.add_write_callback(Index.EXCITATION, self._write_control,
                                subindex=ExcitationSub.CONTROL)

    def mirror(self) -> None:
        self.node.values[(Index.EXCITATION, ExcitationSub.ACTIVE)] = \
            1 if self.node.drive.excitation.active else 0

    def _write_control(self, e: Entry, value: Any) -> Sequence[Frame]:
        v = self.node.values
        x = Index.EXCITATION
        exc = self.node.drive.excitation
        if value == START:
            try:
                exc.start(kind=int(v[(x, ExcitationSub.TYPE)]),
                          f0=v[(x, ExcitationSub.START_FREQUENCY)],
                          f1=v[(x, ExcitationSub.END_FREQUENCY)],
                          amplitude=v[(x, ExcitationSub.AMPLITUDE)],
                          point=int(v[(x, ExcitationSub.INJECTION_POINT)]),
                          duration_s=v[(x, ExcitationSub.DURATION)],
                          seed=int(v[(x, ExcitationSub.SEED)]))
            except ConfigError as err:
                raise abort(SdoAbort.INVALID_VALUE, str(err)) from err
        else:
            exc.stop()
        self.node.mirror()
        return []
