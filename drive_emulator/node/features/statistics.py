"""Statistics (0x2400): counters of cycles, overruns, SDO aborts, SYNC and PDOs."""
from __future__ import annotations

from typing import TYPE_CHECKING

from drive_emulator.node.features.base import Feature
from protocol.od import Entry, Index, Statistic

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode
    from drive_emulator.sim.drive import CycleResult
    from drive_emulator.node.frame import Frame


class Statistics(Feature):
    """0x2400:1-7, read live (UNSIGNED32, wrapping)."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        self._counts = {s: 0 for s in Statistic}
        node.add_read_callback(Index.STATISTICS, self._read)

    def count(self, which: Statistic, n: int = 1) -> None:
        self._counts[which] += n

    def get(self, which: Statistic | int) -> int:
        return self._counts[Statistic(which)]

    def _read(self, e: Entry) -> int:
        if e.subindex == 0:
            return self.node.values[(e.index, 0)]
        return self._counts[Statistic(e.subindex)] & 0xFFFFFFFF

    def after_cycle(self, result: "CycleResult", now: float) -> list["Frame"]:
        self._counts[Statistic.CYCLES] += 1
        self._counts[Statistic.SAMPLES] = self.node.drive.sample_index & 0xFFFFFFFF
        return []
