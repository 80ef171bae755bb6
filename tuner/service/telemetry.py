"""Telemetry batching (pure): TPDO samples in, numbered :class:`TelemetryBatch` records out.

The service feeds one :class:`Sample` per communication cycle and publishes each batch the
batcher returns; sequence numbers let a subscriber detect loss (batch ``seq`` increments by
one, ``first_sample`` counts samples).
"""
from __future__ import annotations

from dataclasses import dataclass

from protocol.errors import ConfigError
from protocol.schemas import TelemetryBatch


@dataclass(frozen=True)
class Sample:
    time: float                 # drive time [s]
    position: float
    following_error: float
    torque: float
    statusword: int


class TelemetryBatcher:
    """Collects ``batch_size`` samples of one drive into a :class:`TelemetryBatch`."""

    def __init__(self, drive: str, batch_size: int = 50, dt: float = 1e-3) -> None:
        if not isinstance(batch_size, int) or not 1 <= batch_size <= 10_000:
            raise ConfigError(f"batch_size (={batch_size!r}) must be an integer in [1, 10000]")
        if not dt > 0:
            raise ConfigError(f"dt (={dt!r}) must be > 0 s")
        self.drive = drive
        self.batch_size = batch_size
        self.dt = float(dt)
        self._seq = 0
        self._n_samples = 0
        self._buf: list[Sample] = []

    def add(self, sample: Sample) -> TelemetryBatch | None:
        """Add one sample; return a full batch when one is complete."""
        self._buf.append(sample)
        if len(self._buf) >= self.batch_size:
            return self.flush()
        return None

    def flush(self) -> TelemetryBatch | None:
        """The pending samples as a batch (None when there are none)."""
        if not self._buf:
            return None
        buf, self._buf = self._buf, []
        batch = TelemetryBatch(
            drive=self.drive, seq=self._seq, first_sample=self._n_samples, t0=buf[0].time,
            dt=self.dt, position=tuple(s.position for s in buf),
            following_error=tuple(s.following_error for s in buf),
            torque=tuple(s.torque for s in buf), statusword=tuple(s.statusword for s in buf))
        self._seq += 1
        self._n_samples += len(buf)
        return batch


class GapDetector:
    """Subscriber side: counts lost batches and samples from the sequence numbers."""

    def __init__(self) -> None:
        self.next_seq: int | None = None
        self.next_sample: int | None = None
        self.lost_batches = 0
        self.lost_samples = 0
        self.out_of_order = 0
        self.received_samples = 0

    def feed(self, batch: TelemetryBatch) -> None:
        if self.next_seq is not None:
            if batch.seq < self.next_seq:
                self.out_of_order += 1
                return
            self.lost_batches += batch.seq - self.next_seq
            self.lost_samples += batch.first_sample - (self.next_sample or 0)
        self.next_seq = batch.seq + 1
        self.next_sample = batch.first_sample + len(batch)
        self.received_samples += len(batch)
