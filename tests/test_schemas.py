import json
import re

import pytest
from hypothesis import given, settings, strategies as st

from protocol.schemas import (MAX_DEPTH, MAX_MODEL_ORDER, MAX_REQUEST_BYTES, DriveEvent,
                              DriveState, JobRecord, SchemaError, TelemetryBatch,
                              TelemetryGap, TuneRequest, decode_telemetry_record,
                              error_reply, nesting_depth, range_text)

floats = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(0, 20), seq=st.integers(0, 2**40), data=st.data())
def test_telemetry_round_trip_json_and_cbor(n, seq, data):
    col = st.lists(floats, min_size=n, max_size=n)
    b = TelemetryBatch(drive="can0-5", epoch="e0", seq=seq, cycle=500, count=n, t0=0.5,
                       dt=1e-3,
                       position=tuple(data.draw(col)), following_error=tuple(data.draw(col)),
                       torque=tuple(data.draw(col)),
                       statusword=tuple(data.draw(st.lists(st.integers(0, 0xFFFF),
                                                           min_size=n, max_size=n))))
    assert TelemetryBatch.decode(json.dumps(b.to_dict()).encode()) == b
    assert TelemetryBatch.decode(b.to_cbor(), "cbor") == b
    g = TelemetryGap("can0-5", "e0", seq, 17, 3, "no_tpdo", 1e-3)
    assert decode_telemetry_record(g.to_cbor(), "cbor") == g
    assert decode_telemetry_record(json.dumps(g.to_dict()).encode()) == g


def test_telemetry_rejects_ragged_and_foreign():
    with pytest.raises(SchemaError, match="torque"):
        TelemetryBatch("d-1", "e", 0, 0, 1, 0.0, 1e-3, (1.0,), (0.0,), (), (0,))
    with pytest.raises(SchemaError, match="count"):
        TelemetryBatch("d-1", "e", 0, 0, 2, 0.0, 1e-3, (1.0,), (0.0,), (0.0,), (0,))
    with pytest.raises(SchemaError, match="schema"):
        TelemetryBatch.decode(b'{"schema": "other/1"}')
    with pytest.raises(SchemaError, match="CBOR"):
        TelemetryBatch.decode(b"\x83\x01", "cbor")


def test_state_and_event_round_trip():
    s = DriveState("can0-5", "OPERATIONAL", "OPERATION ENABLED", 1, 3, "0xDEADBEEF", 1.5, True)
    assert DriveState.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    fresh = DriveState("can0-5", "PRE-OPERATIONAL", "UNKNOWN", 0, None, None, 0.0)
    assert DriveState.from_dict(json.loads(json.dumps(fresh.to_dict()))) == fresh
    e = DriveEvent("can0-5", "emcy", 2.0, "following error", {"code": 0x8611})
    assert DriveEvent.from_dict(json.loads(json.dumps(e.to_dict()))) == e
    with pytest.raises(SchemaError, match="kind"):
        DriveEvent.from_dict({**e.to_dict(), "kind": "party"})


def test_tune_request_defaults_and_round_trip():
    r = TuneRequest.decode(b'{"schema": "servotwin.tune-request/1"}')
    assert r.method == "lpp-pzc" and r.model == "declared" and r.tau is None
    r2 = TuneRequest(method="pid-pzc", model="identify", tau=0.006)
    assert TuneRequest.from_dict(json.loads(json.dumps(r2.to_dict()))) == r2


@pytest.mark.parametrize("body, field", [
    ({"method": "magic"}, "method"), ({"tau": -1}, "tau"), ({"tau": 0}, "tau"),
    ({"tau": "fast"}, "tau"), ({"model": "guess"}, "model"), ({"radius": 1.5}, "radius"),
    ({"verify": {"max_overshoot_pct": -1}}, "verify.max_overshoot_pct"),
    ({"verify": {"max_settling_s": "x"}}, "verify.max_settling_s"), ({"verify": 3}, "verify"),
    ({"model": {"schema": "servotwin.plant/1", "name": "x", "Ts": 1e-4, "num": [1.0],
                "den": [1.0] * (MAX_MODEL_ORDER + 2)}}, "model.den"),
    ({"model": {"schema": "servotwin.plant/1", "name": "x", "Ts": 1e-4,
                "A": [[0.0] * 30] * 3, "B": [[1.0]] * 3, "C": [[1.0] * 3]}}, "model.A"),
    ({"verify": {"bogus": 1}}, "verify.bogus"), ({"extra": 1}, "extra"),
    ({"model": {"name": "x"}}, "model"), ({"store": "yes"}, "store"),
    ({"square": {"amplitude": 0}}, "square.amplitude"), ({"square": 3}, "square"),
    ({"square": {"half_periods": 0}}, "square.half_periods"),
    ({"square": {"period": 1}}, "square.period"),
])
def test_tune_request_errors_name_the_field(body, field):
    with pytest.raises(SchemaError) as exc:
        TuneRequest.from_dict({"schema": "servotwin.tune-request/1", **body})
    assert exc.value.field == field


