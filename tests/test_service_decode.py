"""The service's pure bus side: frames of a real (in-process) drive node in, samples,
state, events and liveliness out; heartbeat consumer timing with explicit time."""
import struct

import pytest
from hypothesis import given, strategies as st

from drive_emulator.node.device import Frame
from protocol.errors import ConfigError
from protocol.od import STATE_BITS, EmcyCode, NmtState, State402
from protocol.schemas import DriveEvent, DriveState
from support import lens_node, lens_pzc_params
from tuner.service.decode import (
    BusMonitor, DriveSample, HeartbeatConsumer, Liveliness, StartNode, TpdoLayout, classify,
    decode_emcy, outputs_of, state402,
)


class Wire:
    """A drive node and a monitor joined by explicit frame passing (no bus, no clock)."""

    def __init__(self, node_id=5, t=0.0):
        self.node = lens_node(node_id)
        self.mon = BusMonitor("can0", 1e-3, HeartbeatConsumer(1.0, 2.0))
        self.t = t
        self.sync_index = 0
        self.out = []
        self.deliver(self.node.power_on(t))

    def deliver(self, frames):
        for f in frames:
            self.out += self.mon.notify(f.can_id, f.data, self.t)
        for o in list(self.out):
            if isinstance(o, StartNode):          # the master's reaction, as the loop does
                self.out.remove(o)
                self.deliver(self.node.handle(Frame(0, bytes([1, o.node])), self.t))

    def sync(self, n=1):
        for _ in range(n):
            self.sync_index += 1
            self.out += self.mon.on_sync(self.sync_index)
            self.t += 1e-3
            self.deliver(self.node.handle(Frame(0x80, b""), self.t))

    def tick(self, t):
        self.t = t
        self.deliver(self.node.tick(t))
        self.out += self.mon.check(t)

    def take(self, kind):
        got = outputs_of(kind, self.out)
        self.out = [o for o in self.out if not isinstance(o, kind)]
        return got


def test_classify_predefined_connection_set():
    assert classify(0x000) == ("nmt", 0)
    assert classify(0x080) == ("sync", 0)
    assert classify(0x085) == ("emcy", 5)
    assert classify(0x185) == ("tpdo1", 5)
    assert classify(0x485) == ("tpdo4", 5)
    assert classify(0x205) == ("rpdo", 5)
    assert classify(0x585) == ("sdo_tx", 5)
    assert classify(0x605) == ("sdo_rx", 5)
    assert classify(0x77F) == ("heartbeat", 127)


@pytest.mark.parametrize("state", list(State402))
def test_statusword_state_table(state):
    sw = STATE_BITS[state]
    assert state402(sw) is state
    # warning, remote, target reached and following error bits do not change the state
    assert state402(sw | 0x0080 | 0x0200 | 0x0400 | 0x2000) is state


@given(code=st.integers(0, 0xFFFF), reg=st.integers(0, 0xFF), info=st.binary(max_size=5))
def test_emcy_round_trip(code, reg, info):
    e = decode_emcy(struct.pack("<HB", code, reg) + info)
    assert (e.code, e.register, e.info) == (code, reg, info.ljust(5, b"\0"))


def test_emcy_too_short_is_an_error():
    with pytest.raises(ConfigError, match="EMCY payload has 2 bytes"):
        decode_emcy(b"\x10\x82")


def test_default_layout_is_the_eds_mapping():
    lay = TpdoLayout.from_od_defaults(5)
    assert sorted(lay.pdos) == [0x185, 0x285, 0x385]
    assert [k for k, _ in lay.pdos[0x185]] == [(0x6041, 0), (0x6064, 0), (0x2105, 0)]
    with pytest.raises(ConfigError, match="needs 8"):
        lay.decode(0x185, b"\x00\x00")


def test_layout_from_sdo_words_rejects_unknown_objects():
    with pytest.raises(ConfigError, match="0x7777"):
        TpdoLayout.from_entries(5, {1: (0x185, [(0x7777 << 16) | 16])})
    lay = TpdoLayout.from_entries(5, {1: (0x185, [(0x6064 << 16) | 32]),
                                      2: (0x80000285, [(0x6041 << 16) | 16])})
    assert list(lay.pdos) == [0x185]      # invalid PDO (bit 31) skipped


def test_bootup_declares_liveliness_and_starts_the_node():
    w = Wire()
    (live,) = w.take(Liveliness)
    assert live == Liveliness("can0-5", 5, True)
    ev = w.take(DriveEvent)
    assert [e.kind for e in ev][:1] == ["bootup"]
    assert w.node.nmt_state is NmtState.OPERATIONAL     # the master's NMT START landed
    states = w.take(DriveState)
    assert states[-1].nmt == "OPERATIONAL"


