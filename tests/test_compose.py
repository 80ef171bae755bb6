"""docker-compose.yml without a Docker engine: each service's command runs as a local
process (the router replaced by an embedded one with the same router.json5, on a free
port), and an authenticated operator's remote ``tune`` commissions the lens drive."""
import json
import queue
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
import zenoh

from drive_emulator.node.store import decode_store
from drive_emulator.testing import free_port, free_udp_bus, wait_until
from tuner.service.zconfig import ZenohSettings

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]
USERS = dict(line.split(":", 1) for line in (ROOT / "deploy/zenoh/users.txt").read_text().split())
BIN = Path(sys.executable).parent


def localize(command, **values):
    """The compose command with the executable from this venv and ``--flag value``
    pairs replaced (flag names with '_' for '-')."""
    cmd = [str(BIN / command[0])] + [str(c) for c in command[1:]]
    for flag, value in values.items():
        opt = "--" + flag.replace("_", "-")
        assert opt in cmd, f"{opt} not in the compose command {command}"
        cmd[cmd.index(opt) + 1] = str(value)
    return cmd


SITE_B = ("zenoh-b", "drives-b", "tuner-b")


def test_compose_file_describes_the_deployment():
    assert set(SERVICES) == {"zenoh", "drives", "tuner", *SITE_B}
    assert all("profiles" not in SERVICES[s] for s in ("zenoh", "drives", "tuner"))
    z = SERVICES["zenoh"]
    assert z["image"].startswith("eclipse/zenoh")
    assert "./deploy/zenoh:/etc/zenoh:ro" in z["volumes"]
    assert z["command"] == ["-c", "/etc/zenoh/router.json5"]
    d = SERVICES["drives"]["command"]
    assert "./deploy/drives.json:/etc/servotwin/drives.json:ro" in SERVICES["drives"]["volumes"]
    assert d[d.index("--config") + 1] == "/etc/servotwin/drives.json"
    nodes = json.loads((ROOT / "deploy" / "drives.json").read_text())["nodes"]
    assert [(n["plant"], n["structure"]) for n in nodes] == [
        ("lens", "lpp"), ("arm", "pid"), ("paddle", "sac")]
    assert nodes[2]["minor_pd"] is True
    t = SERVICES["tuner"]["command"]
    # passwords come from files: none on a command line (visible in ps)
    for s in SERVICES.values():
        assert "--zenoh-password" not in s.get("command", [])
    assert t[t.index("--zenoh-password-file") + 1] == "/run/secrets/zenoh_password"
    assert SERVICES["tuner"]["secrets"] == ["zenoh_password"]
    secret = ROOT / COMPOSE["secrets"]["zenoh_password"]["file"]
    assert secret.read_text().strip() == USERS["tuner"]
    for cmd in (d, t):
        assert cmd[cmd.index("--interface") + 1] == "udp_multicast"
    assert d[d.index("--channel") + 1] == t[t.index("--channel") + 1]
    assert d[d.index("--port") + 1] == t[t.index("--port") + 1]
    assert t[t.index("--connect") + 1] == "tcp/zenoh:7447"
    assert t[t.index("--zenoh-user") + 1] == "tuner"
    assert "--enable-remote-tuning" in t
    assert SERVICES["tuner"]["image"] == SERVICES["drives"]["image"]
    docker = (ROOT / "Dockerfile").read_text()
    for pkg in ("protocol", "drive_emulator", "tuner"):
        assert f"COPY {pkg} " in docker and (ROOT / pkg).is_dir()


