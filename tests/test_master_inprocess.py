"""Commissioning on the ``virtual`` bus, drives in-process (drive_emulator.node in a
thread): LPP/PZC and PID/PZC accepted with the predicted improvement, identification
under measurement noise, rollback, refused sets, 5 % frame loss, reboot detection,
re-commissioning of a tuned drive, and the master's building blocks."""
from __future__ import annotations

import binascii
import itertools
import json

import can
import pytest

from drive_emulator.cli import NodeSpec, build_node
from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner
from drive_emulator.node.store import MemoryStore
from drive_emulator.sim.drive import DriveConfig
from protocol import paramset
from protocol.bus import BusConfig
from protocol.catalog import get_model
from protocol.errors import ConfigError, ProtocolError, SdoAbortError, ServotwinTimeoutError
from protocol.schemas import VerifyThresholds
from tuner.master.bus import LossyBus, close_network, open_network
from tuner.master.client import (DriveClient, DriveRebootedError,
                                 decode_state)
from tuner.commissioning.design import design_lpp_pzc, design_pid_pzc, onemass_reduction
from tuner.commissioning.move import MoveSpec
from tuner.commissioning.options import CommissionOptions
from tuner.master.commission import commission
from tuner.master.scan import scan

pytestmark = pytest.mark.bus

_chan = itertools.count()
LENS_BEFORE = design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params
ARM_BEFORE = design_pid_pzc(get_model("arm"), -200.0, pzc=False).params


class Bench:
    """Drives on a fresh virtual channel + a tuner network (optionally lossy)."""

    def __init__(self, nodes: list[DriveNode], loss: float = 0.0, seed: int = 0) -> None:
        self.channel = f"master-test-{next(_chan)}"
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.runner = NodeRunner(self.bus, nodes).start_thread()
        wrap = (lambda b: LossyBus(b, loss, seed)) if loss else None
        self.net = open_network(BusConfig("virtual", self.channel), wrap)
        self.nodes = {n.node_id: n for n in nodes}

    def close(self) -> None:
        close_network(self.net)
        self.runner.stop()
        self.bus.shutdown()


def lens_node(nid: int = 5, store=None, cycle: float = 1e-2, **drive_kw) -> DriveNode:
    if drive_kw:
        cfg = DriveConfig(plant="lens", structure="lpp", params=LENS_BEFORE,
                          cycle_ratio=int(round(cycle / 1e-4)), **drive_kw)
        return DriveNode(NodeConfig(nid, increments_per_unit=100.0),
                         servo_drive_factory(cfg), store or MemoryStore())
    node = build_node(NodeSpec(nid, "lens", params=LENS_BEFORE), cycle, False)
    if store is not None:
        node.store = store
    return node


def arm_node(nid: int = 6, cycle: float = 1e-2, **drive_kw) -> DriveNode:
    if drive_kw:
        cfg = DriveConfig(plant="arm", structure="pid", params=ARM_BEFORE,
                          cycle_ratio=int(round(cycle / 5e-4)), **drive_kw)
        return DriveNode(NodeConfig(nid, increments_per_unit=1e5),
                         servo_drive_factory(cfg), MemoryStore())
    return build_node(NodeSpec(nid, "arm", structure="pid", params=ARM_BEFORE), cycle, False)


@pytest.fixture
def bench_factory():
    made = []

    def make(*a, **kw):
        b = Bench(*a, **kw)
        made.append(b)
        return b
    yield make
    for b in made:
        b.close()


