"""The node without a bus: NMT, heartbeat, SYNC counter, PDO transmission types, EMCY,
RPDO timing, manufacturer objects -- time is an explicit argument."""
from __future__ import annotations

import os
import struct
import time

import can
import pytest

from drive_emulator.node.device import DriveNode, Frame
from drive_emulator.node.runner import NodeRunner
from protocol.bus import BusConfig, EchoFilter
from protocol import codecs
from protocol.errors import ConfigError
from protocol.od import EmcyCode, NmtState, SdoAbort, State402
from support import lens_params, make_node, open_bus, unique_channel

N = 5


def sdo(node: DriveNode, cmd: int, index: int, sub: int, payload: bytes = b"",
        now: float = 0.0) -> bytes:
    out = node.handle(Frame(0x600 + N, struct.pack("<BHB", cmd, index, sub)
                            + payload.ljust(4, b"\0")), now)
    resp = [f for f in out if f.can_id == 0x580 + N]
    assert len(resp) == 1
    return resp[0].data


def w8(node, i, s, v, now=0.0):
    return sdo(node, 0x2F, i, s, struct.pack("<B", v), now)


def w16(node, i, s, v, now=0.0):
    return sdo(node, 0x2B, i, s, struct.pack("<H", v), now)


def w32(node, i, s, v, now=0.0):
    return sdo(node, 0x23, i, s, struct.pack("<I", v), now)


def code(resp: bytes) -> int | None:
    return struct.unpack_from("<I", resp, 4)[0] if resp[0] == 0x80 else None


def sync(node, now, counter=None):
    return node.handle(Frame(0x80, b"" if counter is None else bytes([counter])), now)


@pytest.fixture
def node() -> DriveNode:
    n = make_node(N, params=lens_params())
    assert n.power_on(0.0) == [Frame(0x700 + N, b"\x00")]
    return n


def test_heartbeat_and_nmt(node):
    assert node.nmt_state is NmtState.PRE_OPERATIONAL
    assert node.tick(0.5) == []
    assert node.tick(1.0) == [Frame(0x705, b"\x7f")]
    assert node.tick(1.5) == []
    node.handle(Frame(0, bytes([0x01, 0])), 1.6)              # start all nodes
    assert node.tick(2.0) == [Frame(0x705, b"\x05")]
    node.handle(Frame(0, bytes([0x02, N])), 2.1)              # stop: no SDO, no PDO
    assert node.handle(Frame(0x605, b"\x40\x00\x10\x00\0\0\0\0"), 2.2) == []
    assert sync(node, 2.3) == []
    assert node.tick(3.0) == [Frame(0x705, b"\x04")]
    node.handle(Frame(0, bytes([0x01, 9])), 3.1)              # another node: ignored
    assert node.nmt_state is NmtState.STOPPED
    out = node.handle(Frame(0, bytes([0x82, N])), 3.2)        # reset communication
    assert out == [Frame(0x705, b"\x00")] and node.nmt_state is NmtState.PRE_OPERATIONAL
    assert code(w16(node, 0x1017, 0, 0)) is None               # heartbeat off
    assert node.tick(10.0) == []


def test_sync_every_nth_and_start_value(node):
    node.handle(Frame(0, bytes([1, N])), 0.0)
    assert code(w8(node, 0x1019, 0, 10)) is None
    assert code(w8(node, 0x1800, 2, 3)) is None                # TPDO1 every 3rd SYNC
    assert code(w32(node, 0x1800, 1, 0x80000185)) is None      # start value: PDO invalid
    assert code(w8(node, 0x1800, 6, 4)) is None                # from counter value 4
    assert code(w32(node, 0x1800, 1, 0x185)) is None
    sent = []
    for k in range(1, 12):
        out = sync(node, 0.001 * k, counter=k)
        if any(f.can_id == 0x185 for f in out):
            sent.append(k)
    assert sent == [4, 7, 10]
    assert node.statistic(4) == 11 and node.statistic(1) == 11


