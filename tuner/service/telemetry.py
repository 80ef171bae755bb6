"""Telemetry that states its time (pure): samples in, batches and gap records out; and the
consumer's check.

The service feeds one :class:`Sample` per communication cycle of a drive, each with its
cycle number; :class:`TelemetryBatcher` cuts them into batches of consecutive cycles and,
where cycles are missing, emits a :class:`~protocol.schemas.TelemetryGap` that names them
(first cycle, count, reason) instead of letting time jump. Sequence numbers are stamped
when a record is published (:class:`Sequencer`), so that a batch the publisher had to drop
becomes a gap record (reason ``queue_full``) in its place.

:class:`TelemetryTracker` is the subscriber side: it follows one drive's records across
service epochs and counts samples received, cycles the service reported missing (by
reason) and cycles or records lost on the way without a gap record.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Union

from protocol.errors import ConfigError
from protocol.schemas import GAP_REASONS, TelemetryBatch, TelemetryGap

Record = Union[TelemetryBatch, TelemetryGap]


@dataclass(frozen=True)
class Sample:
    """One cycle of one drive: ``cycle`` on ``time_base`` (see
    :class:`~protocol.schemas.TelemetryBatch`), ``boot`` = boot-ups seen before it."""

    time: float                 # drive time [s] = cycle * dt
    position: float
    following_error: float
    torque: float
    statusword: int
    cycle: int = 0
    boot: int = 0
    time_base: str = "drive"


class TelemetryBatcher:
    """Cuts one drive's samples into batches of ``batch_size`` consecutive cycles.

    Parameters
    ----------
    drive : str
    epoch : str
        The service epoch id stamped on every record.
    batch_size : int
    dt : float
        Communication cycle [s].
    """

    def __init__(self, drive: str, batch_size: int = 50, dt: float = 1e-3,
                 epoch: str = "") -> None:
        if not isinstance(batch_size, int) or not 1 <= batch_size <= 10_000:
            raise ConfigError(f"batch_size (={batch_size!r}) must be an integer in [1, 10000]")
        if not dt > 0:
            raise ConfigError(f"dt (={dt!r}) must be > 0 s")
        self.drive = drive
        self.epoch = epoch
        self.batch_size = batch_size
        self.dt = float(dt)
        self._buf: list[Sample] = []
        self._next: int | None = None          # the cycle expected next
        self._boot = 0
        self._base = "drive"
        self.samples = 0                        # samples taken in
        self.missing = 0                        # cycles reported missing (gap records)

    def add(self, sample: Sample) -> list[Record]:
        """Add one sample; return the records it completes (a full batch; a partial
        batch and a gap record when cycles are missing before it)."""
        out: list[Record] = []
        if sample.boot != self._boot or sample.time_base != self._base or (
                self._next is not None and sample.cycle < self._next):
            # a new run of drive cycles (boot-up, another time base, a counter that went
            # back): the batch so far ends, no gap is claimed across
            out.extend(self._flush_list())
            self._next = None
            self._boot, self._base = sample.boot, sample.time_base
        elif self._next is not None and sample.cycle > self._next:
            out.extend(self._flush_list())
            out.append(self.gap(self._next, sample.cycle - self._next, "no_tpdo"))
        self._buf.append(sample)
        self._next = sample.cycle + 1
        self.samples += 1
        if len(self._buf) >= self.batch_size:
            out.extend(self._flush_list())
        return out

    def gap(self, first: int, count: int, reason: str) -> TelemetryGap:
        """A gap record of this drive (seq stamped at publication)."""
        self.missing += count
        return TelemetryGap(self.drive, self.epoch, 0, first, count, reason, self.dt,
                            self._base, self._boot)

    def _flush_list(self) -> list[Record]:
        b = self.flush()
        return [] if b is None else [b]

    def flush(self) -> TelemetryBatch | None:
        """The pending samples as a batch (None when there are none)."""
        if not self._buf:
            return None
        buf, self._buf = self._buf, []
        first = buf[0]
        return TelemetryBatch(
            drive=self.drive, epoch=self.epoch, seq=0, cycle=first.cycle, count=len(buf),
            t0=first.cycle * self.dt, dt=self.dt,
            position=tuple(s.position for s in buf),
            following_error=tuple(s.following_error for s in buf),
            torque=tuple(s.torque for s in buf), statusword=tuple(s.statusword for s in buf),
            time_base=first.time_base, boot=first.boot)

    @property
    def pending(self) -> int:
        return len(self._buf)


class Sequencer:
    """Stamps the per-drive record sequence number at publication."""

    def __init__(self) -> None:
        self._next: dict[str, int] = {}

    def stamp(self, rec: Record) -> Record:
        n = self._next.get(rec.drive, 0)
        self._next[rec.drive] = n + 1
        return dataclasses.replace(rec, seq=n)


def dropped(rec: Record) -> TelemetryGap:
    """The gap record that replaces a record the publisher could not keep."""
    if isinstance(rec, TelemetryGap):
        return rec
    return TelemetryGap(rec.drive, rec.epoch, 0, rec.cycle, rec.count, "queue_full", rec.dt,
                        rec.time_base, rec.boot)


@dataclass
class TelemetryTracker:
    """Subscriber side: one drive's telemetry records, checked for time.

    Within an epoch every record must start at the cycle where the previous one ended
    (same ``boot`` and ``time_base``) and carry the next ``seq``. Counts:

    ``received`` samples; ``missing`` cycles named by gap records (and ``by_reason``);
    ``lost`` cycles absent without a gap record (records lost in transit);
    ``lost_records`` sequence numbers skipped; ``epochs`` the epoch ids seen in order
    (a service restart adds one); ``restarts`` boot-ups or time-base changes seen.
    """

    received: int = 0
    missing: int = 0
    lost: int = 0
    lost_records: int = 0
    out_of_order: int = 0
    batches: int = 0
    gaps: int = 0
    restarts: int = 0
    epochs: list[str] = field(default_factory=list)
    by_reason: dict[str, int] = field(default_factory=lambda: {r: 0 for r in GAP_REASONS})
    _seq: int | None = None
    _next: int | None = None
    _run: tuple[int, str] | None = None

    def feed(self, rec: Record) -> None:
        if not self.epochs or rec.epoch != self.epochs[-1]:
            self.epochs.append(rec.epoch)
            self._seq = self._next = self._run = None
        if self._seq is not None:
            if rec.seq < self._seq:
                self.out_of_order += 1
                return
            self.lost_records += rec.seq - self._seq
        self._seq = rec.seq + 1
        run = (rec.boot, rec.time_base)
        if self._run is not None and run != self._run:
            self.restarts += 1
            self._next = None
        self._run = run
        if self._next is not None and rec.cycle > self._next:
            self.lost += rec.cycle - self._next
        if isinstance(rec, TelemetryGap):
            self.gaps += 1
            self.missing += rec.count
            self.by_reason[rec.reason] = self.by_reason.get(rec.reason, 0) + rec.count
        else:
            self.batches += 1
            self.received += rec.count
        self._next = rec.end

    @property
    def epoch_changes(self) -> int:
        return max(0, len(self.epochs) - 1)

    def to_dict(self) -> dict[str, object]:
        return {"received": self.received, "missing": self.missing,
                "missing_by_reason": dict(self.by_reason), "lost_in_transit": self.lost,
                "lost_records": self.lost_records, "out_of_order": self.out_of_order,
                "batches": self.batches, "gap_records": self.gaps,
                "drive_restarts": self.restarts, "epochs": list(self.epochs),
                "epoch_changes": self.epoch_changes}