# ------------------------------------------------------------------ workflow
def test_lens_declared_lpp_pzc_accepted_and_stored(bench_factory):
    b = bench_factory([lens_node()])
    res = commission(b.net, 5, CommissionOptions(model="declared"))
    assert res.status == "accepted", res.reason
    assert res.stored
    # the factory set overshoots about 8 % (Fig. 9 without FF); LPP + PZC well below 0.5 %
    assert 7.0 < res.before.metrics.overshoot_pct < 9.5
    assert res.after.metrics.overshoot_pct < 0.5
    assert res.predicted_after.overshoot_pct < 0.5
    assert res.after.prediction_error < 1e-3
    # tau chosen automatically by the margin constraints: near the paper's 6 ms (the
    # former radius-0.9 rule took 2.25 ms, GM 7.2 dB, PM 27 deg)
    info = res.design.info
    assert info["rule"] == "margins" and info["violations"] == []
    assert 4e-3 < info["tau"] < 7e-3
    m = info["margins"]
    assert m["gain_margin_db"] >= 10 and m["phase_margin_deg"] >= 40 and m["ms"] <= 1.7
    # the active set is the committed one (id and CRC read back) and it was stored
    vals = res.design.values(res.loop.param_names)
    assert res.active.crc32 == paramset.crc32(vals) == res.committed.crc32
    stored = b.nodes[5].store.load()
    assert stored["controller"]["values"] == list(vals)
    d = res.to_dict()
    assert d["status"] == "accepted" and d["active"]["set_id"] == res.committed.set_id


def test_arm_declared_pid_pzc_vibration_ratio(bench_factory):
    b = bench_factory([arm_node()])
    # the paper's pole (Fig. 21) as an override: the automatic pole that meets the
    # default margins on the arm is slower (about -104 rad/s) and cancels less; the
    # paper's set has GM 5.8 dB, so its measured margins would reject it
    res = commission(b.net, 6, CommissionOptions(
        model="declared", pole=-200.0, loop_margins=False,
        verify=VerifyThresholds(max_overshoot_pct=10.0, min_vibration_ratio=5.0)))
    assert res.status == "accepted", res.reason
    ratio = res.before.metrics.residual_vibration / res.after.metrics.residual_vibration
    assert ratio >= 5.0
    pred = res.predicted_before.residual_vibration / res.predicted_after.residual_vibration
    assert pred > 10.0                      # what the design predicts ...
    assert ratio > 0.8 * pred               # ... is what the drive does
    assert any(c.name == "vibration_ratio" and c.passed for c in res.checks)
    Gp, T0 = res.design.info["Gp"], res.design.info["T0"]
    assert Gp == pytest.approx(71.07, rel=1e-3) and T0 == pytest.approx(0.2067, rel=1e-3)


def test_lens_identify_finds_60hz_under_noise(bench_factory):
    node = lens_node(noise_std=0.005, encoder_resolution=0.01, seed=5)
    b = bench_factory([node])
    # 10 um in about 1 ms: the noise (0.005 um, 0.01 um encoder) stays far below 1 %
    move = MoveSpec(10.0, 2.1e4, 4.2e7, duration=0.03)
    res = commission(b.net, 5, CommissionOptions(model="identify", store=False, move=move))
    assert res.status == "accepted", res.reason
    f = res.fit.resonances[0].f_hz
    assert abs(f - 60.0) / 60.0 < 0.02
    assert res.after.metrics.overshoot_pct < 0.5
    assert not res.stored


def test_arm_identify_finds_both_modes_under_noise(bench_factory):
    from protocol.catalog import ARM_VARIANTS

    node = arm_node(encoder_counts_per_rev=2**16, noise_std=2e-5, seed=3)
    b = bench_factory([node])
    res = commission(b.net, 6, CommissionOptions(model="identify", store=False,
                                                 pole=-200.0,       # the paper's pole
                                                 loop_margins=False))
    assert res.status == "accepted", res.reason
    p = ARM_VARIANTS["default"]
    assert abs(res.fit.resonances[0].f_hz - p.resonance_hz) / p.resonance_hz < 0.03
    assert abs(res.fit.antiresonances[0].f_hz - p.antiresonance_hz) / \
        p.antiresonance_hz < 0.03
    ratio = res.before.metrics.residual_vibration / res.after.metrics.residual_vibration
    assert ratio > 3.0