def test_acyclic_synchronous_sends_on_change_only(node):
    node.handle(Frame(0, bytes([1, N])), 0.0)
    assert code(w8(node, 0x1800, 2, 0)) is None
    assert any(f.can_id == 0x185 for f in sync(node, 0.001))   # first: new
    assert not any(f.can_id == 0x185 for f in sync(node, 0.002))
    w16(node, 0x6040, 0, 0x06)                                 # statusword changes
    assert any(f.can_id == 0x185 for f in sync(node, 0.003))


def test_event_driven_tpdo_inhibit_and_event_timer(node):
    node.handle(Frame(0, bytes([1, N])), 0.0)
    for i, s, v in ((0x1800, 1, 0x80000185),):
        assert code(w32(node, i, s, v)) is None
    assert code(w8(node, 0x1800, 2, 255)) is None
    assert code(w16(node, 0x1800, 3, 1000)) is None            # inhibit 100 ms
    assert code(w32(node, 0x1800, 1, 0x185)) is None
    t = [f for f in node.tick(0.01) if f.can_id == 0x185]
    assert len(t) == 1                                         # first value goes out
    w16(node, 0x6040, 0, 0x06, 0.02)                           # change within inhibit
    assert [f for f in node.tick(0.05) if f.can_id == 0x185] == []
    assert len([f for f in node.tick(0.111) if f.can_id == 0x185]) == 1
    assert [f for f in node.tick(0.3) if f.can_id == 0x185] == []   # no change, no timer
    assert code(w16(node, 0x1800, 5, 200)) is None             # event timer 200 ms
    assert len([f for f in node.tick(0.32) if f.can_id == 0x185]) == 1
    assert [f for f in node.tick(0.40) if f.can_id == 0x185] == []
    assert len([f for f in node.tick(0.53) if f.can_id == 0x185]) == 1


def test_synchronous_rpdo_applies_at_the_next_sync(node):
    node.handle(Frame(0, bytes([1, N])), 0.0)
    assert code(w32(node, 0x1400, 1, 0x80000205)) is None
    assert code(w8(node, 0x1400, 2, 1)) is None
    assert code(w32(node, 0x1400, 1, 0x205)) is None
    node.handle(Frame(0x205, struct.pack("<Hi", 0x06, 0)), 0.001)
    assert node.state402 is State402.SWITCH_ON_DISABLED
    sync(node, 0.002)
    assert node.state402 is State402.READY_TO_SWITCH_ON


def test_rpdo_length_emcy_and_error_history(node):
    node.handle(Frame(0, bytes([1, N])), 0.0)
    out = node.handle(Frame(0x205, b"\x06\x00"), 0.001)       # 2 of 6 bytes
    assert out == [Frame(0x85, struct.pack("<HB", 0x8210, 0x11) + b"\0" * 5)]
    out = node.handle(Frame(0x205, b"\x06\x00\x00\x00\x00\x00\x00"), 0.002)
    assert out[0].data[:2] == struct.pack("<H", EmcyCode.PDO_LENGTH_EXCEEDED)
    assert node.state402 is State402.READY_TO_SWITCH_ON        # processed anyway
    assert struct.unpack_from("<B", sdo(node, 0x40, 0x1003, 0), 4)[0] == 2
    assert struct.unpack_from("<I", sdo(node, 0x40, 0x1003, 1), 4)[0] == 0x8220  # newest
    assert struct.unpack_from("<I", sdo(node, 0x40, 0x1003, 2), 4)[0] == 0x8210
    assert code(w8(node, 0x1003, 0, 1)) == SdoAbort.INVALID_VALUE
    assert code(w8(node, 0x1003, 0, 0)) is None
    assert struct.unpack_from("<B", sdo(node, 0x40, 0x1003, 0), 4)[0] == 0


