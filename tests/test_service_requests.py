"""Every ``tune`` query gets exactly one well-formed reply, whatever its payload: arbitrary
JSON (hypothesis), bombs (deep nesting, huge models), the bounds named in the reply."""
import json

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from protocol.schemas import JobRecord

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=30),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=16), inner,
                                                                max_size=6),
    max_leaves=60)
fields = st.sampled_from(["method", "model", "tau", "radius", "verify", "store", "square",
                          "schema", "name", "Ts", "num", "den", "A", "B", "C"])
requests = st.one_of(
    json_values,
    st.dictionaries(fields, json_values, max_size=7),
    st.dictionaries(fields, json_values, max_size=7).map(
        lambda d: {**d, "schema": "servotwin.tune-request/1"}),
    st.dictionaries(fields, json_values, max_size=5).map(
        lambda d: {"schema": "servotwin.tune-request/1",
                   "model": {**d, "schema": "servotwin.plant/1"}}),
    st.integers(1, 3000).map(lambda n: "[" * n + "]" * n),
)

SEEN = {"examples": 0, "errors": 0, "jobs": 0}


def one_reply(zsession, payload):
    replies = list(zsession.get("servo/@v1/virtual-5/tune", payload=payload, timeout=15))
    assert len(replies) == 1, f"{len(replies)} replies to {payload[:80]!r}"
    r = replies[0]
    if r.ok is not None:
        rec = JobRecord.decode(r.ok.payload.to_bytes())
        assert rec.state == "started" and rec.drive == "virtual-5"
        return "job"
    err = json.loads(r.err.payload.to_bytes())
    assert err["schema"] == "servotwin.error/1" and isinstance(err["error"], str)
    assert err["field"] is None or isinstance(err["field"], str)
    return "error"


@pytest.mark.timeout(300)
@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(body=requests)
def test_arbitrary_json_at_tune_gets_one_well_formed_reply(servotwin_stack, body):
    st_ = servotwin_stack
    payload = body.encode() if isinstance(body, str) else \
        json.dumps(body, allow_nan=True).encode()
    kind = one_reply(st_.zenoh, payload)
    SEEN["examples"] += 1
    SEEN["errors" if kind == "error" else "jobs"] += 1
    assert st_.service.loop.error is None                 # the service keeps running


def test_report_the_examples_run():
    print(f"\nhypothesis at tune: {SEEN['examples']} examples, {SEEN['errors']} error "
          f"replies, {SEEN['jobs']} jobs started")


def test_bombs_are_refused_naming_the_limit(servotwin_stack):
    z = servotwin_stack.zenoh
    deep = b"[" * 2000 + b"]" * 2000
    huge = json.dumps({"schema": "servotwin.tune-request/1",
                       "model": {"schema": "servotwin.plant/1", "name": "x", "Ts": 1e-4,
                                 "num": [1.0], "den": [1.0] * 60000}}).encode()
    order = json.dumps({"schema": "servotwin.tune-request/1",
                        "model": {"schema": "servotwin.plant/1", "name": "x", "Ts": 1e-4,
                                  "num": [1.0], "den": [1.0] * 25}}).encode()
    for payload, words in ((deep, "at most 8"), (huge, "at most 65536"),
                           (order, "order 24 exceeds the limit 20")):
        (r,) = list(z.get("servo/@v1/virtual-5/tune", payload=payload, timeout=10))
        err = json.loads(r.err.payload.to_bytes())
        assert words in err["error"], err
    assert servotwin_stack.service.jobs.running("virtual-5") is None
