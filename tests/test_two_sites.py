"""The README's "Two sites" block, run as written (from the repository root, on Zenoh
ports and udp_multicast groups of the test's own: nothing else is changed), with one
addition: router B reaches router A through a TCP relay (:class:`support.LinkProxy`),
so that the test can cut the link between the sites and heal it.

A client on router A lists (liveliness), watches (``tuner watch``) and tunes
(``tuner tune``) site B's drive under both routers' ACLs; site A's monitor cannot tune
it. The cut shows on both sides (the other site's ``alive`` tokens go) and heals (they
come back, telemetry flows again); the figures are printed (``pytest -s``)."""
from __future__ import annotations

import json
import os
import queue
import re
import shlex
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from drive_emulator.testing import free_port, free_udp_bus, wait_until
from support import LinkProxy
from tuner.service.zconfig import ZenohSettings

pytestmark = [pytest.mark.bus, pytest.mark.zenoh, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
USERS_A = dict(ln.split(":", 1) for ln in (ROOT / "deploy/zenoh/users.txt").read_text().split())
USERS_B = dict(ln.split(":", 1) for ln in
               (ROOT / "deploy/zenoh/site-b/users.txt").read_text().split())


def section_lines() -> list[str]:
    text = (ROOT / "README.md").read_text()
    body = text.split("## Two sites (routers meshed)", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```sh\n(.*?)```", body, re.S).group(1).splitlines()


def localize(line: str, subst: dict[str, str], proxy: str) -> tuple[dict[str, str], list[str]]:
    """(environment, argv) of a README line: ``VAR=value`` prefixes into the
    environment, the README's ports and groups replaced by the test's, router B's
    ``--connect`` through the relay."""
    argv = shlex.split(line)
    env = {}
    while "=" in argv[0] and not argv[0].startswith("-"):
        k, v = argv.pop(0).split("=", 1)
        env[k] = v
    out = []
    for i, tok in enumerate(argv):
        if argv[0] == "tuner" and argv[1] == "router" and i > 0 and argv[i - 1] == "--connect":
            out.append(proxy)
            continue
        for old, new in subst.items():
            tok = tok.replace(old, new)
        out.append(tok)
    return env, [str(BIN / out[0]), *out[1:]]


def start(env, argv, log: Path) -> subprocess.Popen:
    err = log.open("w")
    p = subprocess.Popen(argv, cwd=ROOT, env={**os.environ, **env}, stdout=subprocess.PIPE,
                         stderr=err, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: lines.put(p.stdout.readline()), daemon=True).start()
    try:
        line = lines.get(timeout=60)
    except queue.Empty:
        p.kill()
        raise AssertionError(f"{argv[:3]} not ready: {log.read_text()}")
    assert line and json.loads(line)["event"] == "ready", (line, log.read_text())
    return p


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


class Liveliness:
    """A client's view of the ``alive`` tokens, with the time of every change."""

    def __init__(self, session) -> None:
        self.events: list[tuple[float, str, bool]] = []
        self.sub = session.liveliness().declare_subscriber(
            "servo/@v1/*/alive",
            lambda s: self.events.append((time.monotonic(), str(s.key_expr),
                                          s.kind == zenoh.SampleKind.PUT)), history=True)

    def alive(self) -> set[str]:
        now: dict[str, bool] = {}
        for _, k, up in list(self.events):
            now[k] = up
        return {k for k, up in now.items() if up}

    def change(self, key_expr: str, up: bool, since: float) -> float | None:
        for t, k, u in list(self.events):
            if t >= since and k == key_expr and u == up:
                return t
        return None


@pytest.mark.timeout(900)
def test_two_sites_readme_block_cross_site_watch_tune_and_a_cut_link(tmp_path):
    za, zb = free_port(), free_port()
    (ga, pa), (gb, pb) = free_udp_bus(), free_udp_bus()
    subst = {":7447": f":{za}", ":7448": f":{zb}", "239.74.163.12": ga, "43114": str(pa),
             "239.74.163.13": gb, "43115": str(pb)}
    proxy = LinkProxy(za)
    lines = section_lines()
    background = [ln[:-1].rstrip() for ln in lines if ln.endswith("&")]
    clients = [ln for ln in lines if not ln.endswith("&")]
    assert len(background) == 6 and len(clients) == 2
    procs: list[subprocess.Popen] = []
    sessions = []
    figures: dict[str, float] = {}
    try:
        for i, ln in enumerate(background):
            env, argv = localize(ln, subst, proxy.endpoint)
            procs.append(start(env, argv, tmp_path / f"p{i}.log"))

        def session(port, user, users):
            s = zenoh.open(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",),
                                         listen=(), user=user,
                                         password=users[user]).to_config())
            sessions.append(s)
            return s

        op_a, mon_a = session(za, "operator", USERS_A), session(za, "monitor", USERS_A)
        op_b = session(zb, "operator", USERS_B)
        live_a, live_b = Liveliness(op_a), Liveliness(op_b)
        a5, b5 = "servo/@v1/udp-5/alive", "servo/@v1/siteb-5/alive"
        assert wait_until(lambda: live_a.alive() >= {a5, b5}, 60, 0.1), live_a.events
        assert wait_until(lambda: live_b.alive() >= {a5, b5}, 30, 0.1), live_b.events

        # watch and tune site B's drive from site A, as the README does
        env, argv = localize(clients[0], subst, proxy.endpoint)
        w = subprocess.run(argv, cwd=ROOT, env={**os.environ, **env}, capture_output=True,
                           text=True, timeout=120)
        assert w.returncode == 0, w.stderr
        seen = json.loads(w.stdout)
        assert seen["drive"] == "siteb-5" and seen["alive"] is True and seen["samples"] > 0
        assert seen["state"] is not None
        env, argv = localize(clients[1], subst, proxy.endpoint)
        t = time.monotonic()
        r = subprocess.run(argv, cwd=ROOT, env={**os.environ, **env}, capture_output=True,
                           text=True, timeout=300)
        figures["cross_site_tune_s"] = time.monotonic() - t
        assert r.returncode == 0, (r.stdout, r.stderr)
        assert "ACCEPTED" in r.stdout, r.stdout
        # site A's monitor: router A's ACL stops its query (no reply at all)
        assert [x for x in mon_a.get("servo/@v1/siteb-5/tune", payload=b"{}", timeout=3.0)] \
            == []

        # cut the link between the routers: each side loses the other site's token
        tel: list[float] = []
        op_a.declare_subscriber("servo/@v1/siteb-5/telemetry",
                                lambda s: tel.append(time.monotonic()))
        assert wait_until(lambda: len(tel) > 0, 20, 0.05)
        t_cut = time.monotonic()
        proxy.cut()
        assert wait_until(lambda: live_a.change(b5, False, t_cut) is not None
                          and live_b.change(a5, False, t_cut) is not None, 60, 0.02), \
            (live_a.events[-4:], live_b.events[-4:])
        figures["cut_seen_at_a_s"] = live_a.change(b5, False, t_cut) - t_cut
        figures["cut_seen_at_b_s"] = live_b.change(a5, False, t_cut) - t_cut
        assert a5 in live_a.alive() and b5 in live_b.alive()      # own site unaffected
        n_cut = len(tel)
        time.sleep(2.0)        # the link stays down a while (router B retries meanwhile)
        assert len(tel) - n_cut <= 1                  # at most one sample in flight
        t_heal = time.monotonic()
        proxy.heal()
        assert wait_until(lambda: live_a.change(b5, True, t_heal) is not None
                          and live_b.change(a5, True, t_heal) is not None, 60, 0.02), \
            (live_a.events[-4:], live_b.events[-4:])
        figures["heal_seen_at_a_s"] = live_a.change(b5, True, t_heal) - t_heal
        figures["heal_seen_at_b_s"] = live_b.change(a5, True, t_heal) - t_heal
        assert wait_until(lambda: any(x > t_heal for x in tel), 30, 0.02)
        figures["telemetry_back_s"] = min(x for x in tel if x > t_heal) - t_heal
        print("\ntwo sites:", json.dumps({k: round(v, 3) for k, v in figures.items()}))
    finally:
        for s in sessions:
            s.close()
        for p in reversed(procs):
            stop(p)
        proxy.close()
    serves = [p for p, ln in zip(procs, background) if " serve " in ln]
    assert all(p.returncode == 0 for p in serves), [p.returncode for p in serves] + \
        [(tmp_path / f"p{i}.log").read_text()[-2000:] for i in range(len(procs))]