def test_pdo_mapping_rules(node):
    assert code(w32(node, 0x1600, 1, (0x6041 << 16) | 16)) == SdoAbort.DEVICE_STATE
    assert code(w32(node, 0x1400, 1, 0x80000205)) is None
    assert code(w8(node, 0x1600, 0, 0)) is None
    assert code(w32(node, 0x1600, 1, (0x6041 << 16) | 16)) == SdoAbort.NOT_MAPPABLE  # ro
    assert code(w32(node, 0x1600, 1, (0x1000 << 16) | 32)) == SdoAbort.NOT_MAPPABLE
    assert code(w32(node, 0x1600, 1, (0x7000 << 16) | 32)) == SdoAbort.NO_OBJECT
    assert code(w32(node, 0x1600, 1, (0x6040 << 16) | 8)) == SdoAbort.INCOMPATIBLE
    assert code(w32(node, 0x1400, 1, 0x80000206)) is None        # id change while invalid
    assert code(w32(node, 0x1400, 1, 0x80000000 | (1 << 20))) == SdoAbort.INVALID_VALUE
    assert code(w8(node, 0x1400, 2, 250)) == SdoAbort.INVALID_VALUE
    assert code(w32(node, 0x1005, 0, 0x40000080)) == SdoAbort.INVALID_VALUE  # no producer
    assert code(w32(node, 0x1005, 0, 0x81)) is None             # another SYNC id
    assert sync(node, 0.5) == [] and node.statistic(4) == 0      # 0x80 no longer SYNC
    assert node.handle(Frame(0x81, b""), 0.5) == [] and node.statistic(4) == 1


def test_plant_parameters_and_declared_model(node):
    names = node.values[(0x2000, 3)].split(",")
    assert names == ["gain", "f0", "zeta"]
    i = names.index("f0") + 1
    assert code(sdo(node, 0x23, 0x2001, i, struct.pack("<d", 70.0)[:4])) \
        == SdoAbort.LENGTH_TOO_LOW
    blob = struct.pack("<d", 70.0)
    resp = sdo(node, 0x21, 0x2001, i, struct.pack("<I", 8))
    assert resp[0] == 0x60
    node.handle(Frame(0x605, bytes([0x00]) + blob[:7]), 0.0)
    out = node.handle(Frame(0x605, bytes([0x10 | (6 << 1) | 1]) + blob[7:] + b"\0" * 6), 0.0)
    assert out[0].data[0] == 0x30
    assert node.drive.core.plant_model.params["f0"] == 70.0     # simulated plant rebuilt
    assert node.drive.nominal_model.params["f0"] == 60.0        # declared model: nominal
    assert node.values[(0x2103, 3)] == 6                        # active set kept (stable)
    for cw in (6, 7, 0x0F):
        assert code(w16(node, 0x6040, 0, cw)) is None
    resp = sdo(node, 0x21, 0x2001, i, struct.pack("<I", 8))
    node.handle(Frame(0x605, bytes([0x00]) + blob[:7]), 0.0)
    out = node.handle(Frame(0x605, bytes([0x10 | (6 << 1) | 1]) + blob[7:] + b"\0" * 6), 0.0)
    assert struct.unpack_from("<I", out[0].data, 4)[0] == SdoAbort.DEVICE_STATE


