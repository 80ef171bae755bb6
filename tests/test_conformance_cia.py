"""CiA 301 / CiA 402 conformance of the emulated drive, clause by clause.

Each class is one clause of the profiles (a communication object, a service or a
profile object) and reproduces what a conformance test (CiA CCT) checks: the refusals
with their exact SDO abort codes, and the EMCY codes on the bus. The node runs without
a bus (frames in, frames out, time an argument); the remote request and the abort
connection through a master also run over a python-can ``virtual`` bus with canopen.
"""
from __future__ import annotations

import math
import signal
import struct
import warnings
from dataclasses import replace
from pathlib import Path

import canopen
import pytest

from drive_emulator.node.device import DriveNode, Frame, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.store import FileStore, MemoryStore, encode_store
from drive_emulator.sim.drive import DriveConfig
from drive_emulator.testing import wait_until
from protocol.catalog import get_model
from protocol.od import (
    OD, EmcyCode, Index, NmtState, SdoAbort, State402, Statistic, generate_eds,
    is_restricted_can_id,
)
from support import (lens_params, make_node, open_bus, served, unique_channel)

N = 5
EDS = str(Path(__file__).resolve().parents[1] / "protocol" / "servotwin.eds")
SDO_RX, SDO_TX, EMCY = 0x600 + N, 0x580 + N, 0x080 + N


# ------------------------------------------------------------------ helpers
def boot(store=None, params: bool = True) -> DriveNode:
    node = make_node(N, store=store, params=lens_params() if params else None)
    node.power_on(0.0)
    return node


def _sdo(node: DriveNode, frame: bytes, now: float) -> tuple[list[Frame], bytes]:
    out = node.handle(Frame(SDO_RX, frame), now)
    resp = [f for f in out if f.can_id == SDO_TX]
    assert len(resp) == 1, out
    return out, resp[0].data


def write(node: DriveNode, index: int, sub: int, value: int | float, fmt: str = "<I",
          now: float = 0.0) -> int | None:
    """Download ``value`` packed as ``fmt``; the abort code, or None when accepted."""
    blob = struct.pack(fmt, value)
    if len(blob) <= 4:
        cmd = 0x23 | ((4 - len(blob)) << 2)
        _, r = _sdo(node, struct.pack("<BHB", cmd, index, sub) + blob.ljust(4, b"\0"), now)
        return struct.unpack_from("<I", r, 4)[0] if r[0] == 0x80 else None
    _, r = _sdo(node, struct.pack("<BHBI", 0x21, index, sub, len(blob)), now)
    if r[0] == 0x80:
        return struct.unpack_from("<I", r, 4)[0]
    _, r = _sdo(node, bytes([0x00]) + blob[:7], now)
    _, r = _sdo(node, bytes([0x10 | ((7 - len(blob[7:])) << 1) | 1])
                + blob[7:].ljust(7, b"\0"), now)
    return struct.unpack_from("<I", r, 4)[0] if r[0] == 0x80 else None


def write_bytes(node: DriveNode, index: int, sub: int, blob: bytes) -> int | None:
    """A segmented download of ``blob``; the abort code, or None when accepted."""
    _, r = _sdo(node, struct.pack("<BHBI", 0x21, index, sub, len(blob)), 0.0)
    toggle = 0
    while r[0] != 0x80:
        chunk, blob = blob[:7], blob[7:]
        last = not blob
        _, r = _sdo(node, bytes([toggle | ((7 - len(chunk)) << 1) | (1 if last else 0)])
                    + chunk.ljust(7, b"\0"), 0.0)
        toggle ^= 0x10
        if last:
            break
    return struct.unpack_from("<I", r, 4)[0] if r[0] == 0x80 else None


def read(node: DriveNode, index: int, sub: int, now: float = 0.0) -> tuple[int | None, bytes]:
    """Upload: (abort code or None, the expedited data bytes)."""
    _, r = _sdo(node, struct.pack("<BHB", 0x40, index, sub) + b"\0" * 4, now)
    if r[0] == 0x80:
        return struct.unpack_from("<I", r, 4)[0], b""
    return None, r[4:8]


def emcy_codes(frames: list[Frame]) -> list[int]:
    return [struct.unpack_from("<H", f.data)[0] for f in frames if f.can_id == EMCY]


def start(node: DriveNode, now: float = 0.0) -> list[Frame]:
    return node.handle(Frame(0, bytes([0x01, N])), now)