def test_samples_match_the_drives_objects_cycle_by_cycle():
    w = Wire()
    w.node = lens_node(params=lens_pzc_params())
    w.deliver(w.node.power_on(w.t))
    w.take(DriveSample)
    # enable the drive and start a profile move so that positions change
    for cw in (0x06, 0x07, 0x0F):
        w.node.write_entry(w.node.od.entry(0x6040, 0), cw)
    w.node.write_entry(w.node.od.entry(0x6060, 0), 1)
    w.sync(2)
    w.node.write_entry(w.node.od.entry(0x607A, 0), 5000)
    w.node.write_entry(w.node.od.entry(0x6040, 0), 0x1F)
    w.take(DriveSample)
    positions = []
    for k in range(200):
        w.sync()
        (s,) = w.take(DriveSample)
        assert s.sample.position == w.node.values[(0x6064, 0)]
        assert s.sample.following_error == w.node.values[(0x60F4, 0)]
        assert s.sample.statusword == w.node.values[(0x6041, 0)]
        assert s.sample.time == pytest.approx(w.sync_index * 1e-3)
        assert s.sample.torque == w.node.values[(0x6074, 0)]   # TPDO3 torque demand
        positions.append(s.sample.position)
    assert positions[-1] > positions[0]
    st_ = w.take(DriveState)
    assert st_ and st_[-1].cia402 == "OPERATION ENABLED" and st_[-1].mode == 1


def test_state_is_published_on_change_only():
    w = Wire()
    w.sync(50)
    w.take(DriveState)
    w.sync(50)
    assert w.take(DriveState) == []


def test_emcy_from_the_drive_is_decoded():
    w = Wire()
    w.deliver(w.node.handle(Frame(0x205, b"\x00"), w.t))  # RPDO1 shorter than its mapping
    (e,) = [e for e in w.take(DriveEvent) if e.kind == "emcy"]
    assert e.detail["code"] == EmcyCode.PDO_LENGTH and e.detail["name"] == "PDO_LENGTH"
    assert "COMMUNICATION" in e.detail["register_bits"]


def test_heartbeat_loss_within_three_periods_and_back_on_restart():
    w = Wire(t=0.0)
    w.take(Liveliness)
    for k in range(1, 101):             # 5 s; heartbeats every 1 s (0x1017 = 1000 ms)
        w.tick(k * 0.05)
    assert w.take(Liveliness) == []
    last_hb = w.mon.heartbeat._nodes[5].last
    assert 4.0 < last_hb <= 5.0 + 1e-9
    t_lost = None
    k = 0
    while t_lost is None and k < 200:   # the drive is gone: no more ticks of the node
        k += 1
        t = 5.0 + k * 0.05
        out = w.mon.check(t)
        if any(isinstance(o, Liveliness) for o in out):
            t_lost = t
            (ev,) = outputs_of(DriveEvent, out)
    # checked exactly at 50 ms steps: loss after 2 periods, well within 3
    assert t_lost is not None and 2.0 < t_lost - last_hb <= 2.0 + 0.05 + 1e-9
    assert ev.kind == "heartbeat_lost" and ev.detail["timeout_s"] == pytest.approx(2.0)
    assert ev.detail["last_heartbeat"] == pytest.approx(last_hb)
    # restart: a new node boots; alive again at its boot-up
    w.node = lens_node()
    w.t = t + 1.0
    w.out = []
    w.deliver(w.node.power_on(w.t))
    assert w.take(Liveliness) == [Liveliness("can0-5", 5, True)]


def test_heartbeat_consumer_uses_the_drives_period():
    hb = HeartbeatConsumer(1.0, 2.0)
    assert hb.seen(5, 0.0, bootup=True)
    hb.set_period(5, 0.25)
    assert hb.deadline(5) == 0.5
    assert hb.check(0.49) == [] and hb.check(0.51) == [5]
    assert hb.seen(5, 1.0)              # a new heartbeat after the loss: alive again


@pytest.mark.parametrize("period, factor", [(0, 2.0), (1.0, 3.0), (1.0, 1.0), (-1, 2)])
def test_heartbeat_consumer_bad_settings(period, factor):
    with pytest.raises(ConfigError):
        HeartbeatConsumer(period, factor)


def test_monitor_rejects_bad_names():
    with pytest.raises(ConfigError, match="bus name"):
        BusMonitor("CAN 0")
    with pytest.raises(ConfigError, match="cycle"):
        BusMonitor("can0", cycle=0)


def test_garbage_frames_are_counted_not_fatal():
    m = BusMonitor("can0")
    assert m.notify(0x185, b"\x01", 0.0) == []      # TPDO1 too short
    assert m.notify(0x705, b"", 0.0) == []          # empty heartbeat
    assert m.notify(0x085, b"\x01", 0.0) == []      # EMCY too short
    assert m.bad_frames == 3


def test_tpdo_outside_the_layout_is_counted_apart():
    m = BusMonitor("can0")
    m.notify(0x705, b"\x05", 0.0)
    assert m.notify(0x485, b"\x01\x00\x00\x00", 0.0) == []   # TPDO4 is not mapped
    assert m.unmapped_tpdos == 1 and m.bad_frames == 0
