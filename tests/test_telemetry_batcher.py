"""Telemetry that states its time (pure): batches of consecutive cycles, a gap record for
every missing cycle, sequence numbers at publication, the consumer's check."""
import pytest
from hypothesis import given, settings, strategies as st

from protocol.errors import ConfigError
from protocol.schemas import TelemetryBatch, TelemetryGap
from tuner.service.telemetry import (Sample, Sequencer, TelemetryBatcher, TelemetryTracker,
                                     dropped)


def sample(c, boot=0, base="drive"):
    return Sample(c * 1e-3, float(c), 0.0, 0.1, 0x1237, cycle=c, boot=boot, time_base=base)


def run(batcher, cycles, boot=0):
    seq = Sequencer()
    out = [seq.stamp(r) for c in cycles for r in batcher.add(sample(c, boot))]
    tail = batcher.flush()
    return out + ([seq.stamp(tail)] if tail else [])


@settings(max_examples=200, deadline=None)
@given(present=st.lists(st.booleans(), min_size=1, max_size=400), size=st.integers(1, 64),
       start=st.integers(0, 2**33))
def test_every_cycle_is_stated_exactly_once(present, size, start):
    """Whatever cycles are missing, the records cover [first, last] exactly: samples
    where there were samples, a gap record where there were none."""
    cycles = [start + i for i, p in enumerate(present) if p]
    if not cycles:
        return
    b = TelemetryBatcher("can0-5", size, epoch="e1")
    out = run(b, cycles)
    assert [r.seq for r in out] == list(range(len(out)))
    covered = []
    for r in out:
        covered += [(c, isinstance(r, TelemetryBatch)) for c in range(r.cycle, r.end)]
    assert covered == [(c, c in set(cycles)) for c in range(cycles[0], cycles[-1] + 1)]
    for r in out:
        if isinstance(r, TelemetryBatch):
            assert r.position == tuple(float(c) for c in range(r.cycle, r.end))
            assert r.t0 == r.cycle * 1e-3 and r.count == len(r) <= size
    t = TelemetryTracker()
    for r in out:
        t.feed(r)
    assert t.received == len(cycles) and t.missing == cycles[-1] - cycles[0] + 1 - len(cycles)
    assert t.lost == 0 and t.lost_records == 0 and t.epoch_changes == 0
    assert b.missing == t.missing and t.by_reason["no_tpdo"] == t.missing


def test_a_lost_record_in_transit_is_counted_as_such():
    b = TelemetryBatcher("can0-5", 10, epoch="e1")
    out = run(b, range(100))
    t = TelemetryTracker()
    for r in out[:3] + out[5:]:
        t.feed(r)
    t.feed(out[4])                               # late duplicate of a lost one
    assert t.lost_records == 2 and t.lost == 20 and t.out_of_order == 1 and t.missing == 0


def test_a_dropped_batch_becomes_a_gap_record_in_its_place():
    b = TelemetryBatcher("can0-5", 10, epoch="e1")
    out = [r for c in range(30) for r in b.add(sample(c))]
    kept = [out[0], dropped(out[1]), out[2]]
    seq = Sequencer()
    t = TelemetryTracker()
    for r in kept:
        t.feed(seq.stamp(r))
    assert t.received == 20 and t.missing == 10 and t.by_reason["queue_full"] == 10
    assert t.lost == 0


def test_epochs_and_boot_ups_restart_the_count_without_a_false_gap():
    t = TelemetryTracker()
    for epoch in ("e1", "e2"):
        b = TelemetryBatcher("can0-5", 10, epoch=epoch)
        for r in run(b, range(50)):                # seq and cycles restart at 0
            t.feed(r)
    b = TelemetryBatcher("can0-5", 10, epoch="e3")
    seq = Sequencer()
    for r in [r for c in range(40, 60) for r in b.add(sample(c))] + \
            [r for c in range(0, 20) for r in b.add(sample(c, boot=1))]:
        t.feed(seq.stamp(r))
    assert t.epochs == ["e1", "e2", "e3"] and t.epoch_changes == 2
    assert t.received == 50 + 50 + 20 + 20 and t.lost == 0 and t.missing == 0
    assert t.restarts == 1 and t.out_of_order == 0


def test_gap_record_validates():
    with pytest.raises(Exception, match="reason"):
        TelemetryGap("can0-5", "e", 0, 5, 1, "bored", 1e-3)
    with pytest.raises(Exception, match="count"):
        TelemetryGap("can0-5", "e", 0, 5, 0, "no_tpdo", 1e-3)


@pytest.mark.parametrize("size", [0, -1, 10_001, 2.5])
def test_bad_batch_size(size):
    with pytest.raises(ConfigError, match="batch_size"):
        TelemetryBatcher("can0-5", size)