def enable(node: DriveNode, mode: int = 1, now: float = 0.0) -> None:
    assert write(node, Index.MODES_OF_OPERATION, 0, mode, "<b", now) is None
    for cw in (0x06, 0x07, 0x0F):
        assert write(node, Index.CONTROLWORD, 0, cw, "<H", now) is None
    assert node.state402 is State402.OPERATION_ENABLED


def sync(node: DriveNode, now: float, data: bytes = b"") -> list[Frame]:
    return node.handle(Frame(0x080, data), now)


# ======================================================= CiA 301: CAN identifiers
RESTRICTED = (0x000, 0x001, 0x07F, 0x101, 0x180, 0x581, 0x5FF, 0x601, 0x605, 0x67F,
              0x6E0, 0x6FF, 0x701, 0x705, 0x77F, 0x780, 0x7FF)
ALLOWED = (0x080, 0x081, 0x0FF, 0x100, 0x181, 0x2FF, 0x580, 0x600, 0x680, 0x6DF, 0x700)


class TestRestrictedCanIds:
    """CiA 301 §7.3.5: no COB-ID may use a restricted CAN-ID (abort 0x06090030)."""

    def test_the_restricted_set(self):
        assert all(is_restricted_can_id(c) for c in RESTRICTED)
        assert not any(is_restricted_can_id(c) for c in ALLOWED)

    @pytest.mark.parametrize("can_id", RESTRICTED)
    def test_refused_for_pdos_and_sync(self, can_id):
        node = boot()
        for com in (Index.TPDO_COMMUNICATION + 3, Index.RPDO_COMMUNICATION + 3):
            assert write(node, com, 1, can_id) == SdoAbort.INVALID_VALUE, hex(can_id)
        assert write(node, Index.SYNC_COB_ID, 0, can_id) == SdoAbort.INVALID_VALUE

    @pytest.mark.parametrize("can_id", ALLOWED)
    def test_allowed_ids_are_accepted(self, can_id):
        node = boot()
        assert write(node, Index.TPDO_COMMUNICATION + 3, 1, 0x80000000 | can_id) is None
        assert write(node, Index.TPDO_MAPPING + 3, 1, (0x6041 << 16) | 16) is None
        assert write(node, Index.TPDO_MAPPING + 3, 0, 1, "<B") is None
        assert write(node, Index.TPDO_COMMUNICATION + 3, 1, can_id) is None

    def test_no_fake_heartbeat_through_a_tpdo(self):
        """The report: TPDO4 mapped to the statusword on 0x705 faked node 5's heartbeat."""
        node = boot()
        start(node)
        t4, m4 = Index.TPDO_COMMUNICATION + 3, Index.TPDO_MAPPING + 3
        assert write(node, t4, 1, 0x80000485) is None
        assert write(node, m4, 1, (0x6041 << 16) | 16) is None
        assert write(node, m4, 0, 1, "<B") is None
        assert write(node, t4, 2, 1, "<B") is None
        assert write(node, t4, 1, 0x705) == SdoAbort.INVALID_VALUE
        assert write(node, t4, 1, 0x80000705) is None     # stored while not valid ...
        assert write(node, t4, 1, 0x705) == SdoAbort.INVALID_VALUE   # ... never valid
        assert not [f for f in sync(node, 0.001) if f.can_id == 0x705]


class TestExtendedFrames:
    """CiA 301 COB-ID bit 29 (29-bit CAN-ID): not supported, so refused (0x06090030)."""

    @pytest.mark.parametrize("value", [0x20000485, 0xA0000485, 0x20000000 | (0x485 << 18)])
    def test_29_bit_cob_ids_refused(self, value):
        node = boot()
        assert write(node, Index.TPDO_COMMUNICATION + 3, 1, value) == SdoAbort.INVALID_VALUE
        assert write(node, Index.RPDO_COMMUNICATION + 3, 1, value) == SdoAbort.INVALID_VALUE
        assert write(node, Index.SYNC_COB_ID, 0, 0x20000080) == SdoAbort.INVALID_VALUE
        assert node.values[(Index.TPDO_COMMUNICATION + 3, 1)] == 0x80000485


