"""Telemetry through the service: complete and in order at 1 kHz for 60 s of drive time,
and exact about what is missing.

Lockstep: the service's SYNC producer runs 60 000 cycles of an emulated lens drive (on
an in-process ``virtual`` channel, as fast as the drive answers); a separate Zenoh
client session checks every batch: sequence numbers without gaps, cycles contiguous,
drive time exactly k x 1 ms, values as the drive's TPDOs carried them. Then frames are
killed on purpose and the gap records must name exactly the cycles they belonged to.
"""
import json
import random
import threading

import can
import pytest

from drive_emulator.testing import wait_until
from protocol.schemas import TelemetryBatch, TelemetryGap
from tuner.service.service import decode_telemetry
from tuner.service.telemetry import TelemetryTracker

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]

N_CYCLES = 60_000


def collect(session, key_expr):
    gap, batches, lock = TelemetryTracker(), [], threading.Lock()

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
    assert wait_until(lambda: gap.received >= N_CYCLES, timeout=150, step=0.2), \
        f"only {gap.received} samples after {svc.loop.sync_sent} SYNC"
    assert svc.loop.late_cycles == 0
    assert gap.lost_records == 0 and gap.lost == 0 and gap.out_of_order == 0
    assert gap.missing == 0 and gap.received == N_CYCLES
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
    assert d["schema"] == "servotwin.telemetry/2" and d["drive"] == "virtual-7"
    b = TelemetryBatch.from_dict(d)
    assert b.seq == 0 and len(d["position"]) == 100 == b.count and b.t0 == b.cycle * b.dt
    # torque demand 0x6074 rides in TPDO3 (per mille of the rated torque 0x6076)
    torque = TelemetryBatch.from_dict(d).torque
    assert len(torque) == 100 and all(x == x for x in torque)     # numbers, not NaN


def test_full_queue_turns_the_oldest_batch_into_a_gap_record():
    from tuner.service.service import _RecordQueue
    from tuner.service.telemetry import Sample, Sequencer, TelemetryBatcher

    q = _RecordQueue(2)
    b = TelemetryBatcher("udp-5", 1, epoch="e0")
    for i in range(5):
        for rec in b.add(Sample(i * 1e-3, float(i), 0.0, 0.0, 0, cycle=i)):
            q.put(rec)
    assert q.dropped_batches == 3 and q.dropped_samples == 3
    seq, t = Sequencer(), TelemetryTracker()
    out = [q.get() for _ in range(5)]
    for rec in out:
        t.feed(seq.stamp(rec))
    assert [type(r).__name__ for r in out] == ["TelemetryGap"] * 3 + ["TelemetryBatch"] * 2
    assert t.received == 2 and t.missing == 3 and t.by_reason["queue_full"] == 3
    assert t.lost == 0 and t.lost_records == 0


class KillTpdos(can.BusABC):
    """The drives' bus, with some TPDOs of one node killed as the drive sends them. Each
    kill is noted with the drive's own cycle counter (0x2400:1) at that moment, read in
    the drive's thread (the runner sends a cycle's TPDOs right after running it): the
    cycle the frame belonged to, known without looking at any frame the service gets."""

    def __init__(self, inner, node, rate, seed):
        self.inner, self.node, self.rate = inner, node, rate
        self.rng = random.Random(seed)
        self.drive = None               # the DriveNode, set before the runner starts
        self.killed = []                # drive cycle of each killed frame
        super().__init__(channel="kill")

    def send(self, msg, timeout=None):
        cid = msg.arbitration_id
        if cid in (0x180 + self.node, 0x280 + self.node, 0x380 + self.node) and \
                self.rng.random() < self.rate:
            self.killed.append(self.drive.statistic(1))
            return
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