def test_the_second_site_is_a_profile_of_its_own():
    """zenoh-b, drives-b, tuner-b: profile two-sites; site B's router file connects to
    site A's router service; site B's bus is its own (group, port, network, bus name)."""
    from tuner.service.zconfig import endpoints_of, router_config

    for s in SITE_B:
        assert SERVICES[s]["profiles"] == ["two-sites"]
        assert "--zenoh-password" not in SERVICES[s].get("command", [])
    zb = SERVICES["zenoh-b"]
    assert zb["image"] == SERVICES["zenoh"]["image"] and zb["command"] == ["-c",
                                                                         "/etc/zenoh/router.json5"]
    assert "./deploy/zenoh/site-b:/etc/zenoh:ro" in zb["volumes"]
    assert zb["working_dir"] == "/etc/zenoh" and set(zb["networks"]) == {"servo", "servo-b"}
    cfg = router_config(ROOT / "deploy/zenoh/site-b/router.json5")
    assert endpoints_of(cfg, "connect") == ["tcp/zenoh:7447"]
    assert endpoints_of(cfg, "listen") == ["tcp/0.0.0.0:7447"]
    d, t = SERVICES["drives-b"]["command"], SERVICES["tuner-b"]["command"]
    a = SERVICES["drives"]["command"]
    for flag in ("--channel", "--port"):
        assert d[d.index(flag) + 1] == t[t.index(flag) + 1] != a[a.index(flag) + 1]
    assert t[t.index("--bus-name") + 1] == "siteb"
    assert t[t.index("--connect") + 1] == "tcp/zenoh-b:7447"
    assert t[t.index("--zenoh-password-file") + 1] == "/run/secrets/zenoh_password_b"
    assert SERVICES["tuner-b"]["secrets"] == ["zenoh_password_b"]
    users_b = dict(line.split(":", 1) for line in
                   (ROOT / "deploy/zenoh/site-b/users.txt").read_text().split())
    secret = ROOT / COMPOSE["secrets"]["zenoh_password_b"]["file"]
    assert secret.read_text().strip() == users_b["tuner"]
    for s in ("drives-b", "tuner-b"):
        assert SERVICES[s]["networks"] == ["servo-b"]


def start(cmd):
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: lines.put(p.stdout.readline()), daemon=True).start()
    try:
        line = lines.get(timeout=30)
    except queue.Empty:
        p.kill()
        raise AssertionError(f"{cmd[0]} not ready: {p.stderr.read()}")
    assert line, p.stderr.read()
    assert json.loads(line)["event"] == "ready"
    return p


def stop(p):
    """SIGTERM (SIGKILL after 10 s); what the process said on stderr, for the report."""
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    p.stdout.close()
    err = p.stderr.read()
    p.stderr.close()
    return err


