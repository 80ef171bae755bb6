"""Bad input: random SDO requests and random frames thrown at the node (pure, no bus).

The node never crashes, answers every SDO initiate with exactly one response or the
abort CiA 301 prescribes, and a refused write changes nothing."""
from __future__ import annotations

import copy
import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from drive_emulator.node.device import DriveNode, Frame
from drive_emulator.node.store import FileStore, MemoryStore
from protocol.od import OD, NmtState, SdoAbort, type_size
from support import lens_params, make_node

NODE = 5
ALL_CODES = {int(c) for c in SdoAbort}
INDICES = sorted({e.index for e in OD.entries()}) + [0x0000, 0x1234, 0x2FFF, 0x6FFF]


def _fresh() -> DriveNode:
    node = make_node(NODE, store=MemoryStore(), params=lens_params())
    node.power_on(0.0)
    node.handle(Frame(0, bytes([1, NODE])), 0.0)        # operational: PDOs live too
    return node


@pytest.fixture(scope="module")
def node() -> DriveNode:
    return _fresh()


def _reset_sdo(node: DriveNode) -> None:
    assert node.handle(Frame(0x600 + NODE, struct.pack("<BHBI", 0x80, 0, 0, 0)), 0.0) == []


def _abort_code(frames: list[Frame]) -> int | None:
    sdo = [f for f in frames if f.can_id == 0x580 + NODE]
    assert len(sdo) == 1, f"expected one SDO response, got {frames}"
    d = sdo[0].data
    assert len(d) == 8
    return struct.unpack_from("<I", d, 4)[0] if d[0] == 0x80 else None


def _expected_write_abort(index: int, sub: int, size: int | None) -> int | None:
    e = OD.lookup(index, sub)
    if isinstance(e, SdoAbort):
        return int(e)
    if not e.access.writable:
        return SdoAbort.READ_ONLY
    fixed = type_size(e.data_type)
    if fixed is not None and size is not None and size != fixed:
        return SdoAbort.LENGTH_TOO_HIGH if size > fixed else SdoAbort.LENGTH_TOO_LOW
    return None


subindex = st.one_of(st.integers(0, 8), st.integers(0, 255))


def _read_refusal(node: DriveNode, index: int, sub: int) -> int | None:
    """The abort a read of an existing entry gets by rule: the empty recorder, the error
    history past its count (no data), array entries past the ones in use."""
    if index == 0x2201:
        return SdoAbort.NO_DATA                       # nothing recorded yet
    if index == 0x1003 and sub > node.values[(0x1003, 0)]:
        return SdoAbort.NO_DATA
    if index in (0x2001, 0x2100, 0x2104, 0x2110, 0x2114) and sub > node.values[(index, 0)]:
        return SdoAbort.NO_SUBINDEX
    return None


@pytest.mark.slow
@given(index=st.sampled_from(INDICES), sub=subindex, n=st.integers(1, 4),
       payload=st.binary(min_size=4, max_size=4))
