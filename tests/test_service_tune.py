"""The ``tune`` and ``params`` queryables: a remote tune of the lens drive from a separate
Zenoh client process, refusals with clear replies, and a service that keeps running."""
import json
import subprocess
import sys
import threading

import pytest

from drive_emulator.testing import wait_until
from protocol.schemas import SchemaError, TuneRequest, VerifyThresholds
from tuner.service.backend import options_from_request

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]

CLIENT = r"""
import json, sys, zenoh
from tuner.service.zconfig import ZenohSettings
ep, k, body = sys.argv[1], sys.argv[2], sys.argv[3]
s = zenoh.open(ZenohSettings(mode="client", connect=(ep,), listen=()).to_config())
out = []
for r in s.get(k, payload=body.encode(), timeout=120):
    if r.ok is not None:
        out.append({"ok": True, "body": json.loads(r.ok.payload.to_bytes())})
    else:
        out.append({"ok": False, "body": json.loads(r.err.payload.to_bytes())})
print(json.dumps(out))
s.close()
"""


def remote_get(endpoint, key_expr, body):
    p = subprocess.run([sys.executable, "-c", CLIENT, endpoint, key_expr, json.dumps(body)],
                       capture_output=True, text=True, timeout=150)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


REQ = {"schema": "servotwin.tune-request/1", "method": "lpp-pzc", "model": "declared"}


@pytest.mark.timeout(120)
def test_remote_tune_of_the_lens_returns_a_verified_result(servotwin_stack):
    st = servotwin_stack
    progress = []
    st.zenoh.declare_subscriber("servo/@v1/virtual-5/jobs/*",
                                lambda s: progress.append(json.loads(s.payload.to_bytes())))
    events = []
    st.zenoh.declare_subscriber("servo/@v1/virtual-5/events",
                                lambda s: events.append(json.loads(s.payload.to_bytes())))
    before = st.get_json("virtual-5", "params")
    assert before["ok"] and before["active_set"]["id"] == 0

    (reply,) = remote_get(st.router.endpoint, "servo/@v1/virtual-5/tune?wait=1", REQ)
    assert reply["ok"], reply
    body = reply["body"]
    assert body["schema"] == "servotwin.job/2" and body["drive"] == "virtual-5"
    assert body["final"] and body["state"] == "accepted"
    res = body["result"]
    assert res["verified"] is True and res["status"] == "accepted", res["reason"]
    assert res["stored"] is True and res["method"] == "lpp-pzc"
    assert all(c["passed"] for c in res["checks"])
    # progress went out under jobs/<id>, from started to the one final record
    job = body["job"]
    assert wait_until(lambda: progress and progress[-1]["final"], 5)
    states = [p["state"] for p in progress if p["job"] == job]
    assert states[0] == "started" and states[-1] == "accepted"
    assert sum(p["final"] for p in progress) == 1
    assert {p["step"] for p in progress} >= {"discover", "design", "write", "verify"}
    fr = [p["fraction"] for p in progress if p["fraction"] is not None]
    assert fr == sorted(fr) and fr[-1] == 1.0
    # ... and while a step runs: its waits for cycles, piece by piece (a bar moves)
    running = [p for p in progress if p["job"] == job and p["state"] == "running"]
    verify = [p for p in running if p["step"] == "verify" and "cycles" in p["message"]]
    assert len(verify) >= 2, [p["message"] for p in running]
    vf = [p["fraction"] for p in verify]
    assert vf[0] < vf[-1] and vf == sorted(vf)
    assert verify[0]["sim_s"] < verify[-1]["sim_s"] <= body["sim_s"] + 1e-9
    assert progress.index(verify[-1]) < len(progress) - 1     # before the final record
    assert wait_until(lambda: {"commit", "store"} <= {e["kind"] for e in events}, 5)
    finals = [e for e in events if e["kind"] == "job"]
    assert len(finals) == 1 and finals[0]["detail"]["outcome"] == "accepted"
    # the drive now runs the committed set: params and state say so
    after = st.get_json("virtual-5", "params")
    committed = res["committed"]
    assert after["active_set"]["id"] == committed["set_id"] >= 1
    assert after["active_set"]["crc_ok"]
    assert after["active_set"]["crc32"] == committed["crc32"]
    assert list(after["active_set"]["params"]["values"].values()) == pytest.approx(
        committed["values"])
    assert wait_until(lambda: st.service.monitor.state(5).active_set_id == committed["set_id"],
                      5)


