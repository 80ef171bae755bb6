"""The simulated plant and the loop around it: 0x2000 (catalog name, variant, parameter
names), 0x2001 (physical parameters of the SIMULATED plant), 0x2002 (the declared
nominal model), 0x2010 (sample period, delay, structure, cycle ratio, scaling).

0x2001 holds as many entries as the plant has physical parameters (sub-index 0); the
entries past them do not exist (0x06090011 on read and write). A value outside the
parameter's physical range (:func:`protocol.catalog.physical_ranges`) is refused with
0x06090031 / 0x06090032."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

from drive_emulator.node import cia402
from drive_emulator.node.features.base import Feature, abort
from drive_emulator.node.frame import Frame
from protocol import codecs
from protocol.errors import ConfigError
from protocol.od import MAX_PLANT_PARAMS, Entry, Index, LoopSub, PlantSub, SdoAbort, State402
from protocol.paramset import Structure

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode

class Plant(Feature):
    """What the drive declares about its plant and loop; perturbation of the plant."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        node.add_read_callback(Index.PLANT_MODEL, self._read_model)
        node.add_read_callback(Index.PLANT_PARAMETERS, self._read_parameter)
        node.add_write_callback(Index.PLANT_PARAMETERS, self._write_parameter)

    def drive_built(self) -> None:
        d = self.node.drive
        v = self.node.values
        v[(Index.PLANT, PlantSub.NAME)] = d.plant_name
        v[(Index.PLANT, PlantSub.VARIANT)] = d.plant_variant
        names, vals = d.plant_param_names, d.plant_param_values
        if len(names) > MAX_PLANT_PARAMS:
            raise ConfigError(f"plant {d.plant_name!r} has {len(names)} physical parameters, "
                              f"0x2001 holds at most {MAX_PLANT_PARAMS}")
        v[(Index.PLANT, PlantSub.PARAMETER_NAMES)] = ",".join(names)
        v[(Index.PLANT_PARAMETERS, 0)] = len(names)
        for i in range(1, MAX_PLANT_PARAMS + 1):
            v[(Index.PLANT_PARAMETERS, i)] = float(vals[i - 1]) if i <= len(names) else 0.0
        loop = Index.LOOP
        v[(loop, LoopSub.SAMPLE_PERIOD)] = d.Ts
        v[(loop, LoopSub.DELAY)] = d.delay_samples
        v[(loop, LoopSub.STRUCTURE)] = int(Structure.from_name(d.structure))
        v[(loop, LoopSub.CYCLE_RATIO)] = d.cycle_ratio
        v[(loop, LoopSub.CYCLE)] = d.Ts * d.cycle_ratio
        v[(loop, LoopSub.MODE)] = 1 if self.node.config.realtime else 0
        v[(loop, LoopSub.INCREMENTS_PER_UNIT)] = self.node.config.increments_per_unit
        v[(loop, LoopSub.STRUCTURE_NAME)] = d.structure
        # the velocity loop exists where the declared plant's position integrates
        vs = d.velocity_structure if d.integrating else ""
        v[(loop, LoopSub.VELOCITY_STRUCTURE)] = int(Structure.from_name(vs)) if vs else 0
        v[(loop, LoopSub.VELOCITY_STRUCTURE_NAME)] = vs

    def save(self, body: dict[str, Any]) -> None:
        body["plant"] = dict(self.node.plant_overrides)

    def _read_model(self, e: Entry) -> bytes:
        return codecs.encode_plant_model(self.node.drive.nominal_model)

    def _in_use(self, e: Entry) -> None:
        limit = int(self.node.values[(Index.PLANT_PARAMETERS, 0)])
        if e.subindex > limit:
            raise abort(SdoAbort.NO_SUBINDEX, f"entry {e.subindex} > {limit} in use")

    def _read_parameter(self, e: Entry) -> Any:
        self._in_use(e)
        return self.node.values[(e.index, e.subindex)]

    def _write_parameter(self, e: Entry, value: Any) -> Sequence[Frame]:
        self._in_use(e)
        d = self.node.drive
        name = d.plant_param_names[e.subindex - 1]
        span = d.plant_param_ranges[e.subindex - 1]
        if span is not None and not span[0] <= value <= span[1]:
            raise abort(SdoAbort.VALUE_TOO_HIGH if value > span[1] else SdoAbort.VALUE_TOO_LOW,
                        f"{name} (={value!r}) must be in [{span[0]:g}, {span[1]:g}]")
        state = self.node.control.state
        if state in cia402.ENABLED_STATES or state is State402.FAULT_REACTION_ACTIVE:
            raise abort(SdoAbort.DEVICE_STATE, "plant parameters are writable only when "
                                               "not operation enabled")
        self.node.rebuild_drive({**self.node.plant_overrides, name: float(value)})
        return []
