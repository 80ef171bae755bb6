"""The controller sets: staged (0x2100, 0x2106), names (0x2101), commit (0x2102) and the
active set (0x2103, 0x2104) of the position loop, and the same objects 0x10 above
(0x2110-0x2116) for the velocity loop of the velocity modes (structure ``velocity-pi``).
Each loop is one :class:`ControllerSet` built on its :class:`protocol.od.ControllerObjects`.

A set is written entry by entry into 0x2100 (or at once as packed REAL64 into 0x2106):
these cells are the only staged copy. A commit takes the whole staged set as one
:class:`protocol.paramset.ParamSet` (count and finiteness checked), hands it to the
drive, which validates it once (ranges, closed loop stable on the declared model) and
swaps it in between two samples, all or nothing.
0x2100 and 0x2104 hold as many entries as the structure has parameters (sub-index 0);
the entries past them do not exist (0x06090011 on read and write).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Sequence

from drive_emulator.node import cia402
from drive_emulator.node.features.base import Feature, Key, Stored, abort
from drive_emulator.node.frame import Frame
from protocol import paramset
from protocol.errors import ConfigError, DesignError, ServotwinError
from protocol.od import (CONTROLLER_OBJECTS, MAX_PARAMS, ActiveSetSub, Entry, Loop,
                         SdoAbort, State402)
from protocol.paramset import ParamSet, Structure

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode


class ControllerSet(Feature):
    """Staged and active controller parameters of one loop.

    Parameters
    ----------
    node : DriveNode
    loop : Loop
        ``POSITION``: the drive's structure (0x2010:3), objects 0x2100-0x2106;
        ``VELOCITY``: ``velocity-pi`` (0x2010:9), objects 0x2110-0x2116.
    """

    def __init__(self, node: "DriveNode", loop: Loop = Loop.POSITION) -> None:
        super().__init__(node)
        self.loop = loop
        o = self.objects = CONTROLLER_OBJECTS[loop]
        self.structure = Structure.LPP if loop is Loop.POSITION else Structure.VELOCITY_PI
        self._key = "controller" if loop is Loop.POSITION else f"{loop.value}_controller"
        node.add_write_callback(o.staged, self._write_staged, range_check=False)
        node.add_read_callback(o.staged, self._read_in_use)
        node.add_read_callback(o.active, self._read_in_use)
        node.add_write_callback(o.packed, self._write_packed)
        node.add_read_callback(o.packed, self._read_packed)
        node.add_write_callback(o.commit, self._write_commit)

    @property
    def names(self) -> tuple[str, ...]:
        return self.structure.param_names

    # ------------------------------------------------------------ life cycle
    def drive_built(self) -> None:
        d = self.node.drive
        v = self.node.values
        o = self.objects
        if self.loop is Loop.POSITION:
            self.structure = Structure.from_name(d.structure)
        names = self.names
        if len(names) > MAX_PARAMS:
            raise ConfigError(f"structure {d.structure!r} has {len(names)} parameters, "
                              f"the object dictionary holds at most {MAX_PARAMS}")
        v[(o.names, 0)] = ",".join(names)
        v[(o.staged, 0)] = len(names)
        v[(o.active, 0)] = len(names)
        ap = d.active_params if self.loop is Loop.POSITION else d.velocity_params
        self._set_active(0, [float(ap[n]) for n in names] if ap else [])

    def drive_rebuilt(self, saved: Mapping[Key, Any]) -> None:
        # keep the active set when it is still valid on the new declared model
        o = self.objects
        old_names = tuple(str(saved[(o.names, 0)]).split(","))
        n = int(saved[(o.active_id, ActiveSetSub.COUNT)])
        values = [saved[(o.active, i)] for i in range(1, n + 1)]
        set_id = saved[(o.active_id, ActiveSetSub.SET_ID)]
        if values and old_names == self.names:
            try:
                self._activate(set_id, ParamSet(self.structure, tuple(values)))
            except ServotwinError:
                pass
        self._stage_from_active()

    def reset_application(self, stored: Stored) -> None:
        self._restore(stored)
        self._stage_from_active()

    def save(self, body: dict[str, Any]) -> None:
        values = self.active_values()
        if values:
            o = self.objects
            body[self._key] = {
                "structure": self.structure.label,
                "set_id": int(self.node.values[(o.active_id, ActiveSetSub.SET_ID)]),
                "crc32": int(self.node.values[(o.active_id, ActiveSetSub.CRC32)]),
                "names": list(self.names), "values": values}

    # --------------------------------------------------------------- sets
    def _set_active(self, set_id: int, values: Sequence[float]) -> None:
        v = self.node.values
        o = self.objects
        v[(o.active_id, ActiveSetSub.SET_ID)] = int(set_id)
        v[(o.active_id, ActiveSetSub.CRC32)] = paramset.crc32(values)
        v[(o.active_id, ActiveSetSub.COUNT)] = len(values)
        v[(o.commit, 0)] = int(set_id)
        for i in range(1, MAX_PARAMS + 1):
            v[(o.active, i)] = float(values[i - 1]) if i <= len(values) else 0.0

    def _activate(self, set_id: int, ps: ParamSet) -> None:
        """The drive validates and swaps ``ps`` in (raises, changing nothing, if it
        refuses), then 0x2103 / 0x2104 show it."""
        self.node.drive.apply_params(ps.as_mapping(), self.structure.label)
        self._set_active(set_id, ps.values)

    def _stage_from_active(self) -> None:
        v = self.node.values
        o = self.objects
        for i in range(1, MAX_PARAMS + 1):
            v[(o.staged, i)] = v[(o.active, i)]

    def active_values(self) -> list[float]:
        v = self.node.values
        n = int(v[(self.objects.active_id, ActiveSetSub.COUNT)])
        return [v[(self.objects.active, i)] for i in range(1, n + 1)]

    def _restore(self, stored: Stored) -> None:
        ctl = (stored or {}).get(self._key)
        if not isinstance(ctl, dict) or ctl.get("structure") != self.structure.label:
            return
        values = ctl.get("values")
        if not isinstance(values, list):
            return
        try:
            self._activate(int(ctl.get("set_id", 0)) & 0xFFFFFFFF,
                           ParamSet(self.structure, tuple(values)))
        except (ServotwinError, TypeError, ValueError):
            return                                    # stored set refused: keep defaults

    def staged(self) -> ParamSet:
        """The staged cells as one set (ConfigError for a non-finite value)."""
        v = self.node.values
        return ParamSet(self.structure, tuple(float(v[(self.objects.staged, i)])
                                              for i in range(1, len(self.names) + 1)))

    def commit(self, set_id: int) -> list[Frame]:
        """Validate the whole staged set and swap it in (0x2102); all or nothing.

        Returns the frames the commit causes (the EMCY error reset when the drive had
        refused to enable for want of a set).

        Raises
        ------
        SdoAbortError
            0x08000022 in fault reaction or while a profile move runs; 0x06090030 for a
            non-finite or out-of-range value; 0x08000020 for a set the loop refuses
            (closed loop unstable on the declared model).
        """
        state = self.node.control.state
        d = self.node.drive
        if state is State402.FAULT_REACTION_ACTIVE or (
                state in cia402.ENABLED_STATES and not d.move_done):
            raise abort(SdoAbort.DEVICE_STATE, "a move is running")
        try:
            self._activate(set_id, self.staged())
        except DesignError as err:
            raise abort(SdoAbort.CANNOT_STORE, str(err)) from err
        except ConfigError as err:
            raise abort(SdoAbort.INVALID_VALUE, str(err)) from err
        return self.node.control.set_available()

    # -------------------------------------------------------------- objects
    def _in_use(self, e: Entry) -> None:
        if e.subindex > len(self.names):
            raise abort(SdoAbort.NO_SUBINDEX, f"entry {e.subindex} > {len(self.names)} in use")

    def _read_in_use(self, e: Entry) -> Any:
        self._in_use(e)
        return self.node.values[(e.index, e.subindex)]

    def _write_staged(self, e: Entry, value: Any) -> Sequence[Frame]:
        self._in_use(e)
        self.node.values[(e.index, e.subindex)] = value
        return []

    def _write_packed(self, e: Entry, value: Any) -> Sequence[Frame]:
        n = len(self.names)
        if len(value) != 8 * n:
            raise abort(SdoAbort.LENGTH_TOO_HIGH if len(value) > 8 * n
                        else SdoAbort.LENGTH_TOO_LOW, f"need {8 * n} bytes")
        for i, x in enumerate(paramset.unpack(value), 1):
            self.node.values[(self.objects.staged, i)] = x
        return []

    def _read_packed(self, e: Entry) -> bytes:
        v = self.node.values
        return paramset.pack([v[(self.objects.staged, i)]
                              for i in range(1, len(self.names) + 1)])

    def _write_commit(self, e: Entry, value: Any) -> Sequence[Frame]:
        if value < 1:
            raise abort(SdoAbort.VALUE_TOO_LOW, "the set id of a commit is >= 1 (0 is the "
                                                "power-on set)")
        return self.commit(int(value))