@pytest.mark.parametrize("body, field", [
    ("not json", "<payload>"),
    ({"method": "lpp-pzc"}, "schema"),
    ({**REQ, "method": "magic"}, "method"),
    ({**REQ, "radius": 2}, "radius"),
    ({**REQ, "tau": -1}, "tau"),
    ({**REQ, "speed": 3}, "speed"),
    ({**REQ, "verify": {"max_overshoot_pct": "x"}}, "verify.max_overshoot_pct"),
    ("[" * 2000 + "]" * 2000, "<payload>"),
    ({**REQ, "model": {"schema": "servotwin.plant/1", "name": "x", "Ts": 1e-4,
                       "num": [1.0], "den": [1.0] * 60000}}, "<payload>"),
    ({**REQ, "model": {"schema": "servotwin.plant/1", "name": "x", "Ts": 1e-4,
                       "num": [1.0], "den": [1.0] * 40}}, "model.den"),
    ({**REQ, "model": {"schema": "servotwin.plant/1", "name": "x"}}, "model"),
])
def test_malformed_requests_get_an_error_naming_the_field(servotwin_stack, body, field):
    st = servotwin_stack
    payload = body.encode() if isinstance(body, str) else json.dumps(body).encode()
    (r,) = list(st.zenoh.get("servo/@v1/virtual-5/tune", payload=payload, timeout=10))
    assert r.ok is None
    err = json.loads(r.err.payload.to_bytes())
    assert err["schema"] == "servotwin.error/1"
    assert err["field"] == field and field in err["error"]
    assert st.service.jobs.running("virtual-5") is None


def test_second_request_for_a_drive_being_tuned_is_refused(servotwin_stack):
    st = servotwin_stack
    accepted = threading.Event()
    st.zenoh.declare_subscriber(
        "servo/@v1/virtual-5/jobs/*",
        lambda s: accepted.set() if b'"started"' in s.payload.to_bytes() else None)
    first = {}
    t = threading.Thread(target=lambda: first.update(st.tune("virtual-5", {
        "method": "lpp-pzc", "model": "declared", "store": False})))
    t.start()
    assert accepted.wait(10)
    second = st.tune("virtual-5", {"method": "lpp-pzc"}, timeout=10)
    t.join(120)
    assert second["ok"] is False and second["field"] is None
    assert "is being tuned by job" in second["error"]
    assert first["ok"] and first["result"]["verified"]
    # the drive is free again: params answer, telemetry flows (the service kept running)
    assert st.get_json("virtual-5", "params")["ok"]
    assert st.next_telemetry("virtual-5").drive == "virtual-5"


def test_remote_tuning_is_off_unless_enabled(servotwin_virtual_drives, servotwin_service,
                                            servotwin_zenoh):
    drives = servotwin_virtual_drives("5:lens")
    svc = servotwin_service(drives.bus_config, remote_tuning=False)
    client = servotwin_zenoh()
    assert wait_until(lambda: "virtual-5" in {
        str(r.ok.key_expr).split("/")[2]
        for r in client.liveliness().get("servo/@v1/*/alive", timeout=1) if r.ok}, 10)
    (r,) = list(client.get("servo/@v1/virtual-5/tune", payload=json.dumps(REQ).encode(),
                           timeout=10))
    err = json.loads(r.err.payload.to_bytes())
    assert "remote tuning is disabled" in err["error"]
    assert "--enable-remote-tuning" in err["error"]
    # nothing was written: discovery reads the drive's own (empty) set
    assert wait_until(lambda: svc.monitor.state(5).active_set_id == 0, 5)