def test_verification_failure_rolls_back(bench_factory):
    b = bench_factory([lens_node()])
    cl = DriveClient(b.net, 5)
    old = cl.active_set()
    res = commission(b.net, 5, CommissionOptions(
        verify=VerifyThresholds(max_settling_s=1e-4)))
    assert res.status == "rejected"
    assert "verification failed" in res.reason and "settling" in res.reason
    assert "previous set restored" in res.reason
    assert res.active.crc32 == old.crc32 and res.active.values == old.values
    assert not res.stored and b.nodes[5].store.load() is None


def test_forced_unstable_set_is_refused_and_old_set_stays(bench_factory):
    b = bench_factory([lens_node()])
    old = DriveClient(b.net, 5).active_set()
    bad = dict(LENS_BEFORE, Kpz=LENS_BEFORE["Kpz"] * 400.0)
    res = commission(b.net, 5, CommissionOptions(params=bad))
    assert res.status == "rejected"
    assert "0x08000020" in res.reason
    assert res.active.crc32 == old.crc32


def test_recommission_tuned_drive_without_restart(bench_factory):
    b = bench_factory([lens_node()])
    r1 = commission(b.net, 5, CommissionOptions())
    r2 = commission(b.net, 5, CommissionOptions(tau=0.006))
    assert r1.accepted and r2.accepted, (r1.reason, r2.reason)
    assert r2.previous.crc32 == r1.active.crc32
    assert r2.active.set_id == r1.active.set_id + 1
    assert r2.before.metrics.overshoot_pct < 0.5       # already tuned


def test_reboot_mid_commissioning_stops_and_stored_set_returns(bench_factory):
    b = bench_factory([lens_node()])
    first = commission(b.net, 5, CommissionOptions())
    assert first.accepted
    node = b.nodes[5]

    def progress(step: str, msg: str) -> None:
        if step == "verify" and msg == "start":
            b.net.send_message(0x000, bytes([0x81, 5]))   # NMT reset node

    res = commission(b.net, 5, CommissionOptions(tau=0.006), progress)
    assert res.status == "failed"
    assert "rebooted" in res.reason
    assert res.active.crc32 == first.active.crc32        # back with its stored set
    assert node.values[(0x2103, 2)] == first.active.crc32


@pytest.mark.parametrize("seed", [1, 2])
def test_five_percent_frame_loss_still_verifies(bench_factory, seed):
    """5 % of the tuner's frames (sent and received) dropped: SDO retries, the clock's
    counter checks and the loss-tolerant block upload still end with the verified set
    active."""
    b = bench_factory([lens_node()], loss=0.05, seed=seed)
    node = b.nodes[5]
    res = commission(b.net, 5, CommissionOptions(sdo_timeout=0.05, sync_timeout=0.05,
                                                 retries=8))
    assert res.status == "accepted", res.reason
    vals = res.design.values(res.loop.param_names)
    assert node.values[(0x2103, 2)] == paramset.crc32(vals)
    assert res.after.metrics.overshoot_pct < 0.5
    # lost SYNCs and lost cycle reports were resolved by reading the drive's counter
    # the losses were handled: SDO transfers retried, lost SYNCs / cycle reports resolved
    # by the drive's counter (which of them a run meets depends on the host's timing)
    st = res.stats
    assert st["sdo_transfer_retries"] + st["lost_syncs"] + st["lost_reports"] > 0, st
    assert st["counter_checks"] >= st["lost_syncs"] + st["lost_reports"]
    lossy = b.net.bus
    assert lossy.dropped_sent + lossy.dropped_received > 50


