"""Telemetry through the service: complete and in order at 1 kHz for 60 s of drive time.

Lockstep: the service's SYNC producer runs 60 000 cycles of an emulated lens drive (on
an in-process ``virtual`` channel, as fast as the drive answers); a separate Zenoh
client session checks every batch: sequence numbers without gaps, sample numbers
contiguous, drive time exactly k x 1 ms, values as the drive's TPDOs carried them.
"""
import json
import threading

import pytest

from drive_emulator.testing import wait_until
from protocol.schemas import TelemetryBatch
from tuner.service.service import decode_telemetry
from tuner.service.telemetry import GapDetector

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]

N_CYCLES = 60_000


def collect(session, key_expr):
    gap, batches, lock = GapDetector(), [], threading.Lock()

    def on(sample):
        b = decode_telemetry(sample)
        with lock:
            gap.feed(b)
            batches.append((str(sample.encoding), b))

    sub = session.declare_subscriber(key_expr, on)
    return sub, gap, batches


@pytest.mark.timeout(180)
def test_60s_of_1khz_telemetry_complete_and_in_order(servotwin_virtual_drives,
                                                      servotwin_service, servotwin_zenoh):
    drives = servotwin_virtual_drives("5:lens")
    client = servotwin_zenoh()
    sub, gap, batches = collect(client, "servo/@v1/virtual-5/telemetry")
    # a lockstep timeout far above any scheduler stall: every SYNC waits for its TPDO;
    # and a batch age far above it too: a stall on a loaded machine flushes no partial
    # batch (the count of batches below is exact)
    svc = servotwin_service(drives.bus_config, max_cycles=N_CYCLES, batch_size=50,
                            lockstep_timeout=5.0, max_batch_age=30.0)
    assert wait_until(lambda: gap.received_samples >= N_CYCLES, timeout=150, step=0.2), \
        f"only {gap.received_samples} samples after {svc.loop.sync_sent} SYNC"
    assert svc.loop.late_cycles == 0
    assert gap.lost_batches == 0 and gap.lost_samples == 0 and gap.out_of_order == 0
    assert gap.received_samples == N_CYCLES
    assert [b.seq for _, b in batches] == list(range(len(batches)))
    assert len(batches) == N_CYCLES // 50
    t = [b.t0 + i * b.dt for _, b in batches for i in range(len(b))]
    assert t[0] == pytest.approx(1e-3) and t[-1] == pytest.approx(60.0)
    assert all(abs(t[k] - (k + 1) * 1e-3) < 1e-9 for k in range(0, N_CYCLES, 997))
    assert {enc for enc, _ in batches} == {"application/cbor"}
    # what the drive's TPDO1 said at the end (it ran N cycles and is still there)
    node = drives.nodes[0]
    last = batches[-1][1]
    assert last.statusword[-1] == node.values[(0x6041, 0)]
    assert last.position[-1] == node.values[(0x6064, 0)]
    assert node.statistic(1) == N_CYCLES       # the drive ran exactly one cycle per SYNC
    assert svc.dropped_batches == 0
    sub.undeclare()


def test_json_telemetry_has_its_schema_version(servotwin_virtual_drives, servotwin_service,
                                               servotwin_zenoh):
    drives = servotwin_virtual_drives("7:lens")
    client = servotwin_zenoh()
    raw = []
    client.declare_subscriber("servo/@v1/virtual-7/telemetry",
                              lambda s: raw.append((str(s.encoding), s.payload.to_bytes())))
    # full batches only: a stall of a loaded machine must not flush a partial one by age
    servotwin_service(drives.bus_config, max_cycles=500, batch_size=100, encoding="json",
                      max_batch_age=30.0)
    assert wait_until(lambda: len(raw) >= 5, timeout=30)
    enc, body = raw[0]
    assert enc == "application/json"
    d = json.loads(body)
    assert d["schema"] == "servotwin.telemetry/1" and d["drive"] == "virtual-7"
    assert TelemetryBatch.from_dict(d).seq == 0 and len(d["position"]) == 100
    # torque demand 0x6074 rides in TPDO3 (per mille of the rated torque 0x6076)
    torque = TelemetryBatch.from_dict(d).torque
    assert len(torque) == 100 and all(x == x for x in torque)     # numbers, not NaN


def test_full_queue_drops_the_oldest_batch_and_the_gap_shows():
    from tuner.service.service import ServiceConfig, TunerService
    from tuner.service.telemetry import Sample, TelemetryBatcher

    svc = TunerService(ServiceConfig(queue_size=2))       # not entered: no publisher runs
    b = TelemetryBatcher("udp-5", 1)
    for i in range(5):
        svc._enqueue(b.add(Sample(i * 1e-3, float(i), 0.0, 0.0, 0)))
    assert svc.dropped_batches == 3
    left = [svc._q.get_nowait().seq for _ in range(2)]
    assert left == [3, 4]
    g = GapDetector()
    g.feed(TelemetryBatcher("udp-5", 1).add(Sample(0, 0, 0, 0, 0)))
    for seq in left:
        g.feed(TelemetryBatch("udp-5", seq, seq, seq * 1e-3, 1e-3, (0.0,), (0.0,), (0.0,), (0,)))
    assert g.lost_batches == 2


def test_a_partial_batch_goes_out_when_sync_stops(servotwin_virtual_drives,
                                                  servotwin_service, servotwin_zenoh):
    drives = servotwin_virtual_drives("5:lens")
    client = servotwin_zenoh()
    sub, gap, batches = collect(client, "servo/@v1/virtual-5/telemetry")
    servotwin_service(drives.bus_config, max_cycles=120, batch_size=50,
                      max_batch_age=0.5)
    # without the age rule the last 20 samples would wait for a SYNC that never comes
    assert wait_until(lambda: gap.received_samples == 120, 10)
    sizes = [len(b) for _, b in batches]
    assert gap.lost_samples == 0 and gap.out_of_order == 0 and sum(sizes) == 120
    assert sizes[-1] < 50 and all(n <= 50 for n in sizes)   # (a load stall may split one)
