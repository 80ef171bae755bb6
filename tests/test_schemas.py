import json

import pytest
from hypothesis import given, settings, strategies as st

from protocol.schemas import (DriveEvent, DriveState, SchemaError, TelemetryBatch,
                              TuneRequest, error_reply)

floats = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(0, 20), seq=st.integers(0, 2**40), data=st.data())
def test_telemetry_round_trip_json_and_cbor(n, seq, data):
    col = st.lists(floats, min_size=n, max_size=n)
    b = TelemetryBatch(drive="can0-5", seq=seq, first_sample=seq * n, t0=0.5, dt=1e-3,
                       position=tuple(data.draw(col)), following_error=tuple(data.draw(col)),
                       torque=tuple(data.draw(col)),
                       statusword=tuple(data.draw(st.lists(st.integers(0, 0xFFFF),
                                                           min_size=n, max_size=n))))
    assert TelemetryBatch.decode(json.dumps(b.to_dict()).encode()) == b
    assert TelemetryBatch.decode(b.to_cbor(), "cbor") == b


def test_telemetry_rejects_ragged_and_foreign():
    with pytest.raises(SchemaError, match="torque"):
        TelemetryBatch("d-1", 0, 0, 0.0, 1e-3, (1.0,), (0.0,), (), (0,))
    with pytest.raises(SchemaError, match="schema"):
        TelemetryBatch.decode(b'{"schema": "other/1"}')
    with pytest.raises(SchemaError, match="CBOR"):
        TelemetryBatch.decode(b"\x83\x01", "cbor")


def test_state_and_event_round_trip():
    s = DriveState("can0-5", "OPERATIONAL", "OPERATION ENABLED", 1, 3, "0xDEADBEEF", 1.5)
    assert DriveState.from_dict(json.loads(json.dumps(s.to_dict()))) == s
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
    ({"verify": {"max_overshoot_pct": -1}}, "max_overshoot_pct"),
    ({"verify": {"bogus": 1}}, "verify.bogus"), ({"extra": 1}, "extra"),
    ({"model": {"name": "x"}}, "model"), ({"store": "yes"}, "store"),
    ({"square": {"amplitude": 0}}, "square.amplitude"), ({"square": 3}, "square"),
    ({"square": {"half_periods": 0}}, "half_periods"),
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