def test_link_outage_after_commit_rolls_back(bench_factory):
    """The bus goes silent for 0.8 s right after the new set is committed: the
    verification fails with a clear error and the previous set is committed back
    (never a mixed set: the active CRC is the old one)."""
    import threading

    b = bench_factory([lens_node()], loss=0.01, seed=3)
    node = b.nodes[5]
    old_crc = node.values[(0x2103, 2)]
    lossy = b.net.bus

    def progress(step: str, msg: str) -> None:
        if step == "verify" and msg == "start":
            lossy.drop_rate = 1.0
            threading.Timer(0.8, lambda: setattr(lossy, "drop_rate", 0.0)).start()

    res = commission(b.net, 5, CommissionOptions(sdo_timeout=0.05, sync_timeout=0.05,
                                                 retries=3), progress)
    assert res.status == "failed"
    assert "previous set restored" in res.reason, res.reason
    assert node.values[(0x2103, 2)] == old_crc
    assert node.store.load() is None


def test_commission_bad_options():
    with pytest.raises(ConfigError, match="radius"):
        CommissionOptions(radius=1.5)
    with pytest.raises(ConfigError, match="model"):
        CommissionOptions(model="guess")
    with pytest.raises(ConfigError, match="method"):
        CommissionOptions(method="magic")


def test_method_for_another_structure_is_refused_before_writing(bench_factory):
    """pfc-sac designs a "sac" set: a lens drive running "lpp" is refused at discovery,
    with the active set untouched."""
    b = bench_factory([lens_node()])
    before = DriveClient(b.net, 5).active_set()
    res = commission(b.net, 5, CommissionOptions(method="pfc-sac", model="declared"))
    assert res.status == "failed" and "pfc-sac" in res.reason and "lpp" in res.reason
    assert res.committed is None and res.active.crc32 == before.crc32


# ------------------------------------------------------------------ building blocks
def test_client_typed_access_scan_and_aborts(bench_factory):
    b = bench_factory([lens_node(5), arm_node(6)])
    found = scan(b.net, listen_s=0.2)
    assert [e.node_id for e in found] == [5, 6]
    assert [e.plant for e in found] == ["lens", "arm"]
    assert all(e.servo_drive for e in found)
    cl = DriveClient(b.net, 5)
    ident = cl.identity()
    assert ident.serial == 5 and ident.device_type == 0x00020192
    loop = cl.loop_config()
    assert loop.param_names == ("Kpz", "az", "bz", "cz", "dz", "ez")
    assert cl.declared_model().name == "lens"
    with pytest.raises(SdoAbortError, match="0x06010002"):
        cl.write(0x1000, 0, 1)                               # read-only
    with pytest.raises(SdoAbortError, match="0x06090030"):   # NaN staged -> commit refused
        cl.apply_set(9, [float("nan")] + list(cl.active_set().values[1:]))
    assert cl.active_set().set_id == 0
    with pytest.raises(ServotwinTimeoutError):
        DriveClient(b.net, 42, sdo_timeout=0.02, retries=1).identity()


def test_staged_write_failure_never_activates(bench_factory):
    b = bench_factory([lens_node()])
    cl = DriveClient(b.net, 5)
    old = cl.active_set()
    with pytest.raises(SdoAbortError, match="0x0607"):
        cl.write_raw(0x2106, 0, paramset.pack(old.values[:3]))   # wrong length
    assert cl.active_set() == old
    assert paramset.unpack(cl.read_raw(0x2106, 0)) == old.values


def test_decode_state_and_onemass_reduction():
    assert decode_state(0x0237).name == "OPERATION_ENABLED"
    assert decode_state(0x0250).name == "SWITCH_ON_DISABLED"
    with pytest.raises(ProtocolError):
        decode_state(0x0001 | 0x0004 | 0x0040 | 0x0020)
    Gp, T0 = onemass_reduction(get_model("arm-onemass"))
    assert (Gp, T0) == pytest.approx((71.07, 0.2067))


