"""The README's web console block, run as written: the two drives, ``tuner serve`` and
``tuner console`` (on a udp_multicast group and a Zenoh port of the test's own, the
console on a free HTTP port: those flags are appended, nothing else is changed); the
console lists both drives with their plants."""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import urllib.request

import pytest

from drive_emulator.testing import free_port, free_udp_bus, wait_until
from test_readme_axis import BIN, ROOT

pytestmark = [pytest.mark.bus, pytest.mark.zenoh, pytest.mark.slow]


def console_block() -> list[str]:
    body = (ROOT / "README.md").read_text().split("## The two commands", 1)[1] \
        .split("\n## ", 1)[0]
    blocks = re.findall(r"```sh\n(.*?)```", body, re.S)
    (block,) = [b for b in blocks if "tuner console" in b]
    return [ln.split("#", 1)[0].strip() for ln in block.splitlines() if ln.strip()]


def test_readme_console_block_lists_both_drives(tmp_path):
    lines = console_block()
    assert [shlex.split(ln)[:2] for ln in lines] == [
        ["drive-emulator", "--node"], ["tuner", "serve"], ["tuner", "console"]]
    group, port = free_udp_bus()
    zenoh = f"tcp/127.0.0.1:{free_port()}"
    bus = ["--channel", group, "--port", str(port)]
    extra = {"drive-emulator": bus, "serve": bus + ["--listen", zenoh],
             "console": ["--http", "127.0.0.1:0", "--connect", zenoh]}
    procs: list[subprocess.Popen] = []
    ready = {}
    try:
        for ln in lines:
            argv = [a for a in shlex.split(ln) if a != "&"]
            name = argv[0] if argv[0] == "drive-emulator" else argv[1]
            p = subprocess.Popen([str(BIN / argv[0]), *argv[1:], *extra[name]], cwd=tmp_path,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(p)
            first = p.stdout.readline()
            assert first, p.stderr.read()
            ready[name] = json.loads(first)
            assert ready[name]["event"] == "ready", ready[name]
        url = ready["console"]["http"]

        def rows():
            with urllib.request.urlopen(url + "/api/drives", timeout=5) as r:
                return {d["drive"]: d for d in json.loads(r.read())["drives"]}

        assert wait_until(lambda: {"udp-5", "udp-6"} <= set(rows()) and all(
            d["plant"] for d in rows().values()), 60, 0.5), rows()
        got = rows()
        assert got["udp-5"]["plant"].startswith("lens")
        assert got["udp-6"]["plant"].startswith("arm")
        with urllib.request.urlopen(url + "/", timeout=5) as r:   # no login: drives
            assert r.url.endswith("/drives")
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