def test_excitation_triggers_the_recorder(node):
    for cw in (6, 7, 0x0F):                                     # closed loop
        assert code(w16(node, 0x6040, 0, cw)) is None
    assert code(w8(node, 0x2200, 4, 2)) is None                 # trigger: excitation
    assert code(w32(node, 0x2200, 2, 200)) is None
    assert code(w8(node, 0x2200, 5, 1)) is None                 # arm
    assert node.values[(0x2200, 6)] == 1
    for s, v in ((2, 5.0), (3, 200.0), (4, 0.05), (6, 0.05)):
        sdo(node, 0x21, 0x2300, s, struct.pack("<I", 8))
        b = struct.pack("<d", v)
        node.handle(Frame(0x605, bytes([0x00]) + b[:7]), 0.0)
        node.handle(Frame(0x605, bytes([0x10 | (6 << 1) | 1]) + b[7:] + b"\0" * 6), 0.0)
    assert code(w8(node, 0x2300, 8, 1)) is None                 # start
    for k in range(25):
        sync(node, 0.001 * k)
    assert node.values[(0x2200, 6)] == 3
    rec = codecs.RecorderData.decode(node.read_entry(node.od.entry(0x2201, 0)))
    assert rec.data.shape == (200, 4)
    assert abs(rec.column("command")).max() > 0                 # the chirp went in
    assert code(w8(node, 0x2300, 1, 7)) == SdoAbort.VALUE_TOO_HIGH


def test_echo_filter_consumes_each_echo_once():
    f = EchoFilter(horizon=3)
    f.sent(0x185, b"\x01")
    f.sent(0x185, b"\x01")
    assert f.is_echo(0x185, b"\x01") and f.is_echo(0x185, b"\x01")
    assert not f.is_echo(0x185, b"\x01")                        # a third copy is foreign
    for i in range(5):
        f.sent(0x185, bytes([i]))
    assert not f.is_echo(0x185, b"\x00")                        # expired (lost echo)


@pytest.mark.bus
def test_runner_handles_a_burst_without_losing_frames(no_leaks):
    ch = unique_channel()
    node = make_node(N, params=lens_params())
    nbus = open_bus(interface="virtual", channel=ch)
    master = open_bus(interface="virtual", channel=ch)
    runner = NodeRunner(nbus, [node]).start_thread()
    try:
        for _ in range(300):
            master.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        deadline = time.monotonic() + 20
        while node.statistic(1) < 300 and time.monotonic() < deadline:   # the last cycle ran
            time.sleep(0.01)
        assert node.statistic(4) == 300 and node.statistic(1) == 300
    finally:
        runner.stop()
        nbus.shutdown()
        master.shutdown()
    assert runner.error is None


@pytest.mark.bus
def test_realtime_pacer_runs_cycles_without_sync_and_counts_overruns(no_leaks):
    node = make_node(N, params=lens_params(), realtime=True)
    bus = open_bus(interface="virtual", channel=unique_channel())
    clock = [0.0]
    runner = NodeRunner(bus, [node], realtime=True, clock=lambda: clock[0])
    try:
        runner.start()
        for k in range(1, 21):                  # 20 periods of 1 ms, on time
            clock[0] = 0.001 * k + 1e-9
            runner.poll(0.0)
        assert node.statistic(1) == 20 and node.statistic(2) == 0
        clock[0] += 0.0105                      # the process stalled for 10 periods
        runner.poll(0.0)
        assert node.statistic(1) == 21          # one late cycle, not a burst of ten
        assert node.statistic(2) == 1
        assert node.statistic(4) == 0           # no SYNC was needed
        node.handle(Frame(0, bytes([1, N])), clock[0])
        out = node.handle(Frame(0x80, b""), clock[0])   # SYNC only sends the TPDOs
        assert node.statistic(1) == 21 and any(f.can_id == 0x185 for f in out)
    finally:
        bus.shutdown()


def test_bus_config_rejects_unknown_interfaces():
    with pytest.raises(ConfigError, match="interface"):
        BusConfig(interface="pcan")


@pytest.mark.skipif(not os.path.exists("/sys/class/net/vcan0"),
                    reason="no vcan0 here (modprobe vcan; ip link add vcan0 type vcan)")