def test_lossy_bus_drops_the_given_fraction():
    inner = can.Bus(interface="virtual", channel="lossy-frac")
    peer = can.Bus(interface="virtual", channel="lossy-frac")
    lossy = LossyBus(inner, 0.2, seed=3, drop_recv=False)
    for i in range(2000):
        lossy.send(can.Message(arbitration_id=0x100, data=bytes([i & 0xFF])))
    got = 0
    while peer.recv(0.0) is not None:
        got += 1
    lossy.shutdown()
    peer.shutdown()
    assert got == 2000 - lossy.dropped_sent
    assert 0.16 < lossy.dropped_sent / 2000 < 0.24
    with pytest.raises(ConfigError):
        LossyBus(can.Bus(interface="virtual", channel="x"), 0.9)


def test_commission_cli_human_and_errors(bench_factory, capsys, tmp_path):
    from tuner.cli import main

    b = bench_factory([lens_node()])
    bus = ["--interface", "virtual", "--channel", b.channel]
    assert main(["scan", "--listen", "0.2"] + bus) == 0
    out = capsys.readouterr().out
    assert "1 node(s)" in out and "plant lens" in out and "structure lpp" in out
    assert main(["commission", "--node", "5", "--no-store"] + bus) == 0
    out = capsys.readouterr().out
    assert "ACCEPTED" in out and "after :" in out and "tau =" in out
    assert main(["commission", "--node", "5", "--max-settling", "0.00001"] + bus) == 1
    assert "REJECTED" in capsys.readouterr().out
    assert main(["commission", "--node", "5", "--model", str(tmp_path / "no.json")]
                + bus) == 2
    assert "not 'declared', 'identify'" in capsys.readouterr().err
    model_file = tmp_path / "lens.json"
    model_file.write_text(get_model("lens", f0=61.0).to_json())
    assert main(["commission", "--node", "5", "--json", "--model", str(model_file),
                 "--no-baseline"] + bus) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["model_source"] == "file" and d["status"] == "accepted"
    assert d["before"] is None


def test_options_from_tune_request():
    from protocol.schemas import TuneRequest
    from tuner.commissioning.options import options_from_request

    req = TuneRequest.from_dict({"schema": "servotwin.tune-request/1", "method": "pid-pzc",
                                 "model": "identify", "radius": 0.8,
                                 "verify": {"max_overshoot_pct": 5.0}, "store": False})
    o = options_from_request(req)
    assert (o.method, o.model, o.radius, o.store) == ("pid-pzc", "identify", 0.8, False)
    assert o.verify.max_overshoot_pct == 5.0


def test_realtime_drive_is_commissioned_without_sync():
    """A real-time drive (its own pacer, 0x2010:6 = 1): the producer waits for the
    cycle counter instead of sending SYNCs."""
    node = build_node(NodeSpec(5, "lens", params=LENS_BEFORE), 1e-2, True)
    ch = f"master-rt-{next(_chan)}"
    bus = can.Bus(interface="virtual", channel=ch)
    runner = NodeRunner(bus, [node], realtime=True).start_thread()
    net = open_network(BusConfig("virtual", ch))
    try:
        res = commission(net, 5, CommissionOptions(store=False))
    finally:
        close_network(net)
        runner.stop()
        bus.shutdown()
    assert res.status == "accepted", res.reason
    assert res.loop.realtime
    assert res.after.metrics.overshoot_pct < 0.5 and res.after.prediction_error < 1e-6
    assert node.statistic(4) == 0                       # no SYNC was needed


def test_heartbeat_loss_is_noticed(bench_factory):
    import time

    b = bench_factory([lens_node()])
    b.nodes[5].values[(0x1017, 0)] = 50                 # 50 ms heartbeat
    cl = DriveClient(b.net, 5, heartbeat_timeout=0.3)
    cl.watch()
    cl.check_alive()
    b.runner.stop()                                      # the drive goes silent
    deadline = time.monotonic() + 5.0
    with pytest.raises(DriveRebootedError, match="no heartbeat"):
        while time.monotonic() < deadline:
            cl.check_alive("a test")
            time.sleep(0.05)