@pytest.mark.timeout(120)
def test_killed_frames_are_reported_as_gaps_exactly(servotwin_router, servotwin_zenoh):
    """TPDOs of drive 5 are killed at random (4 %) on their way out of the drive; every
    cycle that lost one must come out as a gap record, every other cycle as a sample:
    nothing more, nothing less. The service closes each cycle by the drive's own counter
    (TPDO4), whatever the SYNC timing: a short lockstep timeout lets the frames of a
    late cycle cross the next SYNC without harm (with cycles closed by SYNC, a killed
    cycle came out one off: 156 of 157)."""
    from drive_emulator.cli import build_node
    from drive_emulator.node.runner import NodeRunner, open_bus
    from drive_emulator.testing import free_port, node_spec
    from protocol.bus import BusConfig
    from tuner.service import ServiceConfig, SyncSettings, TunerService

    n = 3000
    bus_config = BusConfig("virtual", f"kill-{free_port()}")
    drive = build_node(node_spec("5:lens"), 1e-3, False)
    bus = KillTpdos(open_bus(bus_config), 5, 0.04, 7)
    bus.drive = drive
    runner = NodeRunner(bus, [drive]).start_thread()
    client = servotwin_zenoh()
    sub, tracker, records = collect(client, "servo/@v1/virtual-5/telemetry")
    cfg = ServiceConfig(bus=bus_config,
                        sync=SyncSettings("lockstep", speed=None, max_cycles=n,
                                          lockstep_timeout=0.02),
                        zenoh=servotwin_router.client_settings(), batch_size=50,
                        max_batch_age=30.0)
    try:
        with TunerService(cfg) as svc:
            assert wait_until(lambda: svc.loop.sync_sent >= n, 90, 0.1)
            assert wait_until(lambda: records and records[-1][1].end >= n, 30, 0.1)
            stats = svc.statistics()
            late = svc.loop.late_cycles
    finally:
        sub.undeclare()
        runner.stop()
        bus.shutdown()
    assert runner.error is None
    recs = [r for _, r in records]
    assert {r.time_base for r in recs} == {"drive"}      # every cycle on the drive's count
    killed = set(bus.killed)
    gaps = {c for r in recs if isinstance(r, TelemetryGap) for c in range(r.cycle, r.end)}
    have = {c for r in recs if isinstance(r, TelemetryBatch) for c in range(r.cycle, r.end)}
    first, last = recs[0].cycle, recs[-1].end - 1
    killed_inside = {c for c in killed if first <= c <= last}
    assert len(killed_inside) > 50                       # the test did kill frames
    assert gaps == killed_inside
    assert have | gaps == set(range(first, last + 1)) and not have & gaps
    assert {r.reason for r in recs if isinstance(r, TelemetryGap)} == {"no_tpdo"}
    assert tracker.missing == len(gaps) and tracker.lost == 0 and tracker.lost_records == 0
    drive_stats = stats["drives"]["virtual-5"]
    assert drive_stats["missed_by_reason"]["no_tpdo"] == len(gaps)
    assert drive_stats["published"] == len(have) == tracker.received
    print(f"\ngap-record test: {n} cycles, {len(bus.killed)} TPDOs killed in "
          f"{len(killed_inside)} cycles, {len(gaps)} cycles reported missing in "
          f"{tracker.gaps} gap records, {tracker.received} samples received, "
          f"{late} late cycles")


def test_a_partial_batch_goes_out_when_sync_stops(servotwin_virtual_drives,
                                                  servotwin_service, servotwin_zenoh):
    drives = servotwin_virtual_drives("5:lens")
    client = servotwin_zenoh()
    sub, gap, batches = collect(client, "servo/@v1/virtual-5/telemetry")
    servotwin_service(drives.bus_config, max_cycles=120, batch_size=50,
                      max_batch_age=0.5)
    # without the age rule the last 20 samples would wait for a SYNC that never comes
    assert wait_until(lambda: gap.received == 120, 10)
    sizes = [len(b) for _, b in batches]
    assert gap.lost == 0 and gap.out_of_order == 0 and sum(sizes) == 120
    assert sizes[-1] < 50 and all(n <= 50 for n in sizes)   # (a load stall may split one)
