"""A bus that obeys its bitrate: the runner's BitrateGate (pure, time an argument) and
the runner with --enforce-bitrate on a virtual bus, under a clock the test drives."""
from __future__ import annotations

import can
import pytest

from drive_emulator.node.device import Frame
from drive_emulator.node.runner import BitrateGate, NodeRunner
from protocol.busload import worst_case_bits
from protocol.errors import ConfigError
from protocol.od import Statistic
from support import lens_params, make_node, open_bus, unique_channel


def _drain(gate: BitrateGate, now: float) -> list[Frame]:
    out = []
    while (item := gate.pop(now)) is not None:
        out.append(item[0])
    return out


def test_frames_leave_in_can_id_order_and_within_the_bitrate():
    gate = BitrateGate(1_000_000, horizon=0.0)
    for cid in (0x287, 0x185, 0x386, 0x186, 0x285):
        gate.push(Frame(cid, bytes(8)))
    t, sent = 0.0, []
    while gate.pending:
        sent += _drain(gate, t)
        t = gate.next_time() or t
    assert [f.can_id for f in sent] == [0x185, 0x186, 0x285, 0x287, 0x386]   # arbitration
    assert gate.free_at == pytest.approx(5 * worst_case_bits(8) / 1e6)       # 675 us


def test_one_frame_per_bit_time_and_what_others_send():
    gate = BitrateGate(500_000, horizon=0.0)
    d = worst_case_bits(8) / 500_000                       # 270 us
    gate.push(Frame(0x185, bytes(8)))
    gate.push(Frame(0x186, bytes(8)))
    assert len(_drain(gate, 0.0)) == 1                     # the second waits
    assert _drain(gate, d * 0.99) == []
    f, _, waited = gate.pop(d)
    assert f.can_id == 0x186 and waited is False           # the bus was free just then
    gate.seen(Frame(0x080, b""), 3 * d)                    # another sender's SYNC, later
    assert gate.free_at == pytest.approx(3 * d)
    gate.push(Frame(0x185, bytes(8)))
    gate.seen(Frame(0x205, bytes(6)), 3 * d)               # overlaps: serialised after
    assert gate.free_at == pytest.approx(3 * d + worst_case_bits(6) / 500_000)
    with pytest.raises(ConfigError, match="bitrate"):
        BitrateGate(0)


def test_bits_over_any_window_stay_within_bitrate_plus_horizon():
    rate, horizon = 250_000, 2e-4
    gate = BitrateGate(rate, horizon)
    times, t = [], 0.0
    for k in range(200):
        gate.push(Frame(0x180 + k % 100, bytes(k % 9)))
    while gate.pending:
        while (item := gate.pop(t)) is not None:
            times.append((t, worst_case_bits(len(item[0].data))))
        t += 1e-5
    for start in (0.0, 0.01, 0.05):
        window = 0.02
        bits = sum(b for ts, b in times if start <= ts < start + window)
        assert bits <= (window + horizon) * rate + worst_case_bits(8)


@pytest.mark.bus
def test_runner_spaces_the_tpdos_of_several_drives(no_leaks):
    """Four drives in one process, three TPDOs each: one SYNC puts 12 frames of up to
    135 bits on the bus; at 100 kbit/s they take 16 ms, in CAN-id order."""
    ch = unique_channel()
    nodes = [make_node(n, params=lens_params()) for n in (5, 6, 7, 8)]
    clock = [0.0]
    bus = open_bus(interface="virtual", channel=ch)
    master = open_bus(interface="virtual", channel=ch)
    runner = NodeRunner(bus, nodes, clock=lambda: clock[0], bitrate=100_000)
    try:
        runner.start()
        clock[0] = 1e-3
        runner.poll(0.0)                                   # boot-ups
        while master.recv(0.05) is not None:
            pass
        master.send(can.Message(arbitration_id=0, data=b"\x01\x00", is_extended_id=False))
        runner.poll(0.5)
        master.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        got: list[tuple[float, int]] = []
        for step in range(400):
            runner.poll(0.0 if step else 0.5)
            while (m := master.recv(0.0)) is not None:
                got.append((clock[0], m.arbitration_id))
            clock[0] += 1e-4
            if len(got) >= 12:
                break
        ids = [c for _, c in got]
        assert sorted(ids) == sorted(0x180 + 0x100 * k + n for k in range(3)
                                     for n in (5, 6, 7, 8))
        assert ids == sorted(ids)                          # arbitration order
        span = got[-1][0] - got[0][0]
        bits = sum(worst_case_bits(8 if c < 0x380 else 7) for c in ids)
        assert span >= (bits - worst_case_bits(8)) / 100_000 - runner.gate.horizon - 2e-4
        assert sum(n.statistic(Statistic.FRAMES_DELAYED) for n in nodes) >= 10
        assert nodes[0].statistic(Statistic.BITRATE) == 1_000_000   # the node's own model
    finally:
        bus.shutdown()
        master.shutdown()
