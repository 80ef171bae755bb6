import pytest
from hypothesis import given, strategies as st

from protocol.errors import ConfigError
from tuner.service.telemetry import GapDetector, Sample, TelemetryBatcher


def samples(n):
    return [Sample(i * 1e-3, float(i), 0.0, 0.1, 0x1237) for i in range(n)]


@given(n=st.integers(0, 300), size=st.integers(1, 64))
def test_batches_are_complete_and_numbered(n, size):
    b = TelemetryBatcher("can0-5", size)
    out = [x for s in samples(n) if (x := b.add(s)) is not None]
    tail = b.flush()
    out += [tail] if tail else []
    assert [x.seq for x in out] == list(range(len(out)))
    assert sum(len(x) for x in out) == n
    pos = [p for x in out for p in x.position]
    assert pos == [float(i) for i in range(n)]
    g = GapDetector()
    for x in out:
        g.feed(x)
    assert g.lost_batches == 0 and g.received_samples == n


def test_gap_detector_counts_losses():
    b = TelemetryBatcher("can0-5", 10)
    out = [x for s in samples(100) if (x := b.add(s)) is not None]
    g = GapDetector()
    for x in out[:3] + out[5:]:
        g.feed(x)
    g.feed(out[4])  # late duplicate of a lost one
    assert g.lost_batches == 2 and g.lost_samples == 20 and g.out_of_order == 1


@pytest.mark.parametrize("size", [0, -1, 10_001, 2.5])
def test_bad_batch_size(size):
    with pytest.raises(ConfigError, match="batch_size"):
        TelemetryBatcher("can0-5", size)
