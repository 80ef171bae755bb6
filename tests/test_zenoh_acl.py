"""The shipped deployment's Zenoh access control, on a real router on loopback.

Only the authenticated operator reaches ``tune``; the monitor reads telemetry and params;
nobody but the service publishes into a drive's keys; no credentials, no connection.
"""
import json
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


# ------------------------------------------------------------------ two sites
SITE_B = DEPLOY / "site-b"
USERS_B = dict(line.split(":", 1) for line in (SITE_B / "users.txt").read_text().split())


def _client(ep, user, password, zid=None):
    s = ZenohSettings(mode="client", connect=(ep,), listen=(), user=user, password=password)
    cfg = s.to_config()
    if zid is not None:
        cfg.insert_json5("id", f'"{zid}"')
    return zenoh.open(cfg)


@pytest.fixture
def two_sites():
    """Both shipped router files on loopback, B connected to A (as ``tuner router``
    opens them), a stand-in service on each site (user ``tuner``) with a ``tune`` and a
    ``params`` queryable, a liveliness token and a subscriber on everything."""
    from tuner.service.zconfig import router_config

    pa, pb = free_port(), free_port()
    ea, eb = f"tcp/127.0.0.1:{pa}", f"tcp/127.0.0.1:{pb}"
    ra = zenoh.open(router_config(DEPLOY / "router.json5", [ea]))
    rb = zenoh.open(router_config(SITE_B / "router.json5", [eb], [ea]))
    sessions = []

    def client(site, user, zid=None):
        ep, users = (ea, USERS) if site == "a" else (eb, USERS_B)
        c = _client(ep, user, users[user], zid)
        sessions.append(c)
        return c

    seen = {"a": [], "b": []}
    for site, drive in (("a", "udp-5"), ("b", "siteb-5")):
        svc = client(site, "tuner")
        svc.declare_queryable(key(drive, "tune"),
                              lambda q, d=drive: q.reply(q.key_expr, f"tuned {d}".encode()))
        svc.declare_queryable(key(drive, "params"), lambda q: q.reply(q.key_expr, b"{}"))
        sessions.append(svc.liveliness().declare_token(key(drive, "alive")))
        svc.declare_subscriber("servo/@v1/**",
                               lambda s, site=site: seen[site].append(s.payload.to_bytes()))
    yield client, seen
    for s in reversed(sessions):
        (s.close if isinstance(s, zenoh.Session) else s.undeclare)()
    rb.close()
    ra.close()


def alive(session):
    return {str(r.ok.key_expr) for r in session.liveliness().get("servo/@v1/*/alive",
                                                                 timeout=2.0)
            if r.ok is not None}


def test_each_site_reaches_the_other_sites_drives_under_both_acls(two_sites):
    client, seen = two_sites
    op_a, mon_a, op_b = client("a", "operator"), client("a", "monitor"), client("b", "operator")
    both = {key("udp-5", "alive"), key("siteb-5", "alive")}
    for s in (op_a, mon_a, op_b):
        assert wait_until(lambda s=s: alive(s) == both, 10, 0.2), alive(s)
    assert replies(op_a, key("siteb-5", "tune")) == [b"tuned siteb-5"]
    assert replies(op_b, key("udp-5", "tune")) == [b"tuned udp-5"]
    # router A's ACL stops its monitor's query; it may still read B's params
    assert replies(mon_a, key("siteb-5", "tune")) == []
    assert replies(mon_a, key("siteb-5", "params")) == [b"{}"]
    # a site's own tuner login does not speak for the other site's drives, nor do users
    tuner_a = client("a", "tuner")
    for s in (tuner_a, op_a):
        s.put(key("siteb-5", "telemetry"), b"forged")
        s.put(key("udp-5", "telemetry"), b"forged-here" if s is op_a else b"ok")
    assert replies(op_a, key("siteb-5", "tune")) == [b"tuned siteb-5"]   # a barrier
    assert wait_until(lambda: b"ok" in seen["a"], 5)
    assert b"forged" not in seen["b"] and b"forged-here" not in seen["a"]


def test_the_link_from_the_other_router_is_held_to_its_sites_drives(monkeypatch):
    """Router B's ACL on its own: B connects to a permissive router with site A's id
    (site A's logins, no ACL at all). What comes over that link may ask (query, subscribe) but
    may speak only for site A's drives: forged telemetry and a token for a site B drive
    are dropped by router B; a monitor login spoofing site A's id stays a monitor."""
    from tuner.service.zconfig import router_config

    pa, pb = free_port(), free_port()
    ea, eb = f"tcp/127.0.0.1:{pa}", f"tcp/127.0.0.1:{pb}"
    cfg = ZenohSettings(mode="router", listen=(ea,)).to_config()
    cfg.insert_json5("id", '"a1a1a1a1a1a1a1a1"')
    cfg.insert_json5("transport/auth/usrpwd", json.dumps(
        {"user": "router", "password": "-", "dictionary_file": str(DEPLOY / "users.txt")}))
    ra = zenoh.open(cfg)
    rb = zenoh.open(router_config(SITE_B / "router.json5", [eb], [ea]))
    svc = _client(eb, "tuner", USERS_B["tuner"])
    got = []
    svc.declare_subscriber("servo/@v1/**", lambda s: got.append(s.payload.to_bytes()))
    svc.declare_queryable(key("siteb-5", "tune"), lambda q: q.reply(q.key_expr, b"tuned"))
    anyone = _client(ea, "monitor", USERS["monitor"])     # no ACL at A': anything goes
    mon = _client(eb, "monitor", USERS_B["monitor"])
    try:
        assert wait_until(lambda: replies(anyone, key("siteb-5", "tune")) == [b"tuned"], 10)
        forged = anyone.liveliness().declare_token(key("siteb-9", "alive"))
        legit = anyone.liveliness().declare_token(key("udp-9", "alive"))   # a barrier
        anyone.put(key("siteb-5", "telemetry"), b"forged")
        anyone.put(key("udp-5", "telemetry"), b"site-a")
        assert wait_until(lambda: b"site-a" in got, 5)
        assert b"forged" not in got
        assert wait_until(lambda: key("udp-9", "alive") in alive(mon), 5)
        assert key("siteb-9", "alive") not in alive(mon)
        forged.undeclare()
        legit.undeclare()
        # a monitor login with site A's id (site A is up: the id is taken) is refused;
        # a session can never borrow the link's rights while it runs
        with pytest.raises(zenoh.ZError):
            _client(eb, "monitor", USERS_B["monitor"], zid="a1a1a1a1a1a1a1a1")
    finally:
        for s in (mon, anyone, svc, rb, ra):
            s.close()
