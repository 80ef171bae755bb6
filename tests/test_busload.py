"""CAN frame length and bus load arithmetic (protocol.busload), checked against hand
counts, the CRC-15/CAN catalogue check value and an independent CRC by polynomial
division."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from protocol.busload import (
    DEFAULT_BITRATE, Stream, bits_per_second, crc15, drive_streams, frame_bits,
    frame_bitstream, load, stuff_bits, worst_case_bits,
)
from protocol.bus import BusConfig
from protocol.errors import ConfigError
from protocol.od import OD, Index, PdoComm
from support import (lens_params, make_node, open_bus, served, unique_channel)


def _bits_of(data: bytes) -> list[int]:
    return [(b >> (7 - i)) & 1 for b in data for i in range(8)]


def _crc15_by_division(bits: list[int]) -> int:
    """Remainder of M(x) x^15 / G(x), G = x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1."""
    g = (1 << 15) | 0x4599
    m = 0
    for b in bits:
        m = (m << 1) | b
    m <<= 15
    for shift in range(m.bit_length() - 16, -1, -1):
        if m >> (shift + 15) & 1:
            m ^= g << shift
    return m


def test_worst_case_lengths_by_hand():
    # g + 8s + 13 + floor((g + 8s - 1)/4), g = 34 (11-bit id), 54 (29-bit id)
    assert worst_case_bits(0) == 34 + 13 + 8 == 55             # SYNC without counter
    assert worst_case_bits(1) == 34 + 8 + 13 + 10 == 65        # heartbeat, SYNC + counter
    assert worst_case_bits(8) == 34 + 64 + 13 + 24 == 135      # a full PDO
    assert worst_case_bits(8, extended=True) == 54 + 64 + 13 + 29 == 160
    assert DEFAULT_BITRATE // worst_case_bits(8) == 7407       # 8-byte frames/s at 1 Mbit/s
    with pytest.raises(ConfigError, match=r"\[0, 8\]"):
        worst_case_bits(9)


def test_crc15_catalogue_check_value_and_division():
    assert crc15(_bits_of(b"123456789")) == 0x059E             # CRC-15/CAN check
    for data in (b"", b"\x00", b"\xff\x01", b"servotwin"):
        assert crc15(_bits_of(data)) == _crc15_by_division(_bits_of(data))


def test_exact_lengths_by_hand():
    # id 0x000, no data: 34 dominant bits (CRC 0) -> a stuff bit after every 5: 6
    assert frame_bitstream(0x000) == [0] * 34
    assert frame_bits(0x000) == 34 + 6 + 13 == 53
    # SYNC 0x080: 0 00010000000 000 0000 | CRC 001110000000101
    s = frame_bitstream(0x080)
    assert "".join(map(str, s)) == "0000100000000000000001110000000101"
    # runs: 16 zeros -> 3 stuff bits, 7 zeros -> 1
    assert stuff_bits(s) == 4 and frame_bits(0x080) == 34 + 4 + 13 == 51
    # heartbeat 0x705 [7F] (pre-operational): 5 zeros, 6 zeros, 7 ones -> 3 stuff bits
    s = frame_bitstream(0x705, b"\x7f")
    assert "".join(map(str, s[:27])) == "0" + "11100000101" + "000" + "0001" + "01111111"
    assert stuff_bits(s) == 3 and frame_bits(0x705, b"\x7f") == 42 + 3 + 13 == 58
    # a remote request of TPDO1 of node 5 with DLC 8: no data field
    assert len(frame_bitstream(0x185, remote=True, dlc=8)) == 34
    with pytest.raises(ConfigError):
        frame_bitstream(0x185, b"\0", remote=True)
    with pytest.raises(ConfigError, match="11-bit"):
        frame_bitstream(0x800)


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
@settings(max_examples=300, deadline=None)
def test_exact_length_never_exceeds_the_worst_case(can_id, data):
    n = frame_bits(can_id, data)
    assert 34 + 8 * len(data) + 13 <= n <= worst_case_bits(len(data))


@given(st.integers(0, (1 << 29) - 1), st.binary(max_size=8))
@settings(max_examples=100, deadline=None)
def test_extended_frames_too(can_id, data):
    assert frame_bits(can_id, data, extended=True) <= worst_case_bits(len(data), True)


def _defaults(node_id: int = 5) -> dict[tuple[int, int], object]:
    return {(e.index, e.subindex): e.default_for(node_id) for e in OD.entries()}


def test_default_configuration_at_1_khz():
    streams = {s.name: s for s in drive_streams(_defaults(), 5, cycle=1e-3)}
    assert set(streams) == {"SYNC", "TPDO1", "TPDO2", "TPDO3", "heartbeat"}
    # TPDO1 statusword + position + 16-bit following error = 8 bytes, TPDO2 8, TPDO3 7
    assert [streams[f"TPDO{n}"].dlc for n in (1, 2, 3)] == [8, 8, 7]
    assert streams["TPDO1"].can_id == 0x185 and streams["heartbeat"].can_id == 0x705
    # hand sum: SYNC 55 + 135 + 135 + 125 (7 bytes) bits per cycle, heartbeat 65 bit/s
    assert bits_per_second(streams.values()) == pytest.approx(
        1000 * (55 + 135 + 135 + 125) + 65)
    assert load(streams.values()) == pytest.approx(0.450065)
    six = [s for n in range(6) for s in drive_streams(_defaults(5 + n), 5 + n, 1e-3)
           if s.name != "SYNC"] + [streams["SYNC"]]
    assert load(six) > 2.0                      # six drives at 1 kHz do not fit 1 Mbit/s


def test_rates_follow_the_transmission_types():
    v = _defaults()
    v[(Index.TPDO_COMMUNICATION, PdoComm.TRANSMISSION_TYPE)] = 4     # every 4th SYNC
    v[(Index.TPDO_COMMUNICATION + 1, PdoComm.TRANSMISSION_TYPE)] = 255
    v[(Index.TPDO_COMMUNICATION + 1, PdoComm.EVENT_TIMER)] = 100     # 10 Hz ...
    v[(Index.TPDO_COMMUNICATION + 1, PdoComm.INHIBIT_TIME)] = 50     # ... or 200 Hz
    v[(Index.TPDO_COMMUNICATION + 2, PdoComm.COB_ID)] |= 0x80000000  # TPDO3 off
    v[(Index.RPDO_COMMUNICATION, PdoComm.TRANSMISSION_TYPE)] = 1     # synchronous RPDO1
    v[(Index.COMMUNICATION_CYCLE, 0)] = 2000                         # SYNC every 2 ms
    v[(Index.SYNC_OVERFLOW, 0)] = 10                                  # SYNC with counter
    v[(Index.HEARTBEAT_TIME, 0)] = 0
    s = {x.name: x for x in drive_streams(v, 5, cycle=1e-3)}
    assert set(s) == {"SYNC", "TPDO1", "TPDO2", "RPDO1"}
    assert s["SYNC"].rate == pytest.approx(500) and s["SYNC"].dlc == 1
    assert s["TPDO1"].rate == pytest.approx(125)
    assert s["TPDO2"].rate == pytest.approx(200)
    assert s["RPDO1"].rate == pytest.approx(500) and s["RPDO1"].dlc == 6
    with pytest.raises(ConfigError, match="bitrate"):
        load([Stream("SYNC", 0x80, 0, 1.0)], bitrate=0)


@pytest.mark.bus
def test_tuner_scan_adds_the_drives_up(no_leaks, capsys):
    """Three default drives at 1 kHz on one 1 Mbit/s bus: 3 x 395 065 bit/s of frames
    plus one SYNC stream of 55 000 bit/s = 124.0 %, which does not fit."""
    from tuner.cli import main
    from tuner.master.bus import close_network, open_network
    from tuner.master.scan import bus_load, scan

    ch = unique_channel()
    nodes = [make_node(n, params=lens_params()) for n in (5, 6, 7)]
    runner = served(open_bus(interface="virtual", channel=ch), nodes)
    try:
        net = open_network(BusConfig(interface="virtual", channel=ch))
        try:
            found = scan(net, listen_s=0.3)
        finally:
            close_network(net)
        assert [(e.bus_bits, e.sync_bits, e.bitrate) for e in found] == \
            [(395065, 55000, 1_000_000)] * 3
        load = bus_load(found)
        assert load is not None and load.bits_per_s == 3 * 395065 + 55000
        assert load.load_pct == pytest.approx(124.02) and not load.fits
        assert bus_load(found[:2]).fits                       # two fit (84.5 %)
        assert main(["scan", "--listen", "0.3", "--interface", "virtual",
                     "--channel", ch]) == 0
        assert "1240195 bit/s of 1000000 (124.0 %" in capsys.readouterr().out
    finally:
        runner.stop()
        runner.bus.shutdown()
    assert runner.error is None