def test_request_maps_onto_the_commissioning_options():
    req = TuneRequest.from_dict({**REQ, "tau": 0.006, "store": False,
                                 "verify": {"max_overshoot_pct": 2.0},
                                 "constraints": {"min_pm_deg": 50, "max_ms": 1.5}})
    o = options_from_request(req)
    assert (o.method, o.model, o.tau, o.radius, o.store) == ("lpp-pzc", "declared", 0.006,
                                                             None, False)
    assert o.verify == VerifyThresholds(max_overshoot_pct=2.0)
    assert o.constraints.as_dict() == {"min_gm_db": 10.0, "min_pm_deg": 50.0, "max_ms": 1.5,
                                       "min_delay_margin": 3.0}
    assert options_from_request(TuneRequest.from_dict({**REQ, "radius": 0.8})).radius == 0.8
    for bad, field in (({"tau": 0.006, "radius": 0.8}, "radius"),
                       ({"constraints": {"max_ms": 0.9}}, "max_ms"),
                       ({"constraints": {"min_gm": 10}}, "constraints.min_gm")):
        with pytest.raises(SchemaError) as ei:
            TuneRequest.from_dict({**REQ, **bad})
        assert field in str(ei.value)
    from protocol.catalog import get_model

    inline = TuneRequest.from_dict({**REQ, "model": get_model("lens").to_dict()})
    assert options_from_request(inline).model == get_model("lens")


def test_failed_verification_rolls_back_and_says_so(servotwin_stack):
    st = servotwin_stack
    events = []
    st.zenoh.declare_subscriber("servo/@v1/virtual-5/events",
                                lambda s: events.append(json.loads(s.payload.to_bytes())))
    first = st.tune("virtual-5", {"method": "lpp-pzc", "model": "declared"})
    assert first["ok"] and first["result"]["verified"]
    set1 = first["result"]["committed"]
    # a second design at another tau, judged against limits no move can meet
    second = st.tune("virtual-5", {"method": "lpp-pzc", "model": "declared", "tau": 0.008,
                                   "verify": {"max_overshoot_pct": 0.0,
                                              "max_prediction_error": 0.0}})
    res = second["result"]
    assert second["ok"] and res["verified"] is False and res["status"] == "rejected"
    assert "verification failed" in res["reason"]
    assert res["active"]["crc32"] == set1["crc32"] != res["committed"]["crc32"]
    assert wait_until(lambda: "rollback" in {e["kind"] for e in events}, 5)
    params = st.get_json("virtual-5", "params")
    assert params["active_set"]["crc32"] == set1["crc32"]


def test_the_client_may_name_the_job(servotwin_stack):
    st = servotwin_stack
    progress = []
    st.zenoh.declare_subscriber("servo/@v1/virtual-5/jobs/calib_1",
                                lambda s: progress.append(json.loads(s.payload.to_bytes())))
    req = {**REQ, "store": False}
    (r,) = list(st.zenoh.get("servo/@v1/virtual-5/tune?job=calib_1;wait=1",
                             payload=json.dumps(req).encode(), timeout=60))
    body = json.loads(r.ok.payload.to_bytes())
    assert body["job"] == "calib_1" and body["result"]["verified"]
    assert body["result"]["stored"] is False
    assert wait_until(lambda: progress and progress[-1]["final"], 5)
    (bad,) = list(st.zenoh.get("servo/@v1/virtual-5/tune?job=no/slash",
                               payload=json.dumps(req).encode(), timeout=10))
    assert "job id" in json.loads(bad.err.payload.to_bytes())["error"]