@settings(max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_random_expedited_downloads(node, index, sub, n, payload):
    if node.nmt_state is not NmtState.OPERATIONAL:
        node.handle(Frame(0, bytes([1, NODE])), 0.0)
    _reset_sdo(node)
    before = copy.deepcopy(node.values)
    state = node.state402
    cmd = 0x23 | ((4 - n) << 2)
    out = node.handle(Frame(0x600 + NODE, struct.pack("<BHB", cmd, index, sub) + payload),
                      0.0)
    code = _abort_code(out)
    expected = _expected_write_abort(index, sub, n)
    if expected is not None:
        assert code == expected, (hex(index), sub, n, hex(code or 0), hex(expected))
    if code is not None:
        assert code in ALL_CODES
        assert node.values == before, f"refused write 0x{index:04X}:{sub} changed the OD"
        assert node.state402 == state


@pytest.mark.slow
@given(index=st.sampled_from(INDICES), sub=subindex,
       block=st.booleans(), blksize=st.integers(0, 130))
@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_random_uploads(node, index, sub, block, blksize):
    if node.nmt_state is not NmtState.OPERATIONAL:
        node.handle(Frame(0, bytes([1, NODE])), 0.0)
    _reset_sdo(node)
    if block:
        req = struct.pack("<BHBBB", 0xA4, index, sub, blksize, 0) + b"\0\0"
    else:
        req = struct.pack("<BHB", 0x40, index, sub) + b"\0" * 4
    out = node.handle(Frame(0x600 + NODE, req), 0.0)
    code = _abort_code(out)
    e = OD.lookup(index, sub)
    if isinstance(e, SdoAbort):
        assert code in (int(e), SdoAbort.INVALID_BLOCK_SIZE)
    elif block and not 1 <= blksize <= 127:
        assert code == SdoAbort.INVALID_BLOCK_SIZE
    elif not e.access.readable:
        assert code == SdoAbort.WRITE_ONLY
    elif code is not None:
        assert code == _read_refusal(node, index, sub), (hex(index), sub, hex(code))


@pytest.mark.slow
@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8)), max_size=30))
@settings(max_examples=150, deadline=None)
def test_random_frames_never_crash(frames):
    node = _fresh()
    t = 0.0
    for cid, data in frames:
        t += 0.001
        out = node.handle(Frame(cid, data), t) + node.tick(t)
        for f in out:
            assert 0 <= f.can_id <= 0x7FF and len(f.data) <= 8
        if cid == 0x600 + NODE and len(data) == 8 and node.nmt_state is not NmtState.STOPPED:
            # an SDO frame gets at most one answer (none for a client abort or block end)
            assert sum(f.can_id == 0x580 + NODE for f in out) <= 1
    # the node still answers afterwards (unless a random NMT stop silenced SDO)
    node.handle(Frame(0, bytes([0x01, NODE])), t)
    _reset_sdo(node)
    out = node.handle(Frame(0x600 + NODE, struct.pack("<BHB", 0x40, 0x1000, 0) + b"\0" * 4), t)
    assert _abort_code(out) is None


@pytest.mark.parametrize("mutate,code", [
    (lambda p: {**p, "bz": math.nan}, SdoAbort.INVALID_VALUE),
    (lambda p: {**p, "cz": math.inf}, SdoAbort.INVALID_VALUE),
    # no coefficient ranges: a finite set is refused for the loop it makes
    (lambda p: {**p, "az": 1e6}, SdoAbort.CANNOT_STORE),            # unstable loop
    (lambda p: {**p, "Kpz": -1.0}, SdoAbort.CANNOT_STORE),
    (lambda p: {**p, "Kpz": p["Kpz"] * 50}, SdoAbort.CANNOT_STORE),
])
def test_staged_sets_refused_with_the_right_code(mutate, code):
    node = _fresh()
    good = lens_params()
    names = node.values[(0x2101, 0)].split(",")
    before = {k: node.values[k] for k in node.values if k[0] in (0x2103, 0x2104)}
    bad = mutate(good)
    for i, nm in enumerate(names, 1):
        frame = struct.pack("<BHBI", 0x21, 0x2100, i, 8)
        assert _abort_code(node.handle(Frame(0x605, frame), 0.0)) is None
        v = struct.pack("<d", bad[nm])
        node.handle(Frame(0x605, bytes([0x00]) + v[:7]), 0.0)
        out = node.handle(Frame(0x605, bytes([0x10 | (6 << 1) | 1]) + v[7:] + b"\0" * 6), 0.0)
        assert _abort_code(out) is None
    out = node.handle(Frame(0x605, struct.pack("<BHBI", 0x23, 0x2102, 0, 3)), 0.0)
    assert _abort_code(out) == code
    assert {k: node.values[k] for k in before} == before    # active set untouched


def test_commit_refused_while_moving():
    node = _fresh()

    def sdo(cmd, i, s, v):
        return node.handle(Frame(0x605, struct.pack("<BHB", cmd, i, s) + v), 0)

    sdo(0x2F, 0x6060, 0, b"\x01\0\0\0")
    for cw in (6, 7, 0x0F):
        assert _abort_code(sdo(0x2B, 0x6040, 0, struct.pack("<HH", cw, 0))) is None
    sdo(0x23, 0x607A, 0, struct.pack("<i", 100000))
    sdo(0x2B, 0x6040, 0, struct.pack("<HH", 0x1F, 0))
    node.handle(Frame(0x80, b""), 0.001)
    assert _abort_code(sdo(0x23, 0x2102, 0, struct.pack("<I", 4))) == SdoAbort.DEVICE_STATE