# ======================================================= CiA 301: PDO parameters
class TestPdoParameters:
    """CiA 301 PDO communication and mapping parameters: the mapping (sub-index 0
    included) changes only while the PDO is not valid (0x08000022); the inhibit time
    and the SYNC start value likewise (0x06010000)."""

    def test_mapping_count_of_a_valid_pdo(self):
        node = boot()
        for m in (Index.TPDO_MAPPING, Index.RPDO_MAPPING):
            assert write(node, m, 0, 0, "<B") == SdoAbort.DEVICE_STATE
            assert write(node, m, 0, 2, "<B") == SdoAbort.DEVICE_STATE
        assert node.values[(Index.TPDO_MAPPING, 0)] == 3
        start(node)
        assert [f for f in sync(node, 0.001) if f.can_id == 0x185]     # still sends

    def test_inhibit_time_and_sync_start_of_a_valid_pdo(self):
        node = boot()
        t1 = Index.TPDO_COMMUNICATION
        assert write(node, t1, 3, 100, "<H") == SdoAbort.UNSUPPORTED_ACCESS
        assert write(node, t1, 6, 4, "<B") == SdoAbort.UNSUPPORTED_ACCESS
        assert write(node, t1, 5, 100, "<H") is None            # event timer: allowed
        assert write(node, t1, 2, 255, "<B") is None            # transmission type too
        assert write(node, t1, 1, 0x80000185) is None
        assert write(node, t1, 3, 100, "<H") is None
        assert write(node, t1, 6, 4, "<B") is None
        assert write(node, t1, 1, 0x185) is None

    def test_transmission_types(self):
        node = boot()
        for tt in (241, 251):
            assert write(node, Index.TPDO_COMMUNICATION, 2, tt, "<B") == SdoAbort.INVALID_VALUE
        for tt in (252, 253):
            assert write(node, Index.TPDO_COMMUNICATION, 2, tt, "<B") is None
            assert write(node, Index.RPDO_COMMUNICATION, 2, tt, "<B") == \
                SdoAbort.INVALID_VALUE


class TestRemoteTransmissionRequest:
    """CiA 301 COB-ID bit 30 = 0: the TPDO answers a remote request on its CAN-ID;
    transmission types 252 (sampled at SYNC) and 253 go out on request only."""

    def test_rtr_answers_with_the_current_data(self):
        node = boot()
        start(node)
        out = node.handle(Frame(0x185, b"", rtr=True), 0.001)
        assert len(out) == 1 and out[0].can_id == 0x185 and len(out[0].data) == 8
        assert struct.unpack_from("<H", out[0].data)[0] == node.values[(Index.STATUSWORD, 0)]

    def test_rtr_only_types(self):
        node = boot()
        start(node)
        t1 = Index.TPDO_COMMUNICATION
        assert write(node, t1, 2, 253, "<B") is None
        assert not [f for f in sync(node, 0.001) if f.can_id == 0x185]   # not on SYNC
        assert node.handle(Frame(0x185, b"", rtr=True), 0.002)[0].can_id == 0x185
        assert write(node, t1, 2, 252, "<B") is None
        assert not [f for f in sync(node, 0.003) if f.can_id == 0x185]   # sampled only
        sampled = node.handle(Frame(0x185, b"", rtr=True), 0.004)[0].data
        write(node, Index.CONTROLWORD, 0, 0x06, "<H")                     # statusword moves
        assert node.handle(Frame(0x185, b"", rtr=True), 0.005)[0].data == sampled
        sync(node, 0.006)
        assert node.handle(Frame(0x185, b"", rtr=True), 0.007)[0].data != sampled

    def test_no_rtr_bit_and_states(self):
        node = boot()
        assert node.handle(Frame(0x185, b"", rtr=True), 0.0) == []       # pre-operational
        start(node)
        t1 = Index.TPDO_COMMUNICATION
        assert write(node, t1, 1, 0xC0000185) is None
        assert write(node, t1, 1, 0x40000185) is None                     # RTR not allowed
        assert node.handle(Frame(0x185, b"", rtr=True), 0.001) == []
        assert node.handle(Frame(0x186, b"", rtr=True), 0.001) == []      # not its id

    @pytest.mark.bus
    def test_remote_request_through_canopen(self, no_leaks):
        ch = unique_channel()
        node = boot()
        nbus = open_bus(interface="virtual", channel=ch)
        runner = served(nbus, [node])
        net = canopen.Network(open_bus(interface="virtual", channel=ch))
        net.connect()
        try:
            drive = net.add_node(N, EDS)
            drive.tpdo.read()
            drive.nmt.state = "OPERATIONAL"
            t1 = drive.tpdo[1]
            assert t1.rtr_allowed
            t1.remote_request()
            assert t1.wait_for_reception(3.0) is not None
            assert t1["Statusword"].raw == node.values[(Index.STATUSWORD, 0)]
        finally:
            net.disconnect()
            runner.stop()
            nbus.shutdown()
        assert runner.error is None


