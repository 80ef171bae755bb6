"""Statistics (0x2400): counters of cycles, overruns, SDO aborts, SYNC and PDOs, frames
delayed by the bitrate, and the bus load the drive's configuration puts on its bus
(:mod:`protocol.busload`, computed when read)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from drive_emulator.node.features.base import Feature
from protocol.busload import bits_per_second, drive_streams
from protocol.od import Entry, Index, Statistic

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode
    from drive_emulator.node.frame import Frame
    from drive_emulator.sim.drive import CycleResult

_U16_MAX = 0xFFFF


class Statistics(Feature):
    """0x2400, read live (UNSIGNED32 counters wrap)."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        self._counts = {s: 0 for s in Statistic}
        node.add_read_callback(Index.STATISTICS, self._read)

    def count(self, which: Statistic, n: int = 1) -> None:
        self._counts[which] += n

    def get(self, which: Statistic | int) -> int:
        """A counter, or the bus load figures (8-11)."""
        which = Statistic(which)
        if which in (Statistic.BUS_BITS, Statistic.SYNC_BITS, Statistic.BITRATE,
                     Statistic.BUS_LOAD):
            return self._bus(which)
        return self._counts[which]

    def _bus(self, which: Statistic) -> int:
        node = self.node
        bitrate = node.config.bitrate
        if which is Statistic.BITRATE:
            return bitrate
        streams = drive_streams(node.values, node.node_id, node.cycle_period)
        sync = bits_per_second(s for s in streams if s.name == "SYNC")
        own = bits_per_second(s for s in streams if s.name != "SYNC")
        if which is Statistic.SYNC_BITS:
            return round(sync)
        if which is Statistic.BUS_BITS:
            return round(own)
        return min(_U16_MAX, round(1e4 * (own + sync) / bitrate))

    def _read(self, e: Entry) -> int:
        if e.subindex == 0:
            return self.node.values[(e.index, 0)]
        return self.get(e.subindex) & 0xFFFFFFFF

    def after_cycle(self, result: "CycleResult", now: float) -> list["Frame"]:
        self._counts[Statistic.CYCLES] += 1
        self._counts[Statistic.SAMPLES] = self.node.drive.sample_index & 0xFFFFFFFF
        return []