def test_corrupt_store_is_ignored_not_half_applied(tmp_path):
    path = tmp_path / "s.json"
    node = make_node(NODE, store=FileStore(path))
    node.power_on(0.0)
    node.values[(0x6065, 0)] = 4321
    node.store.save(node.snapshot())
    blob = path.read_bytes()
    path.write_bytes(blob.replace(b"4321", b"4329"))       # body no longer matches CRC
    again = make_node(NODE, store=FileStore(path))
    again.power_on(0.0)
    assert again.values[(0x6065, 0)] == 0xFFFFFFFF


def test_crash_between_write_and_rename_keeps_the_old_store(tmp_path, monkeypatch):
    path = tmp_path / "s.json"
    store = FileStore(path)
    store.save({"entries": {"6065:00": 1}})

    def boom(src, dst):
        raise OSError("power lost")

    import drive_emulator.node.store as mod

    monkeypatch.setattr(mod.os, "replace", boom)
    with pytest.raises(OSError):
        store.save({"entries": {"6065:00": 2}})
    assert store.load() == {"entries": {"6065:00": 1}}
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]


def test_every_entry_reads_back_through_the_sdo_server():
    node = _fresh()
    for e in OD.entries():
        _reset_sdo(node)
        req = struct.pack("<BHB", 0x40, e.index, e.subindex) + b"\0" * 4
        out = node.handle(Frame(0x600 + NODE, req), 0.0)
        c = _abort_code(out)
        if not e.access.readable:
            assert c == SdoAbort.WRITE_ONLY
        elif c is not None:
            assert c == _read_refusal(node, e.index, e.subindex), (hex(e.index), e.subindex)
        else:
            size = type_size(e.data_type)
            d = out[-1].data
            if size is not None:
                assert d[0] == 0x43 | ((4 - size) << 2) if size <= 4 else d[0] == 0x41


def test_writing_back_the_current_value_is_accepted_or_refused_by_rule():
    node = _fresh()
    refused = {}
    for e in OD.entries():
        if not e.access.writable or type_size(e.data_type) is None \
                or _read_refusal(node, e.index, e.subindex) is not None:
            continue
        from protocol.od import encode_value

        blob = encode_value(e.data_type, node.read_entry(e))
        _reset_sdo(node)
        if len(blob) <= 4:
            cmd = 0x23 | ((4 - len(blob)) << 2)
            out = node.handle(Frame(0x605, struct.pack("<BHB", cmd, e.index, e.subindex)
                                    + blob.ljust(4, b"\0")), 0.0)
        else:
            node.handle(Frame(0x605, struct.pack("<BHBI", 0x21, e.index, e.subindex,
                                                 len(blob))), 0.0)
            out = node.handle(Frame(0x605, bytes([0x01 | ((7 - len(blob[:7])) << 1)])
                                    + blob[:7].ljust(7, b"\0")), 0.0) if len(blob) <= 7 else \
                (node.handle(Frame(0x605, bytes([0x00]) + blob[:7]), 0.0) and
                 node.handle(Frame(0x605, bytes([0x10 | (6 << 1) | 1]) + blob[7:8]
                                   + b"\0" * 6), 0.0))
        c = _abort_code(out)
        if c is not None:
            refused[(e.index, e.subindex)] = c
    # the only refusals: signatures (0x1010/0x1011 read 1), commit ids 0 (no set yet),
    # mapping entries of valid PDOs, inhibit time / SYNC start value of valid TPDOs
    for (i, s), c in refused.items():
        assert (i in (0x1010, 0x1011) and c == SdoAbort.CANNOT_STORE) or \
            (i in (0x2102, 0x2112) and c == SdoAbort.VALUE_TOO_LOW) or \
            ((0x1600 <= i < 0x1800 or 0x1A00 <= i < 0x1C00) and c == SdoAbort.DEVICE_STATE) or \
            (0x1800 <= i < 0x1A00 and s in (3, 6) and c == SdoAbort.UNSUPPORTED_ACCESS), \
            (hex(i), s, hex(c))
