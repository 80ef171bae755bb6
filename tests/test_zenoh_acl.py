"""The shipped deployment's Zenoh access control, on a real router on loopback.

Only the authenticated operator reaches ``tune``; the monitor reads telemetry and params;
nobody but the service publishes into a drive's keys; no credentials, no connection.
"""
from pathlib import Path

import pytest
import zenoh

from drive_emulator.testing import free_port, wait_until
from protocol.keys import key
from tuner.service import ZenohSettings

pytestmark = pytest.mark.zenoh

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
USERS = dict(line.split(":", 1) for line in (DEPLOY / "users.txt").read_text().split())


@pytest.fixture
def deployment(monkeypatch):
    monkeypatch.chdir(DEPLOY)  # the router config names users.txt relative to itself
    port = free_port()
    cfg = zenoh.Config.from_file(str(DEPLOY / "router.json5"))
    cfg.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    router = zenoh.open(cfg)
    ep = f"tcp/127.0.0.1:{port}"

    def client(user):
        s = ZenohSettings(mode="client", connect=(ep,), listen=(), user=user,
                          password=USERS.get(user) if user else None)
        return zenoh.open(s.to_config())

    service = client("tuner")
    drive = "can0-5"
    service.declare_queryable(key(drive, "tune"),
                              lambda q: q.reply(q.key_expr, b'{"status": "tuned"}'))
    service.declare_queryable(key(drive, "params"), lambda q: q.reply(q.key_expr, b"{}"))
    seen = []
    service.declare_subscriber("servo/@v1/**", lambda s: seen.append(s.payload.to_bytes()))
    sessions = [service]

    def make(user):
        c = client(user)
        sessions.append(c)
        return c

    yield ep, make, service, seen, drive
    for s in sessions:
        s.close()
    router.close()


def replies(session, k):
    return [r.ok.payload.to_bytes() for r in session.get(k, timeout=2.0) if r.ok is not None]


def test_operator_tunes_monitor_does_not(deployment):
    ep, make, service, seen, drive = deployment
    op, mon = make("operator"), make("monitor")
    assert wait_until(lambda: replies(op, key(drive, "tune")) == [b'{"status": "tuned"}'])
    assert replies(mon, key(drive, "tune")) == []
    assert replies(mon, key(drive, "params")) == [b"{}"]


def test_monitor_reads_telemetry_but_cannot_publish(deployment):
    ep, make, service, seen, drive = deployment
    mon = make("monitor")
    got = []
    mon.declare_subscriber(key(drive, "telemetry"), lambda s: got.append(s.payload.to_bytes()))
    assert wait_until(lambda: (service.put(key(drive, "telemetry"), b"t") or True) and b"t" in got)
    seen.clear()
    mon.put(key(drive, "telemetry"), b"forged")
    mon.put(key(drive, "tune"), b"forged")
    # a barrier instead of a wait: the monitor's query follows its puts through the same
    # router to the same service session, so a forwarded put would be seen before the
    # query is answered
    assert replies(mon, key(drive, "params")) == [b"{}"]
    assert b"forged" not in seen


def test_no_credentials_no_session(deployment):
    ep, make, *_ = deployment
    with pytest.raises(zenoh.ZError):
        make(None)


def test_monitor_subscribes_the_whole_tree_and_gets_what_it_may_read(deployment):
    """``servo/@v1/**`` from the monitor: telemetry, state, events and job records come
    in; a key outside what it may read (here one the service alone may use) does not."""
    ep, make, service, seen, drive = deployment
    mon = make("monitor")
    got = []
    mon.declare_subscriber("servo/@v1/**", lambda s: got.append(str(s.key_expr)))
    readable = [key(drive, t) for t in ("telemetry", "state", "events")] + \
        [f"servo/@v1/{drive}/jobs/j1"]

    def delivered():
        for k in readable:
            service.put(k, b"x")
        return set(readable) <= set(got)

    assert wait_until(delivered, 10, 0.2), got
    service.put(f"servo/@v1/{drive}/private", b"x")
    for k in readable:                     # a barrier: these follow the private one
        service.put(k, b"y")
    n = len(got)
    assert wait_until(lambda: len(got) >= n + len(readable) - 1, 5, 0.05)
    assert replies(mon, key(drive, "params")) == [b"{}"]
    assert f"servo/@v1/{drive}/private" not in got