# ============================================================= CiA 301: SYNC
class TestSyncCounter:
    """CiA 301 0x1019 synchronous counter overflow value: written only while 0x1006 is
    0 (0x08000022), 1 reserved (0x06090030); a SYNC whose length does not match is not
    processed and reported by EMCY 0x8240."""

    def test_written_only_while_the_cycle_period_is_zero(self):
        node = boot()
        assert write(node, Index.COMMUNICATION_CYCLE, 0, 1000) is None
        assert write(node, Index.SYNC_OVERFLOW, 0, 5, "<B") == SdoAbort.DEVICE_STATE
        assert write(node, Index.COMMUNICATION_CYCLE, 0, 0) is None
        assert write(node, Index.SYNC_OVERFLOW, 0, 1, "<B") == SdoAbort.INVALID_VALUE
        assert write(node, Index.SYNC_OVERFLOW, 0, 241, "<B") == SdoAbort.VALUE_TOO_HIGH
        assert write(node, Index.SYNC_OVERFLOW, 0, 2, "<B") is None
        assert node.values[(Index.SYNC_OVERFLOW, 0)] == 2

    def test_sync_without_counter_expected(self):
        node = boot()
        out = sync(node, 0.001, b"\x01")
        assert emcy_codes(out) == [EmcyCode.SYNC_LENGTH]
        assert node.statistic(Statistic.CYCLES) == 0              # not processed
        assert emcy_codes(sync(node, 0.002, b"\x02")) == []       # reported once
        sync(node, 0.003)
        assert node.statistic(Statistic.CYCLES) == 1
        assert emcy_codes(sync(node, 0.004, b"\x01")) == [EmcyCode.SYNC_LENGTH]   # again
        assert read(node, Index.ERROR_FIELD, 1)[1][:2] == struct.pack("<H", 0x8240)
        assert node.values[(Index.ERROR_REGISTER, 0)] & 0x11 == 0x11

    def test_sync_with_counter_expected(self):
        node = boot()
        assert write(node, Index.SYNC_OVERFLOW, 0, 5, "<B") is None
        assert emcy_codes(sync(node, 0.001)) == [EmcyCode.SYNC_LENGTH]
        assert node.statistic(Statistic.CYCLES) == 0
        sync(node, 0.002, b"\x01")
        assert node.statistic(Statistic.CYCLES) == 1


# ============================================================== CiA 301: NMT
class TestNmtCommands:
    """CiA 301 NMT module control: a command frame has exactly two data bytes."""

    @pytest.mark.parametrize("data", [b"\x01", b"\x01\x05\x00", b"\x02\x00\x00\x00"])
    def test_wrong_length_ignored(self, data):
        node = boot()
        assert node.handle(Frame(0, data), 0.0) == []
        assert node.nmt_state is NmtState.PRE_OPERATIONAL
        node.handle(Frame(0, b"\x01\x05"), 0.0)
        assert node.nmt_state is NmtState.OPERATIONAL

    def test_no_emcy_while_stopped(self):
        node = boot()
        node.handle(Frame(0, b"\x02\x05"), 0.0)
        assert node.nmt_state is NmtState.STOPPED
        assert node.handle(Frame(0x080, b"\x01"), 0.001) == []     # no SYNC, no EMCY


# ====================================================== CiA 301: error history
class TestErrorHistory:
    """CiA 301 0x1003: an entry above the number of errors has no data (0x08000024)."""

    def test_entries_past_the_count(self):
        node = boot()
        assert read(node, Index.ERROR_FIELD, 1)[0] == SdoAbort.NO_DATA
        start(node)
        node.handle(Frame(0x205, b"\x06\x00"), 0.001)              # RPDO too short: EMCY
        assert read(node, Index.ERROR_FIELD, 0)[1][0] == 1
        assert read(node, Index.ERROR_FIELD, 1) == (None, struct.pack("<I", 0x8210))
        assert read(node, Index.ERROR_FIELD, 2)[0] == SdoAbort.NO_DATA