@pytest.mark.timeout(240)
def test_jobs_on_three_drives_of_one_bus_run_at_once(servotwin_router, servotwin_service,
                                                     servotwin_virtual_drives, servotwin_zenoh):
    """The service's bus clock serves three jobs at once (they once clashed over their
    own SYNC handshakes); a second job on a busy drive is refused with the running
    job's id; the jobs' SYNCs are shared with telemetry (one producer)."""
    from drive_emulator.testing import Stack, free_port
    from protocol.bus import BusConfig

    channel = f"servotwin-{free_port()}"
    svc = servotwin_service(BusConfig("virtual", channel))
    drives = servotwin_virtual_drives("5:lens", "6:lens", "7:lens", channel=channel)
    st = Stack(servotwin_router, drives, svc, servotwin_zenoh())
    names = ["virtual-5", "virtual-6", "virtual-7"]
    for d in names:
        st.wait_alive(d)
    started = {d: threading.Event() for d in names}
    for d in names:
        st.zenoh.declare_subscriber(
            f"servo/@v1/{d}/jobs/*",
            lambda s, d=d: started[d].set() if b'"started"' in s.payload.to_bytes()
            else None)
    req = {**REQ, "store": False}
    finals: dict[str, dict] = {}

    def tune(d):
        (r,) = list(st.zenoh.get(f"servo/@v1/{d}/tune?job=at_once_{d[-1]};wait=1",
                                 payload=json.dumps(req).encode(), timeout=200))
        finals[d] = json.loads((r.ok or r.err).payload.to_bytes())

    threads = [threading.Thread(target=tune, args=(d,)) for d in names]
    for t in threads:
        t.start()
    assert all(e.wait(20) for e in started.values()), finals
    busy = st.tune("virtual-5", {"method": "lpp-pzc"}, timeout=10)
    assert busy["ok"] is False and "is being tuned by job at_once_5" in busy["error"]
    for t in threads:
        t.join(220)
    for d in names:
        body = finals[d]
        assert body.get("state") == "accepted", (d, body)
        assert body["result"]["verified"] is True
    # the three drives got the same design (same drive, same model) and all ran it
    assert len({tuple(finals[d]["result"]["committed"]["values"]) for d in names}) == 1
    stats = svc.statistics()["clock"]
    assert stats["demanded"] > 0 and stats["lost_syncs"] == 0


def test_ident_query_answers_the_last_identification_and_moves(servotwin_stack):
    """``get ident`` is read only: nothing before a job; after an ``identify`` job the
    measured FRF, its coherence, the fit on the same lines, the sampled poles and zeros
    and the verification moves -- which the job record itself leaves out."""
    st = servotwin_stack
    empty = st.get_json("virtual-5", "ident")
    assert empty["ok"] and empty["schema"] == "servotwin.ident/1"
    assert empty["identification"] is None and empty["moves"] is None
    body = st.tune("virtual-5", {**REQ, "model": "identify"})
    assert body["state"] == "accepted", body["reason"]
    assert "lines" not in body["result"]                  # the job record stays small
    got = st.get_json("virtual-5", "ident")
    ident, moves = got["identification"], got["moves"]
    assert ident["job"] == body["job"] == moves["job"]
    n = len(ident["f_hz"])
    assert n > 10 and all(len(ident[k]) == n for k in ("re", "im", "coherence",
                                                        "model_re", "model_im"))
    assert ident["f_hz"] == sorted(ident["f_hz"])
    assert all(0 <= c <= 1 + 1e-9 for c in ident["coherence"])
    # the lens: one lightly damped pair inside the unit circle
    assert len(ident["poles_z"]) >= 2
    assert all(abs(complex(*p)) < 1 for p in ident["poles_z"])
    assert ident["fit"]["fit_error"] == body["result"]["identification"]["fit_error"]
    after = moves["after"]
    assert len(after["t"]) == len(after["y"]) == len(after["predicted"]) > 10