def test_report_files(bench_factory, tmp_path):
    from tuner.report.commission_report import write_report

    b = bench_factory([arm_node()])
    res = commission(b.net, 6, CommissionOptions(store=False))
    files = write_report(tmp_path, [res])
    names = {p.name for p in files}
    assert {"node6_poles.png", "node6_response.png", "summary.md",
            "commission.json"} <= names
    md = (tmp_path / "summary.md").read_text()
    assert "| 6 | pid-pzc | declared | accepted | after |" in md
    assert json.loads((tmp_path / "commission.json").read_text())[0]["status"] == "accepted"


class SpoilFirstRecorderUpload(can.BusABC):
    """The tuner's bus, spoiling the first block upload of the recorder (0x2201) of
    ``node`` in the one way the block upload's own checks cannot see: one data byte of
    the first segment flipped and the end frame's CRC-16 made to match the spoiled data
    (a 1 in 65 536 corruption). Only the capture's CRC-32 can tell."""

    def __init__(self, inner, node=5):
        self.inner, self.node = inner, node
        self.phase = "idle"            # idle, init, blocks, last, end, done
        self.flip = False
        self.data = bytearray()        # the segments' data as the client gets it
        super().__init__(channel="spoil")

    def send(self, msg, timeout=None):
        d = bytes(msg.data)
        if msg.arbitration_id == 0x600 + self.node and d:
            if self.phase == "idle" and d[0] & 0xE0 == 0xA0 and d[0] & 0x03 == 0 \
                    and d[1:3] == (0x2201).to_bytes(2, "little"):
                self.phase = "init"                         # block upload initiate
            elif self.phase == "init" and d[0] == 0xA3:
                self.phase, self.flip = "blocks", True      # start upload
            elif self.phase == "last" and d[0] == 0xA2:
                self.phase = "end"                          # the last block's ack
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        msg = self.inner.recv(timeout)
        if msg is None or msg.arbitration_id != 0x580 + self.node:
            return msg, False
        data = bytearray(msg.data)
        if self.phase == "blocks":
            if self.flip:
                data[1] ^= 0x5A
                self.flip = False
            self.data += data[1:8]
            if data[0] & 0x80:
                self.phase = "last"
        elif self.phase == "end" and data[0] & 0xE3 == 0xC1:
            n = (data[0] >> 2) & 0x7
            body = bytes(self.data[:len(self.data) - n])
            data[1:3] = binascii.crc_hqx(body, 0).to_bytes(2, "little")
            self.phase = "done"
        msg.data = data
        return msg, False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_recorder_capture_with_a_bad_crc_is_read_again(bench_factory):
    """A capture whose CRC-32 fails is read again (bounded), and the job goes on; with no
    rereads allowed the same spoiled upload fails the job and says why."""
    for rereads, status in ((2, "accepted"), (0, "failed")):
        b = bench_factory([lens_node()])
        close_network(b.net)
        spoil = {}
        b.net = open_network(BusConfig("virtual", b.channel),
                             lambda bus: spoil.setdefault("bus", SpoilFirstRecorderUpload(bus)))
        # a long SDO timeout: no transfer retry on a loaded machine re-reads it instead
        res = commission(b.net, 5, CommissionOptions(model="identify", store=False,
                                                     sdo_timeout=2.0,
                                                     upload_rereads=rereads))
        assert spoil["bus"].phase == "done"                 # the upload was spoiled
        assert res.status == status, res.reason
        if rereads:
            assert res.stats["upload_rereads"] == 1, res.stats
            assert res.fit.resonances[0].f_hz == pytest.approx(60.0, rel=0.05)
        else:
            assert "CRC-32 mismatch" in res.reason and "after 1 reads" in res.reason
    with pytest.raises(ConfigError, match=r"upload_rereads \(=11\) must be an integer in"):
        CommissionOptions(upload_rereads=11)
