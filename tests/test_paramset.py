"""protocol.paramset: the one parameter-set contract (structure, names, units, wire form,
CRC text form, the servotwin.params/1 document)."""
import json
import math
import struct
import zlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drive_emulator.control.base import get_structure
from protocol import paramset
from protocol.errors import ConfigError, ProtocolError, UnknownNameError
from protocol.paramset import SCHEMA, ParamSet, Structure, crc_text, parse_crc

LENS = {"Kpz": 2.6979, "az": -0.8214, "bz": -1.9653, "cz": 0.9662, "dz": 0.8085,
        "ez": -0.7901}


def test_one_enum_one_name_one_code_and_the_drive_uses_the_same_names():
    assert [(int(s), s.label) for s in Structure] == [(1, "lpp"), (2, "pid"), (3, "sac"),
                                                        (4, "velocity-pi")]
    for s in Structure:
        assert Structure.from_name(s.label) is s and Structure.from_code(int(s)) is s
        assert get_structure(s.label).param_names == s.param_names
        assert len(s.units) == len(s.param_names)
        assert get_structure(s.label).loop == s.loop.value
    assert Structure.LPP.param_names == ("Kpz", "az", "bz", "cz", "dz", "ez")
    assert Structure.PID.units == ("u/y", "1/s", "s", "1", "1")
    with pytest.raises(UnknownNameError,
                       match="allowed: \\['lpp', 'pid', 'sac', 'velocity-pi'\\]"):
        Structure.from_name("pzc")
    with pytest.raises(ProtocolError, match="code 9"):
        Structure.from_code(9)


def test_pack_and_crc_are_the_wire_form_of_0x2106_and_0x2103():
    ps = ParamSet.from_mapping("lpp", LENS)
    blob = ps.pack()
    assert len(blob) == 48 and struct.unpack("<6d", blob) == tuple(LENS.values())
    assert ps.crc32() == zlib.crc32(blob) == paramset.crc32(list(LENS.values()))
    assert paramset.unpack(blob) == ps.values
    with pytest.raises(ProtocolError, match="multiple of 8"):
        paramset.unpack(b"\0" * 9)


def test_crc_text_form():
    assert crc_text(0x1A2B3C4D) == "0x1A2B3C4D" and crc_text(0) == "0x00000000"
    assert parse_crc("0x1a2b3c4d") == 0x1A2B3C4D
    for bad in ("1A2B3C4D", "0x1A2B3C4", 0x1A2B3C4D, "0xGGGGGGGG", None):
        with pytest.raises(ConfigError, match="0x and 8 hex digits"):
            parse_crc(bad)


def test_document_round_trip_and_provenance():
    ps = ParamSet.from_mapping("lpp", LENS, {"method": "pzc", "tau": 0.006})
    d = ps.to_dict()
    assert d == {"schema": SCHEMA, "structure": "lpp", "values": LENS,
                 "crc32": ps.crc_text, "provenance": {"method": "pzc", "tau": 0.006}}
    assert list(d["values"]) == list(Structure.LPP.param_names)        # ordered
    back = ParamSet.from_json(ps.to_json())
    assert back == ps
    # a design result carries the set under "params"
    assert ParamSet.from_document({"Kpz": 1.0, "params": d}) == ps


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(schema="servotwin.params/0"), "schema"),
    (lambda d: d.update(structure="pzc"), "unknown controller structure 'pzc'"),
    (lambda d: d["values"].pop("cz"), "lacks \\['cz'\\]"),
    (lambda d: d["values"].update(Kp=1.0), "unknown parameter\\(s\\) \\['Kp'\\]"),
    (lambda d: d["values"].update(bz="x"), "values.bz"),
    (lambda d: d["values"].update(bz=True), "values.bz"),
    (lambda d: d.update(values=[1, 2]), "values must be an object"),
    (lambda d: d.update(provenance=[1]), "provenance"),
    (lambda d: d.update(extra=1), "extra is not a field"),
    (lambda d: d.pop("structure"), "structure is required"),
    (lambda d: d["values"].update(az=-0.5), "crc32 .* does not match"),   # edited value
    (lambda d: d.update(crc32=17), "0x and 8 hex digits"),
])
def test_bad_documents_are_refused_naming_the_field(edit, match):
    d = json.loads(ParamSet.from_mapping("lpp", LENS).to_json())
    edit(d)
    with pytest.raises(ConfigError, match=match):
        ParamSet.from_dict(d)


def test_an_edited_value_without_crc_is_a_new_set():
    d = ParamSet.from_mapping("lpp", LENS).to_dict()
    del d["crc32"]
    d["values"]["az"] = -0.5
    assert ParamSet.from_dict(d).as_mapping()["az"] == -0.5


def test_non_finite_values_and_wrong_counts():
    with pytest.raises(ConfigError, match="bz .* must be finite"):
        ParamSet(Structure.LPP, (1.0, 0.0, math.nan, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="has 5 values"):
        ParamSet(Structure.PID, (1.0,))
    with pytest.raises(ValueError):            # JSON has no NaN: allow_nan=False
        json.dumps({"x": math.nan}, allow_nan=False)


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64),
                min_size=5, max_size=5))
def test_pid_sets_round_trip(values):
    ps = ParamSet(Structure.PID, tuple(values))
    assert ParamSet.from_json(ps.to_json()) == ps
    assert paramset.unpack(ps.pack()) == ps.values
