"""Store and restore (CiA 301 0x1010 'save', 0x1011 'load') through the node's
:class:`~drive_emulator.node.store.ParameterStore`.

The body saved is the persistent entries of the dictionary plus what the features add
(:meth:`~.base.Feature.save`: the plant overrides, the active controller set).

A store that cannot be used -- unreadable, not the store format, a CRC mismatch, a body
of the wrong shape, plant parameters that do not build the drive -- is never applied in
part: the drive boots with its defaults AND says so: :attr:`Persistence.status` reads
``corrupt: <why>; defaults used``, EMCY 0x6310 (loss of parameters) follows the boot-up
frame, which also sets 0x1001 and enters 0x1003. The store file itself is moved aside by
the store (:class:`~drive_emulator.node.store.FileStore`), never overwritten.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

from drive_emulator.node.features.base import Feature, abort
from drive_emulator.node.frame import Frame
from protocol.errors import ServotwinError
from protocol.od import (
    LOAD_SIGNATURE, SAVE_SIGNATURE, EmcyCode, Entry, Index, SdoAbort,
)

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode

#: 0x1010:1 / 0x1011:1 read 1: the device saves (restores) on command
_ON_COMMAND = 1


class Persistence(Feature):
    """0x1010 / 0x1011 and the snapshot of what 'save' stores."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        #: what the last power-on / reset node found: none, loaded, corrupt: ...
        self.status = "none"
        self._report = False
        for index, write in ((Index.STORE_PARAMETERS, self._write_save),
                             (Index.RESTORE_DEFAULTS, self._write_load)):
            node.add_write_callback(index, write, subindex=1)
            node.add_read_callback(index, lambda e: _ON_COMMAND, subindex=1)

    def load(self, report: bool = True) -> Mapping[str, Any] | None:
        """The stored body, None without a store or for a corrupt one (defaults then,
        never a half-applied store). ``report``: a boot (power-on, reset node) whose
        :attr:`status` and EMCY say what was found."""
        try:
            body = self.node.store.load()
        except (ServotwinError, OSError) as err:
            if report:
                self.refuse(str(err))
            return None
        if report:
            self.status = "none" if body is None else "loaded"
            self._report = False
        return body

    def refuse(self, why: str) -> None:
        """The store of this boot cannot be used: defaults, reported by EMCY 0x6310."""
        self.status = f"corrupt: {why}; defaults used"
        self._report = True

    def boot_emcy(self) -> list[Frame]:
        """EMCY 0x6310 once after a boot that refused the store."""
        if not self._report:
            return []
        self._report = False
        return [self.node.emcy(EmcyCode.PARAMETERS_LOST)]

    def snapshot(self) -> dict[str, Any]:
        """The body 0x1010 saves: persistent entries, plant overrides, active set."""
        node = self.node
        entries = {f"{e.index:04X}:{e.subindex:02X}": node.values[(e.index, e.subindex)]
                   for e in node.od.entries()
                   if e.persist and e.index != Index.PLANT_PARAMETERS}
        body: dict[str, Any] = {"node_id": node.node_id, "entries": entries}
        for f in node.features:
            f.save(body)
        return body

    def _write_save(self, e: Entry, value: Any) -> Sequence[Frame]:
        if value != SAVE_SIGNATURE:
            raise abort(SdoAbort.CANNOT_STORE, "signature must be 'save' (0x65766173)")
        try:
            self.node.store.save(self.snapshot())
        except (OSError, ServotwinError, ValueError) as err:
            raise abort(SdoAbort.CANNOT_STORE, f"store failed: {err}") from err
        return []

    def _write_load(self, e: Entry, value: Any) -> Sequence[Frame]:
        if value != LOAD_SIGNATURE:
            raise abort(SdoAbort.CANNOT_STORE, "signature must be 'load' (0x64616F6C)")
        try:
            self.node.store.clear()
        except OSError as err:
            raise abort(SdoAbort.CANNOT_STORE, f"restore failed: {err}") from err
        return []
