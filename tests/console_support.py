"""Helpers of the console's browser tests: Debian's chromium driven by playwright, a
``tuner console`` process, a router with the shipped deployment's access control, and
the screenshot check."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DEPLOY = ROOT / "deploy" / "zenoh"
USERS = dict(line.split(":", 1) for line in (DEPLOY / "users.txt").read_text().split())
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def need_browser() -> str:
    path = chromium_path()
    if path is None:
        pytest.skip("no chromium: install Debian's (apt-get install -y chromium) to run "
                    "the browser tests")
    pytest.importorskip("playwright.sync_api")
    return path


@contextmanager
def browser(tmp_path: Path) -> Iterator[Any]:
    """A headless chromium with a fresh profile (playwright, Debian's binary)."""
    from playwright.sync_api import sync_playwright

    exe = need_browser()
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=exe, headless=True,
            args=CHROMIUM_ARGS, viewport={"width": 1400, "height": 860})
        try:
            yield ctx
        finally:
            ctx.close()


@contextmanager
def console_process(connect: str) -> Iterator[str]:
    """``tuner console --http 127.0.0.1:0 --connect ENDPOINT``; yields its URL."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SERVOTWIN_ZENOH")}
    p = subprocess.Popen([str(BIN / "tuner"), "console", "--http", "127.0.0.1:0",
                          "--connect", connect], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = p.stdout.readline()
        if not line:
            raise AssertionError(f"tuner console did not start: {p.stderr.read()}")
        ready = json.loads(line)
        assert ready["event"] == "ready", ready
        yield ready["http"]
    finally:
        p.terminate()
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    assert p.returncode == 0, p.stderr.read()


def open_acl_router(monkeypatch: Any) -> tuple[Any, str]:
    """A router with ``deploy/zenoh/router.json5`` (users and ACL) on a free port."""
    import zenoh

    from drive_emulator.testing import free_port

    monkeypatch.chdir(DEPLOY)          # the config names users.txt relative to itself
    port = free_port()
    cfg = zenoh.Config.from_file(str(DEPLOY / "router.json5"))
    cfg.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    return zenoh.open(cfg), f"tcp/127.0.0.1:{port}"


def screenshot(page: Any, path: Path) -> float:
    """Save a full-page PNG; its pixel variance (0 for a blank page)."""
    import matplotlib.image as mpimg
    import numpy as np

    page.screenshot(path=str(path), full_page=True)
    img = np.asarray(mpimg.imread(str(path)))[..., :3]
    return float(np.var(img))


def login(page: Any, url: str, user: str) -> None:
    page.goto(url + "/login")
    page.fill("#user-input", user)
    page.fill("#password-input", USERS[user])
    page.click("#login-button")
    page.wait_for_url(url + "/drives")


class SyntheticDrive:
    """A drive face on Zenoh without a bus: its liveliness token, a ``params`` reply and
    telemetry at ``rate`` samples per second of wall time (a test pacer, not control
    logic), with a ``no_tpdo`` gap record of ``gap_cycles`` every ``gap_every`` batches.
    Counts what it published, so that a test compares it with what the browser drew."""

    def __init__(self, router: Any, drive: str = "virtual-9", rate: float = 1000.0,
                 batch: int = 50, gap_every: int = 20, gap_cycles: int = 25) -> None:
        import threading

        from protocol.keys import Topic, key

        self.drive, self.rate, self.batch = drive, rate, batch
        self.gap_every, self.gap_cycles = gap_every, gap_cycles
        self.samples = self.gaps = self.records = 0
        self.session = router.client()
        self.token = self.session.liveliness().declare_token(key(drive, Topic.ALIVE))
        self.pub = self.session.declare_publisher(key(drive, Topic.TELEMETRY))
        self.queryable = self.session.declare_queryable(key(drive, Topic.PARAMS),
                                                        self._params)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _params(self, query: Any) -> None:
        rec = {"schema": "servotwin.drive-params/1", "drive": self.drive,
               "active_set": {"id": 0, "crc32": "0x00000000", "crc_ok": True,
                              "params": None},
               "declared_model": None,
               "loop": {"plant": "synthetic", "variant": "", "heartbeat_ms": 100}}
        query.reply(query.key_expr, json.dumps(rec).encode())

    def _run(self) -> None:
        import math
        import time

        import zenoh

        from protocol.schemas import TelemetryBatch, TelemetryGap

        dt, cycle, seq, k = 1.0 / self.rate, 0, 0, 0
        t_next = time.monotonic()
        while not self.stop.is_set():
            k += 1
            if self.gap_every and k % self.gap_every == 0:
                rec: Any = TelemetryGap(self.drive, "synthetic", seq, cycle, self.gap_cycles,
                                        "no_tpdo", dt)
                cycle += self.gap_cycles
                self.gaps += 1
            else:
                n = self.batch
                pos = tuple(1000 * math.sin(2 * math.pi * 2 * (cycle + i) * dt)
                            for i in range(n))
                ferr = tuple(20 * math.cos(2 * math.pi * 2 * (cycle + i) * dt)
                             for i in range(n))
                rec = TelemetryBatch(self.drive, "synthetic", seq, cycle, n, cycle * dt, dt,
                                     pos, ferr, tuple(0.3 * e for e in ferr), (0x27,) * n)
                cycle += n
                self.samples += n
            self.pub.put(rec.to_cbor(), encoding=zenoh.Encoding.APPLICATION_CBOR)
            seq += 1
            self.records += 1
            t_next += (self.gap_cycles if isinstance(rec, TelemetryGap) else self.batch) * dt
            self.stop.wait(max(0.0, t_next - time.monotonic()))

    def __enter__(self) -> "SyntheticDrive":
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        self.thread.join(5)
        for d in (self.queryable, self.pub, self.token):
            d.undeclare()
        self.session.close()
