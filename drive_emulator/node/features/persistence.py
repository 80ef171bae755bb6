"""Store and restore (CiA 301 0x1010 'save', 0x1011 'load') through the node's
:class:`~drive_emulator.node.store.ParameterStore`.

The body saved is the persistent entries of the dictionary plus what the features add
(:meth:`~.base.Feature.save`: the plant overrides, the active controller set).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

from drive_emulator.node.features.base import Feature, abort
from drive_emulator.node.frame import Frame
from protocol.errors import ServotwinError
from protocol.od import LOAD_SIGNATURE, SAVE_SIGNATURE, Entry, Index, SdoAbort

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode

#: 0x1010:1 / 0x1011:1 read 1: the device saves (restores) on command
_ON_COMMAND = 1


class Persistence(Feature):
    """0x1010 / 0x1011 and the snapshot of what 'save' stores."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        for index, write in ((Index.STORE_PARAMETERS, self._write_save),
                             (Index.RESTORE_DEFAULTS, self._write_load)):
            node.add_write_callback(index, write, subindex=1)
            node.add_read_callback(index, lambda e: _ON_COMMAND, subindex=1)

    def load(self) -> Mapping[str, Any] | None:
        """The stored body, None without a store or for a corrupt one (defaults then,
        never a half-applied store)."""
        try:
            return self.node.store.load()
        except (ServotwinError, OSError):
            return None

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
