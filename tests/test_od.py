"""The object dictionary table, its EDS file and the manufacturer-object codecs."""
from __future__ import annotations

import math
import struct
import zlib
from pathlib import Path

import canopen
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from protocol import codecs, paramset
from protocol.catalog import get_model
from protocol.errors import ConfigError, ProtocolError
from protocol.od import (
    DEVICE_TYPE, OD, Access, DataType, ObjectType, SdoAbort, decode_value, encode_value,
    generate_eds,
)

EDS = Path(__file__).resolve().parents[1] / "protocol" / "servotwin.eds"


def test_committed_eds_is_the_generated_one():
    assert EDS.read_text() == generate_eds(), \
        "protocol/servotwin.eds is stale: regenerate it with protocol.od.generate_eds()"


def test_eds_imports_with_canopen_and_matches_the_table():
    od = canopen.import_od(str(EDS), node_id=5)
    assert od[0x1000].default == DEVICE_TYPE == 0x00020192
    assert od[0x1800][1].default == 0x185          # $NODEID+0x180
    assert od[0x1A00][1].default == (0x6041 << 16) | 16
    n = 0
    for e in OD.entries():
        obj = od[e.index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[e.subindex]
        assert var.data_type == int(e.data_type), (hex(e.index), e.subindex)
        assert var.writable == e.access.writable and var.readable == e.access.readable
        assert bool(var.pdo_mappable) == e.pdo
        if e.high is not None and e.data_type not in (DataType.REAL64,):
            assert var.max == e.high
        n += 1
    assert n > 200


def test_every_manufacturer_object_is_documented():
    od = canopen.import_od(str(EDS), node_id=1)
    for o in OD.objects:
        if 0x2000 <= o.index < 0x6000:
            assert o.doc, hex(o.index)
            assert f"0x{o.index:04X}" in od.comments
            for e in o.entries:
                assert e.name


def test_lookup_abort_codes():
    assert OD.lookup(0x5FFF, 0) is SdoAbort.NO_OBJECT
    assert OD.lookup(0x1018, 9) is SdoAbort.NO_SUBINDEX
    assert OD.lookup(0x1018, 1).access is Access.RO
    assert OD.object(0x1018).object_type is ObjectType.RECORD


def test_value_ranges():
    e = OD.entry(0x2200, 2)
    assert e.check_range(0) is SdoAbort.VALUE_TOO_LOW
    assert e.check_range(200001) is SdoAbort.VALUE_TOO_HIGH
    assert e.check_range(10) is None
    assert OD.entry(0x2300, 2).check_range(math.nan) is SdoAbort.INVALID_VALUE


@pytest.mark.parametrize("dt,value", [(DataType.INTEGER8, -5), (DataType.UNSIGNED16, 65535),
                                      (DataType.INTEGER32, -(1 << 31)),
                                      (DataType.REAL64, 1.25), (DataType.UNSIGNED32, 7)])
def test_value_codec_round_trip(dt, value):
    assert decode_value(dt, encode_value(dt, value)) == value


def test_value_codec_rejects():
    with pytest.raises(ConfigError, match="UNSIGNED8"):
        encode_value(DataType.UNSIGNED8, 256)
    with pytest.raises(ConfigError, match="needs 4 bytes"):
        decode_value(DataType.UNSIGNED32, b"\0\0")


@given(st.lists(st.floats(allow_nan=False), max_size=40))
@settings(max_examples=60, deadline=None)
def test_param_set_round_trip_and_crc(values):
    blob = paramset.pack(values)
    assert len(blob) == 8 * len(values)
    assert paramset.unpack(blob) == tuple(values)
    assert paramset.crc32(values) == zlib.crc32(blob)


def test_param_set_rejects():
    with pytest.raises(ProtocolError, match="multiple of 8"):
        paramset.unpack(b"\0" * 9)
    with pytest.raises(ConfigError, match="az .=inf"):
        paramset.check_finite(("Kpz", "az"), (1.0, math.inf))
    assert struct.unpack("<d", paramset.pack([2.5]))[0] == 2.5


@given(st.integers(0, 50), st.lists(st.sampled_from(["reference", "position", "error",
                                                    "command", "lens_position"]),
                                    min_size=1, max_size=4, unique=True),
       st.integers(0, 2**40))
@settings(max_examples=40, deadline=None)
def test_recorder_data_round_trip(n, names, first):
    rng = np.random.default_rng(n)
    rec = codecs.RecorderData(tuple(names), 1e-4, first, rng.normal(size=(n, len(names))))
    back = codecs.RecorderData.decode(rec.encode())
    assert back.signals == rec.signals and back.first_sample == first and back.Ts == 1e-4
    np.testing.assert_array_equal(back.data, rec.data)


def test_recorder_data_rejects_corruption():
    rec = codecs.RecorderData(("position",), 1e-4, 0, np.arange(10.0).reshape(10, 1))
    blob = bytearray(rec.encode())
    blob[40] ^= 0xFF
    with pytest.raises(ProtocolError, match="CRC"):
        codecs.RecorderData.decode(bytes(blob))
    with pytest.raises(ProtocolError, match="too short"):
        codecs.RecorderData.decode(b"STRC")


def test_plant_model_declaration_round_trip():
    m = get_model("lens")
    assert codecs.decode_plant_model(codecs.encode_plant_model(m)) == m


def test_the_mode_object_table_is_in_the_readme_and_the_eds():
    from protocol.od import MODE_OBJECTS, mode_object_markdown, mode_object_table

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert mode_object_markdown() in readme
    eds = EDS.read_text()
    for row in mode_object_table():
        assert " | ".join(row) in eds
    # every mode of 0x6502 has its row of objects, and every object is in the dictionary
    assert {int(m) for m in MODE_OBJECTS} == {1, 3, 6, 7, 8, 9, 10}
    for objs in MODE_OBJECTS.values():
        assert all(OD.object(i) is not None for i in objs)
