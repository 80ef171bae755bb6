"""The trace recorder (0x2200) and its data (0x2201, DOMAIN).

The signal names (0x2200:1) are checked when written: each one a signal of this drive,
at least one, none twice (0x06090030 otherwise, the old list kept)."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

from drive_emulator.node.features.base import Feature, abort
from drive_emulator.node.frame import Frame
from protocol import codecs
from protocol.errors import ConfigError
from protocol.od import Entry, Index, RecorderSub, SdoAbort

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode

#: 0x2200:5 commands
ARM, STOP = 1, 2


class Recorder(Feature):
    """Configure and arm from the dictionary; state and count mirrored back."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        node.add_write_callback(Index.RECORDER, self._write_control,
                                subindex=RecorderSub.CONTROL)
        node.add_write_callback(Index.RECORDER, self._write_signals,
                                subindex=RecorderSub.SIGNALS)
        node.add_read_callback(Index.RECORDER_DATA, self._read_data)

    def mirror(self) -> None:
        rec = self.node.drive.recorder
        self.node.values[(Index.RECORDER, RecorderSub.STATE)] = int(rec.state_code)
        self.node.values[(Index.RECORDER, RecorderSub.CAPTURED)] = int(rec.captured)

    def _write_signals(self, e: Entry, value: Any) -> Sequence[Frame]:
        names = codecs.split_names(str(value))
        available = self.node.drive.recorder.signals
        bad = [n for n in names if n not in available]
        if bad or not names or len(set(names)) != len(names):
            why = f"unknown signal(s) {bad}" if bad else \
                "no signal" if not names else "a signal named twice"
            raise abort(SdoAbort.INVALID_VALUE, f"0x2200:1 {why}; allowed: {list(available)}")
        self.node.values[(e.index, e.subindex)] = value
        return []

    def _write_control(self, e: Entry, value: Any) -> Sequence[Frame]:
        rec = self.node.drive.recorder
        v = self.node.values
        r = Index.RECORDER
        if value == ARM:
            try:
                rec.configure(signals=codecs.split_names(v[(r, RecorderSub.SIGNALS)]),
                              length=int(v[(r, RecorderSub.LENGTH)]),
                              decimation=int(v[(r, RecorderSub.DECIMATION)]),
                              trigger=int(v[(r, RecorderSub.TRIGGER)]))
                rec.arm()
            except ConfigError as err:
                raise abort(SdoAbort.INVALID_VALUE, str(err)) from err
        elif value == STOP:
            rec.stop()
        self.node.mirror()
        return []

    def _read_data(self, e: Entry) -> bytes:
        data = self.node.drive.recorder.capture()
        if data is None:
            raise abort(SdoAbort.NO_DATA, "nothing recorded")
        return data.encode()