# ======================================================= CiA 306: EDS limits
class TestEdsAndArrays:
    """CiA 306: every default lies within its LowLimit/HighLimit; CiA 301: an array
    entry past the ones in use (sub-index 0) does not exist, to read or write
    (0x06090011)."""

    def test_defaults_within_limits(self):
        assert Path(EDS).read_text() == generate_eds()
        for e in OD.entries():
            d = e.default_for(N)
            if isinstance(d, (int, float)):
                assert e.low is None or d >= e.low, (hex(e.index), e.subindex)
                assert e.high is None or d <= e.high, (hex(e.index), e.subindex)
        od = canopen.import_od(EDS, node_id=N)
        assert od[0x2102].min is None and od[0x2102].default == 0
        node = boot(params=False)
        assert write(node, Index.COMMIT, 0, 0) == SdoAbort.VALUE_TOO_LOW

    @pytest.mark.parametrize("index,first_missing", [
        (Index.PLANT_PARAMETERS, 4), (Index.STAGED_SET, 7), (Index.ACTIVE_SET, 7)])
    def test_entries_past_sub0(self, index, first_missing):
        node = boot()
        assert read(node, index, 0)[1][0] == first_missing - 1
        assert read(node, index, first_missing - 1)[0] is None
        for sub in (first_missing, OD.object(index).entries[-1].subindex):
            assert read(node, index, sub)[0] == SdoAbort.NO_SUBINDEX
            if OD.entry(index, sub).access.writable:
                assert write(node, index, sub, 1.0, "<d") == SdoAbort.NO_SUBINDEX


# =================================================== manufacturer: recorder
class TestRecorderSignals:
    """0x2200:1 names are checked on write (0x06090030), not only at arming."""

    @pytest.mark.parametrize("text", ["position,bogus", "", "position,position", " , "])
    def test_bad_names_refused(self, text):
        node = boot()
        before = node.values[(Index.RECORDER, 1)]
        assert write_bytes(node, Index.RECORDER, 1, text.encode()) == SdoAbort.INVALID_VALUE
        assert node.values[(Index.RECORDER, 1)] == before

    def test_good_names_accepted(self):
        node = boot()
        assert write_bytes(node, Index.RECORDER, 1, b"position,command") is None
        assert node.values[(Index.RECORDER, 1)] == "position,command"


# ============================================= CiA 301 0x1010: a corrupt store
def _saved_store(path: Path) -> bytes:
    node = boot(store=FileStore(path))
    node.values[(Index.FOLLOWING_ERROR_WINDOW, 0)] = 4321
    node.store.save(node.snapshot())
    return path.read_bytes()


def _crc_mismatch(blob: bytes) -> bytes:
    return blob.replace(b"4321", b"4329")