def test_error_reply():
    d = json.loads(error_reply("tau: must be > 0", "tau"))
    assert d["field"] == "tau" and d["schema"] == "servotwin.error/1"


def test_tune_request_square_wave_reaches_the_commissioning_options():
    from tuner.commissioning.options import options_from_request

    r = TuneRequest.from_dict({"schema": "servotwin.tune-request/1", "method": "pfc-sac",
                               "square": {"amplitude": 0.5, "half_period_s": 10,
                                          "half_periods": 4}})
    assert TuneRequest.from_dict(json.loads(json.dumps(r.to_dict()))) == r
    o = options_from_request(r)
    assert (o.sac_amplitude, o.sac_half_period_s, o.sac_half_periods) == (0.5, 10.0, 4)
    d = options_from_request(TuneRequest(method="pfc-sac"))
    assert (d.sac_amplitude, d.sac_half_period_s, d.sac_half_periods) == (1.0, 25.0, 2)


def test_range_wording_names_only_the_bounds_there_are():
    assert range_text(0, None) == ">= 0" and range_text(None, 5) == "<= 5"
    assert range_text(0, 100) == "in [0, 100]"
    with pytest.raises(SchemaError) as exc:
        TuneRequest.from_dict({"schema": "servotwin.tune-request/1",
                               "verify": {"max_prediction_error": -1}})
    assert "None" not in str(exc.value) and ">= 0" in str(exc.value)


@pytest.mark.parametrize("payload, words", [
    (b"[" * 2000 + b"]" * 2000, f"nested 2000 levels deep, at most {MAX_DEPTH}"),
    (b'{"schema": "servotwin.tune-request/1", "x": "' + b"a" * MAX_REQUEST_BYTES + b'"}',
     f"at most {MAX_REQUEST_BYTES}"),
    (None, "needs a JSON payload"),
])
def test_requests_are_bounded_before_they_are_parsed(payload, words):
    with pytest.raises(SchemaError) as exc:
        TuneRequest.decode(payload)
    assert exc.value.field == "<payload>" and words in str(exc.value)


def test_nesting_depth_ignores_brackets_in_strings():
    assert nesting_depth(b'{"a": "[[[[{{{{", "b": [1, [2]], "c": "\\"]]]"}') == 3
    assert nesting_depth(b"3") == 0


def test_job_record_round_trip():
    r = JobRecord("can0-5", "j1", "e0", "running", 12.5, "verify", "start", 0.6, 3.0, 1.5)
    assert JobRecord.decode(r.to_json()) == r and not r.final
    f = JobRecord("can0-5", "j1", "e0", "rejected", 13.0, reason="verification failed",
                  result={"status": "rejected"})
    assert JobRecord.decode(f.to_json()).final
    with pytest.raises(SchemaError, match="state"):
        JobRecord("can0-5", "j1", "e0", "done")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner,
                                                                max_size=5),
    max_leaves=40)
field_names = st.sampled_from(["method", "model", "tau", "radius", "verify", "store",
                               "square", "schema", "num", "den", "A"])


@settings(max_examples=300, deadline=None)
@given(body=st.one_of(json_values, st.dictionaries(field_names, json_values, max_size=6)),
       schema=st.booleans())
def test_arbitrary_json_gives_a_request_or_a_schema_error(body, schema):
    """The pure half of the service's promise: any JSON value decodes to a request or
    to one SchemaError that names a field (never another exception)."""
    if schema and isinstance(body, dict):
        body = {**body, "schema": "servotwin.tune-request/1"}
    try:
        payload = json.dumps(body, allow_nan=True).encode()
    except (ValueError, RecursionError):
        return
    try:
        TuneRequest.decode(payload)
    except SchemaError as err:
        assert isinstance(err.field, str) and err.field
        assert not re.search(r"must be in \[[^\]]*None", str(err))