@pytest.mark.bus
def test_socketcan_vcan0(no_leaks):
    bus = open_bus(**BusConfig(interface="socketcan", channel="vcan0").can_kwargs())
    master = can.Bus(interface="socketcan", channel="vcan0")
    node = make_node(N)
    runner = NodeRunner(bus, [node]).start_thread()
    try:
        master.send(can.Message(arbitration_id=0x605, data=b"\x40\x00\x10\x00\0\0\0\0",
                                is_extended_id=False))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            m = master.recv(1.0)
            if m is not None and m.arbitration_id == 0x585:
                assert bytes(m.data[4:8]) == struct.pack("<I", 0x00020192)
                break
        else:
            pytest.fail("no SDO response on vcan0")
    finally:
        runner.stop()
        bus.shutdown()
        master.shutdown()


def _enable_pp(node):
    node.handle(Frame(0, bytes([1, N])), 0.0)
    assert code(w8(node, 0x6060, 0, 1)) is None
    for cw in (6, 7, 0x0F):
        assert code(w16(node, 0x6040, 0, cw)) is None
    assert node.state402 is State402.OPERATION_ENABLED


def _run(node, cycles, t0=0.0):
    for k in range(cycles):
        sync(node, t0 + 0.001 * k)


def test_relative_moves_add_up(node):
    _enable_pp(node)
    for _ in range(2):
        assert code(w32(node, 0x607A, 0, 500)) is None         # +5 um, relative (bit 6)
        w16(node, 0x6040, 0, 0x5F)
        assert node.values[(0x6041, 0)] & 0x1000                 # set-point acknowledged
        w16(node, 0x6040, 0, 0x4F)
        assert not node.values[(0x6041, 0)] & 0x1000
        _run(node, 150)
    assert node.values[(0x6041, 0)] & 0x0400                     # target reached
    assert abs(node.values[(0x6064, 0)] - 1000) <= node.values[(0x6067, 0)]


def test_halt_stops_the_profile(node):
    _enable_pp(node)
    assert code(w32(node, 0x607A, 0, 100000)) is None            # 1 mm, far away
    w16(node, 0x6040, 0, 0x1F)
    _run(node, 20)
    w16(node, 0x6040, 0, 0x11F)                                   # halt
    _run(node, 200, 0.02)
    stopped = node.values[(0x6064, 0)]
    _run(node, 50, 0.3)
    assert abs(node.values[(0x6064, 0)] - stopped) <= 5          # standing still
    assert stopped < 90000
    assert not node.values[(0x6041, 0)] & 0x0400                 # target not reached


def test_quick_stop_option_6_stays_and_resumes(node):
    _enable_pp(node)
    assert code(w16(node, 0x605A, 0, 6)) is None
    w16(node, 0x6040, 0, 0x02)                                    # quick stop
    _run(node, 20)
    assert node.state402 is State402.QUICK_STOP_ACTIVE
    assert node.values[(0x6041, 0)] & 0x6F == 0x07
    w16(node, 0x6040, 0, 0x0F)                                    # transition 16
    assert node.state402 is State402.OPERATION_ENABLED


@pytest.mark.parametrize("plant,variant,structure", [
    ("lens", None, "lpp"), ("arm-onemass", None, "pid"), ("sec23", None, "pid"),
    ("arm", None, "pid"), ("arm", "exact", "pid"), ("paddle", "P2", "sac")])
def test_every_catalog_plant_powers_on_and_declares_its_model(plant, variant, structure):
    from drive_emulator.cli import NodeSpec, build_node

    node = build_node(NodeSpec(N, plant, variant, structure), None, False)
    node.power_on(0.0)
    model = codecs.decode_plant_model(node.read_entry(node.od.entry(0x2002, 0)))
    assert model.name == node.values[(0x2000, 1)]
    assert node.values[(0x2010, 1)] == model.Ts
    assert node.values[(0x2010, 5)] == pytest.approx(max(1e-3, model.Ts))
    assert node.values[(0x2101, 0)].split(",") == list(node.drive.param_names())
    for k in range(3):
        sync(node, 0.001 * k)
    assert node.statistic(1) == 3
