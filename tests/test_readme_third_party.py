"""The README section "A third-party CANopen master", run as written: its shell block in
a fresh folder (the emulator on a udp_multicast group of the test's own: the bus flags
are appended), then its Python block with that group and port in place of the default
ones."""
from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from drive_emulator.testing import free_udp_bus
from protocol.bus import BusConfig
from protocol.launcher import EmulatorProcess
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT

pytestmark = pytest.mark.bus

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _section() -> str:
    text = (ROOT / "README.md").read_text()
    return text.split("## A third-party CANopen master", 1)[1].split("\n## ", 1)[0]


def test_the_section_runs_as_written(tmp_path, capsys):
    body = _section()
    sh = re.search(r"```sh\n(.*?)```", body, re.S).group(1).splitlines()
    py = re.search(r"```python\n(.*?)```", body, re.S).group(1)
    group, port = free_udp_bus()
    bus = ["--interface", "udp_multicast", "--channel", group, "--port", str(port)]
    design, emulator = sh
    argv = shlex.split(design)
    out = argv.index(">")
    with open(tmp_path / argv[out + 1], "w") as f:
        subprocess.run([str(BIN / argv[0]), *argv[1:out]], cwd=tmp_path, stdout=f,
                       check=True)
    argv = shlex.split(emulator)
    assert argv[0] == "drive-emulator" and argv[-1] == "&"
    emu = EmulatorProcess([*argv[1:-1], *bus], workdir=tmp_path,
                          bus_config=BusConfig("udp_multicast", group, port),
                          ready_timeout=60.0)
    with emu:
        code = py.replace(f'"{DEFAULT_UDP_GROUP}", {DEFAULT_UDP_PORT}', f'"{group}", {port}')
        assert code != py
        exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.splitlines()[-1] == "OPERATION ENABLED"