CORRUPTIONS = {
    "truncated": lambda b: b[: len(b) // 2],
    "empty": lambda b: b"",
    "garbage": lambda b: bytes(range(256)) * 3,
    "crc": _crc_mismatch,
    "schema": lambda b: b.replace(b"servotwin.store/1", b"servotwin.store/9"),
    "body shape": lambda b: encode_store({"node_id": N, "entries": [1, 2]}),
    "plant refused": lambda b: encode_store({"node_id": N, "entries": {},
                                             "plant": {"gain": -5.0}}),
}


class TestCorruptStore:
    """CiA 301 0x1010 / 0x1011: a store that cannot be used is not applied in part: the
    drive boots with defaults and says so -- EMCY 0x6310 (loss of parameters) after the
    boot-up, 0x1001 and 0x1003 set, the status, the file kept aside."""

    @pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
    def test_defaults_and_reported(self, tmp_path, kind):
        path = tmp_path / "s.json"
        bad = CORRUPTIONS[kind](_saved_store(path))
        path.write_bytes(bad)
        node = make_node(N, store=FileStore(path), params=lens_params())
        out = node.power_on(0.0)
        assert out[0] == Frame(0x700 + N, b"\x00")               # boot-up first
        assert emcy_codes(out) == [EmcyCode.PARAMETERS_LOST]
        assert node.store_status.startswith("corrupt: ") and \
            node.store_status.endswith("; defaults used"), node.store_status
        assert node.values[(Index.FOLLOWING_ERROR_WINDOW, 0)] == 0xFFFFFFFF   # default
        assert node.values[(Index.ERROR_REGISTER, 0)] & 0x01
        assert read(node, Index.ERROR_FIELD, 1)[1] == struct.pack("<I", 0x6310)
        if kind != "plant refused":                       # a readable store is kept
            aside = tmp_path / "s.json.corrupt"
            assert aside.read_bytes() == bad and not path.exists()
            assert "kept as s.json.corrupt" in node.store_status
            assert write(node, Index.STORE_PARAMETERS, 1, 0x65766173) is None   # new save
            assert aside.read_bytes() == bad and path.exists()

    def test_a_good_store_is_loaded_quietly(self, tmp_path):
        path = tmp_path / "s.json"
        _saved_store(path)
        node = make_node(N, store=FileStore(path))
        assert node.power_on(0.0) == [Frame(0x700 + N, b"\x00")]
        assert node.store_status == "loaded"
        assert node.values[(Index.FOLLOWING_ERROR_WINDOW, 0)] == 4321
        assert make_node(N, store=MemoryStore()).store_status == "none"

    @pytest.mark.bus
    def test_the_process_says_so(self, tmp_path, servotwin_udp_drives):
        """drive-emulator: one line on stderr, the status in the ready JSON."""
        path = tmp_path / "s.json"
        path.write_bytes(_crc_mismatch(_saved_store(path)))
        emu = servotwin_udp_drives("5:lens", extra=["--store", str(path)])
        info = emu.ready["nodes"][0]
        assert info["store"].startswith("corrupt: store file CRC-32 mismatch")
        assert info["store"].endswith("; defaults used") and info["store_file"] == str(path)
        assert info["bus_load"] == pytest.approx(45.01)          # 0x2400:11 [%]
        emu.proc.send_signal(signal.SIGTERM)
        _, err = emu.proc.communicate(timeout=10)
        assert emu.proc.returncode == 0
        assert f"node 5: store {str(path)!r} corrupt: store file CRC-32 mismatch" in err
        assert (tmp_path / "s.json.corrupt").exists()

    def test_a_second_corrupt_file_does_not_overwrite_the_first(self, tmp_path):
        path = tmp_path / "s.json"
        for k in range(2):
            path.write_bytes(b"{not json" + bytes([k]))
            make_node(N, store=FileStore(path)).power_on(0.0)
        assert (tmp_path / "s.json.corrupt").read_bytes() == b"{not json\x00"
        assert (tmp_path / "s.json.corrupt.1").read_bytes() == b"{not json\x01"


# ========================================== CiA 402: plant ranges and runaway
def _enabled_lens(gain: float | None = None) -> DriveNode:
    node = boot()
    if gain is not None:
        assert write(node, Index.PLANT_PARAMETERS, 1, gain, "<d") is None
    start(node)
    enable(node)
    return node


def _run(node: DriveNode, cycles: int, t0: float = 0.0) -> list[Frame]:
    out = []
    for k in range(cycles):
        out += sync(node, t0 + 1e-3 * (k + 1))
    return out


class TestPlantRangesAndRunaway:
    """Physical ranges on the plant parameters (0x06090031/32); a non-finite or
    runaway loop state faults with EMCY 0x6100 / 0x8500 and resets the plant, without a
    warning; the software position limits 0x607D fault with 0x8500."""

    def test_out_of_range_refused(self):
        node = boot()
        assert node.values[(Index.PLANT, 3)] == "gain,f0,zeta"
        assert write(node, Index.PLANT_PARAMETERS, 1, 3.8e8, "<d") == SdoAbort.VALUE_TOO_HIGH
        assert write(node, Index.PLANT_PARAMETERS, 3, -0.1, "<d") == SdoAbort.VALUE_TOO_LOW
        assert write(node, Index.PLANT_PARAMETERS, 2, math.inf, "<d") == \
            SdoAbort.INVALID_VALUE
        assert node.values[(Index.PLANT_PARAMETERS, 1)] == 3.8e5

    def test_runaway_faults_and_resets_the_plant(self):
        # the largest physical gain (26x nominal): the nominal design is unstable on it
        node = _enabled_lens(gain=1e7)
        write(node, Index.TARGET_POSITION, 0, 1000, "<i")
        write(node, Index.CONTROLWORD, 0, 0x1F, "<H")
        with warnings.catch_warnings():
            warnings.simplefilter("error")                 # no RuntimeWarning
            out = _run(node, 400)
        assert emcy_codes(out) == [EmcyCode.POSITION_CONTROL]
        assert node.state402 is State402.FAULT
        assert node.values[(Index.ERROR_CODE, 0)] == 0x8500
        assert node.values[(Index.POSITION_ACTUAL, 0)] == 0            # plant at rest
        assert node.values[(Index.PLANT_PARAMETERS, 1)] == 1e7          # same plant
        assert node.values[(Index.ACTIVE_SET_ID, 3)] == 6               # set kept
        _run(node, 5, 1.0)
        assert node.values[(Index.POSITION_ACTUAL, 0)] == 0

    def test_non_finite_state_faults(self):
        """A plant given as a model has no catalog ranges: a lens of 1e290 times the
        gain (its controller scaled to match) overflows in one cycle of a large chirp."""
        scale = 1e290
        model = get_model("lens")
        stiff = replace(model, name="stiff-lens", num=(model.num[0] * scale,), params={})
        params = dict(lens_params(), Kpz=lens_params()["Kpz"] / scale)
        cfg = DriveConfig(plant=stiff, structure="lpp", cycle_ratio=10, params=params)
        node = DriveNode(NodeConfig(N, increments_per_unit=100.0), servo_drive_factory(cfg))
        node.power_on(0.0)
        start(node)
        enable(node)
        for sub, value in ((2, 5.0), (3, 200.0), (4, 1e30), (6, 0.05)):
            assert write(node, Index.EXCITATION, sub, value, "<d") is None
        assert write(node, Index.EXCITATION, 8, 1, "<B") is None       # start
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out = _run(node, 5)
        assert emcy_codes(out) == [EmcyCode.SOFTWARE_INTERNAL]
        assert node.state402 is State402.FAULT
        assert all(math.isfinite(node.values[(i, 0)]) for i in (
            Index.POSITION_ACTUAL, Index.VELOCITY_ACTUAL, Index.FOLLOWING_ERROR_ACTUAL))

    def test_software_position_limits(self):
        node = boot()
        lim = Index.SOFTWARE_POSITION_LIMIT
        assert write(node, lim, 1, 100, "<i") is None
        assert write(node, lim, 2, 50, "<i") == SdoAbort.INVALID_VALUE    # max < min
        assert write(node, lim, 1, -500, "<i") is None
        assert write(node, lim, 2, 500, "<i") is None
        start(node)
        enable(node)
        write(node, Index.TARGET_POSITION, 0, 2000, "<i")                 # 20 um, past max
        write(node, Index.CONTROLWORD, 0, 0x1F, "<H")
        limited = False
        for k in range(300):                   # the target is limited to max (CiA 402)
            assert not emcy_codes(sync(node, 1e-3 * (k + 1)))
            limited |= bool(node.values[(Index.STATUSWORD, 0)] & 0x0800)
        assert limited and node.state402 is State402.OPERATION_ENABLED
        assert abs(node.values[(Index.POSITION_ACTUAL, 0)] - 500) <= 100  # the window
        # an actual position past a limit by more than the position window 0x6067 faults
        assert write(node, lim, 2, 300, "<i") is None
        codes = emcy_codes(sync(node, 0.301))
        assert codes == [EmcyCode.POSITION_CONTROL]
        assert node.state402 is State402.FAULT
        assert node.values[(Index.POSITION_ACTUAL, 0)] > 300 + 100


# ===================================== CiA 301 heartbeat consumer, CiA 402 0x6007
MASTER = 0x7E


def _consumer(node: DriveNode, ms: int = 100, option: int | None = None) -> None:
    assert write(node, Index.HEARTBEAT_CONSUMER, 1, (MASTER << 16) | ms) is None
    if option is not None:
        assert write(node, Index.ABORT_CONNECTION, 0, option, "<h") is None


def _heartbeat(node: DriveNode, now: float) -> list[Frame]:
    return node.handle(Frame(0x700 + MASTER, b"\x05"), now)


class TestHeartbeatConsumer:
    """CiA 301 0x1016: entries node id << 16 | time [ms]; a node monitored twice is
    refused (0x06040043); monitoring starts at the first heartbeat; a missing one sends
    EMCY 0x8130 and applies 0x6007."""

    def test_entry_rules(self):
        node = boot()
        hb = Index.HEARTBEAT_CONSUMER
        _consumer(node)
        assert write(node, hb, 2, (MASTER << 16) | 50) == SdoAbort.INCOMPATIBLE
        assert write(node, hb, 2, (MASTER << 16)) is None              # time 0: unused
        assert write(node, hb, 3, 0x01000064) == SdoAbort.INVALID_VALUE  # reserved bits
        assert write(node, hb, 3, (0x80 << 16) | 100) == SdoAbort.INVALID_VALUE
        assert write(node, hb, 1, (MASTER << 16) | 200) is None        # same entry: ok
        assert write(node, hb, 0, 2, "<B") == SdoAbort.READ_ONLY

    def test_timeout_sends_emcy_once(self):
        node = boot()
        _consumer(node)
        assert emcy_codes(node.tick(1.0)) == []                         # not started yet
        _heartbeat(node, 1.0)
        assert emcy_codes(node.tick(1.09)) == []
        _heartbeat(node, 1.09)
        assert emcy_codes(node.tick(1.18)) == []
        assert emcy_codes(node.tick(1.2)) == [EmcyCode.HEARTBEAT]
        assert emcy_codes(node.tick(2.0)) == []                         # once
        _heartbeat(node, 2.0)                                           # monitored again
        assert emcy_codes(node.tick(2.2)) == [EmcyCode.HEARTBEAT]
        assert node.next_deadline(2.2) <= 2.25

    @pytest.mark.parametrize("option,state", [
        (0, State402.OPERATION_ENABLED), (1, State402.FAULT),
        (2, State402.SWITCH_ON_DISABLED), (3, State402.QUICK_STOP_ACTIVE)])
    def test_abort_connection_on_heartbeat_loss(self, option, state):
        node = boot()
        _consumer(node, option=option)
        start(node)
        enable(node)
        _heartbeat(node, 1.0)
        assert emcy_codes(node.tick(1.2)) == [EmcyCode.HEARTBEAT]       # one EMCY
        assert node.state402 is state
        if option == 1:
            assert node.values[(Index.ERROR_CODE, 0)] == 0x8130

    def test_default_option_is_fault_and_range(self):
        node = boot()
        assert node.values[(Index.ABORT_CONNECTION, 0)] == 1
        assert write(node, Index.ABORT_CONNECTION, 0, 4, "<h") == SdoAbort.VALUE_TOO_HIGH
        assert write(node, Index.ABORT_CONNECTION, 0, -1, "<h") == SdoAbort.VALUE_TOO_LOW

    @pytest.mark.parametrize("option,state", [
        (0, State402.OPERATION_ENABLED), (1, State402.FAULT),
        (2, State402.SWITCH_ON_DISABLED), (3, State402.QUICK_STOP_ACTIVE)])
    def test_abort_connection_on_nmt_stop(self, option, state):
        node = boot()
        assert write(node, Index.ABORT_CONNECTION, 0, option, "<h") is None
        start(node)
        enable(node)
        assert node.handle(Frame(0, b"\x02\x05"), 0.1) == []            # no EMCY: stopped
        assert node.state402 is state
        if option == 1:
            assert node.values[(Index.ERROR_CODE, 0)] == EmcyCode.COMMUNICATION
            start(node, 0.2)
            assert read(node, Index.ERROR_FIELD, 1)[1] == struct.pack("<I", 0x8100)

    def test_nmt_stop_while_disabled_changes_nothing(self):
        node = boot()
        start(node)
        node.handle(Frame(0, b"\x02\x05"), 0.1)
        start(node, 0.2)
        assert node.state402 is State402.SWITCH_ON_DISABLED
        assert node.values[(Index.ERROR_FIELD, 0)] == 0

    @pytest.mark.bus
    def test_the_drive_notices_a_master_that_dies(self, no_leaks):
        """A canopen master that configures 0x1016 and produces its heartbeat, enables
        the drive, then goes silent: the drive faults (0x6007 = 1) with EMCY 0x8130."""
        ch = unique_channel()
        node = boot()
        nbus = open_bus(interface="virtual", channel=ch)
        runner = served(nbus, [node])
        net = canopen.Network(open_bus(interface="virtual", channel=ch))
        net.connect()
        emcys: list[int] = []
        try:
            drive = net.add_node(N, EDS)
            drive.emcy.add_callback(lambda e: emcys.append(e.code))
            drive.sdo[0x1016][1].raw = (MASTER << 16) | 100
            beat = net.send_periodic(0x700 + MASTER, b"\x05", 0.02)     # its heartbeat
            assert wait_until(lambda: node.heartbeat.next_deadline(0.0) is not None, 5)
            drive.nmt.state = "OPERATIONAL"
            net.sync.start(0.002)
            assert node.values[(Index.PLANT, 1)] == "lens"
            for cw in (0x06, 0x07, 0x0F):
                drive.sdo[0x6040].raw = cw
            assert node.state402 is State402.OPERATION_ENABLED
            beat.stop()                                       # the master dies
            assert wait_until(lambda: node.state402 is State402.FAULT, 5)
            assert wait_until(lambda: 0x8130 in emcys, 5)
        finally:
            net.sync.stop()
            net.disconnect()
            runner.stop()
            nbus.shutdown()
        assert runner.error is None

