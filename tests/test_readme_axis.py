"""The README section "Your own axis", run as written: every command of its shell block,
in a fresh folder, on a udp_multicast group of the test's own (the bus flags are
appended to each bus command; nothing else is changed)."""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from drive_emulator.testing import free_udp_bus
from protocol.paramset import ParamSet
from tuner.master.configuration import read_dcf

pytestmark = [pytest.mark.bus, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
BUS_COMMANDS = {"write", "read", "backup", "restore", "commission", "scan"}


def section_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    body = text.split("## Your own axis", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```sh\n(.*?)```", body, re.S).group(1).splitlines()


def run_block(lines: list[str], cwd: Path, bus: list[str]
              ) -> dict[str, subprocess.CompletedProcess]:
    results: dict[str, subprocess.CompletedProcess] = {}
    background: list[subprocess.Popen] = []
    i = 0
    try:
        while i < len(lines):
            line = lines[i]
            i += 1
            heredoc = re.fullmatch(r"cat > (\S+) <<'EOF'", line)
            if heredoc:
                end = lines.index("EOF", i)
                (cwd / heredoc.group(1)).write_text("\n".join(lines[i:end]) + "\n")
                i = end + 1
                continue
            argv = shlex.split(line)
            out = None
            if ">" in argv:
                out = argv[argv.index(">") + 1]
                argv = argv[:argv.index(">")]
            if argv[-1] == "&":
                proc = subprocess.Popen([str(BIN / argv[0]), *argv[1:-1], *bus], cwd=cwd,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True)
                background.append(proc)
                ready = json.loads(proc.stdout.readline())
                assert ready["event"] == "ready", ready
                continue
            extra = bus if argv[0] == "drive-emulator" or argv[1] in BUS_COMMANDS else []
            r = subprocess.run([str(BIN / argv[0]), *argv[1:], *extra], cwd=cwd,
                               capture_output=True, text=True, timeout=600)
            if out:
                (cwd / out).write_text(r.stdout)
            results[line] = r
    finally:
        for p in background:
            p.terminate()
            p.wait(20)
    return results


@pytest.mark.timeout(900)
def test_your_own_axis_section_runs_as_written(tmp_path):
    group, port = free_udp_bus()
    lines = section_commands()
    res = run_block(lines, tmp_path, ["--channel", group, "--port", str(port)])
    by_cmd = {}
    for line, r in res.items():
        by_cmd[shlex.split(line)[1]] = by_cmd.get(shlex.split(line)[1], []) + [r]
        if "commission" not in line:
            assert r.returncode == 0, (line, r.stderr)
    # the designed set, written and read back, is one servotwin.params/1 set
    design = ParamSet.from_document(json.loads((tmp_path / "design.json").read_text()))
    back = ParamSet.from_json((tmp_path / "set.json").read_text())
    assert back.values == design.values and back.crc_text == design.crc_text
    assert design.provenance["plant"]["name"] == "my-axis"
    # the backup holds the set and restores to no difference
    dcf = read_dcf((tmp_path / "drive5.dcf").read_text())
    assert dcf[(0x2103, 2)] == design.crc32() and dcf[(0x2000, 1)] == "my-axis"
    assert "0 differences" in by_cmd["restore"][0].stdout
    # commissioning on the declared model meets the model error; identify finds it
    declared, identified = by_cmd["commission"]
    for r in (declared, identified):
        assert r.returncode in (0, 1), r.stderr
        assert "FAILED" not in r.stdout.splitlines()[0], r.stdout
    assert identified.returncode == 0, identified.stdout