@pytest.mark.timeout(120)
def test_compose_services_run_locally_and_an_operator_tunes_the_lens(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg = zenoh.Config.from_file(str(ROOT / "deploy/zenoh/router.json5"))
    cfg.insert_json5("listen/endpoints", json.dumps([ep]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file",
                     json.dumps(str(ROOT / "deploy/zenoh/users.txt")))
    router = zenoh.open(cfg)
    group, udp_port = free_udp_bus()
    procs = []
    operator = None
    try:
        procs.append(start(localize(SERVICES["drives"]["command"], channel=group,
                                    port=udp_port,
                                    store=tmp_path / "drive-{node}.json",
                                    config=ROOT / "deploy" / "drives.json")))
        secret = ROOT / COMPOSE["secrets"]["zenoh_password"]["file"]
        procs.append(start(localize(SERVICES["tuner"]["command"], channel=group,
                                    port=udp_port, connect=ep, zenoh_password_file=secret)))
        operator = zenoh.open(ZenohSettings(mode="client", connect=(ep,), listen=(),
                                            user="operator",
                                            password=USERS["operator"]).to_config())
        alive = lambda: {str(r.ok.key_expr) for r in operator.liveliness().get(  # noqa: E731
            "servo/@v1/*/alive", timeout=1.0) if r.ok is not None}
        assert wait_until(lambda: alive() >= {f"servo/@v1/udp-{n}/alive" for n in (5, 6, 7)},
                          20, 0.2), alive()
        req = {"schema": "servotwin.tune-request/1", "method": "lpp-pzc",
               "model": "declared"}
        replies = list(operator.get("servo/@v1/udp-5/tune?wait=1", payload=json.dumps(req).encode(),
                                    timeout=90))
        assert len(replies) == 1 and replies[0].ok is not None, \
            replies and replies[0].err.payload.to_bytes()
        body = json.loads(replies[0].ok.payload.to_bytes())
        res = body["result"]
        assert res is not None, body                      # a failed job: its reason
        assert res["verified"] is True and res["status"] == "accepted", res["reason"]
        assert res["stored"] is True
        # 0x1010 'save' wrote the lens drive's store file (the compose volume)
        stored = decode_store((tmp_path / "drive-5.json").read_bytes())
        assert stored["controller"]["set_id"] == res["committed"]["set_id"]
        # the monitoring user watches the lens (telemetry and state, read only)
        w = subprocess.run([str(BIN / "tuner"), "watch", "udp-5", "--connect", ep,
                            "--zenoh-user", "monitor", "--zenoh-password", USERS["monitor"],
                            "--duration", "1.5", "--json"], capture_output=True, text=True,
                           timeout=60)
        assert w.returncode == 0, w.stderr
        seen = json.loads(w.stdout)
        assert seen["alive"] is True and seen["samples"] > 0 and seen["lost_samples"] == 0
    finally:
        if operator is not None:
            operator.close()
        errs = [stop(p) for p in reversed(procs)][::-1]
        router.close()
    assert procs[1].returncode == 0 and procs[0].returncode == 0, errs


def open_site_a_router():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg = zenoh.Config.from_file(str(ROOT / "deploy/zenoh/router.json5"))
    cfg.insert_json5("listen/endpoints", json.dumps([ep]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file",
                     json.dumps(str(ROOT / "deploy/zenoh/users.txt")))
    return zenoh.open(cfg), ep


@pytest.mark.timeout(180)
def test_compose_two_sites_run_locally_and_each_site_sees_the_other(tmp_path):
    """The two-sites profile as local processes: site A (its router embedded, as above),
    zenoh-b as ``tuner router`` with the file the compose service mounts, drives-b and
    tuner-b; a client of router A lists and queries site B's drive, a client of router
    B lists site A's drives."""
    router, ep_a = open_site_a_router()
    ep_b = f"tcp/127.0.0.1:{free_port()}"
    (ga, pa), (gb, pb) = free_udp_bus(), free_udp_bus()
    procs = []
    sessions = []
    users_b = dict(line.split(":", 1) for line in
                   (ROOT / "deploy/zenoh/site-b/users.txt").read_text().split())
    try:
        procs.append(start(localize(SERVICES["drives"]["command"], channel=ga, port=pa,
                                    store=tmp_path / "drive-{node}.json",
                                    config=ROOT / "deploy" / "drives.json")))
        procs.append(start(localize(SERVICES["tuner"]["command"], channel=ga, port=pa,
                                    connect=ep_a, zenoh_password_file=ROOT / COMPOSE[
                                        "secrets"]["zenoh_password"]["file"])))
        # zenoh-b: zenohd -c /etc/zenoh/router.json5 with ./deploy/zenoh/site-b mounted
        # there; the same file through tuner router, endpoints on loopback
        host_dir = SERVICES["zenoh-b"]["volumes"][0].split(":")[0]
        cfg_file = ROOT / host_dir / Path(SERVICES["zenoh-b"]["command"][1]).name
        procs.append(start([str(BIN / "tuner"), "router", "--config", str(cfg_file),
                            "--listen", ep_b, "--connect", ep_a]))
        procs.append(start(localize(SERVICES["drives-b"]["command"], channel=gb, port=pb)))
        procs.append(start(localize(SERVICES["tuner-b"]["command"], channel=gb, port=pb,
                                    connect=ep_b, zenoh_password_file=ROOT / COMPOSE[
                                        "secrets"]["zenoh_password_b"]["file"])))

        def client(ep, user, users):
            s = zenoh.open(ZenohSettings(mode="client", connect=(ep,), listen=(), user=user,
                                         password=users[user]).to_config())
            sessions.append(s)
            return s

        mon_a, mon_b = client(ep_a, "monitor", USERS), client(ep_b, "monitor", users_b)

        def alive(s):
            return {str(r.ok.key_expr) for r in s.liveliness().get("servo/@v1/*/alive",
                                                                   timeout=1.0)
                    if r.ok is not None}

        every = {f"servo/@v1/udp-{n}/alive" for n in (5, 6, 7)} | {"servo/@v1/siteb-5/alive"}
        assert wait_until(lambda: alive(mon_a) >= every, 40, 0.2), alive(mon_a)
        assert wait_until(lambda: alive(mon_b) >= every, 20, 0.2), alive(mon_b)
        params = [json.loads(r.ok.payload.to_bytes())
                  for r in mon_a.get("servo/@v1/siteb-5/params", timeout=20)
                  if r.ok is not None]
        assert len(params) == 1 and params[0]["service"]["bus"] == "siteb"
    finally:
        for s in sessions:
            s.close()
        errs = [stop(p) for p in reversed(procs)][::-1]
        router.close()
    assert all(p.returncode == 0 for p in procs), errs
