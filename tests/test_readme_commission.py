"""The README section "Commissioning a drive over CAN", run as written: the lens, the
arm (its default structure, the 2DOF PID) and the paddle with SAC are each commissioned
and accepted; and the serve example's drives (``--node 5:lens --node 6:arm``) are both
tunable with the defaults."""
from __future__ import annotations

import json
import re
import shlex

import pytest

from drive_emulator.testing import free_udp_bus
from test_readme_axis import ROOT, run_block

pytestmark = [pytest.mark.bus, pytest.mark.slow]


def section(title: str) -> list[str]:
    body = (ROOT / "README.md").read_text().split(f"## {title}", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```sh\n(.*?)```", body, re.S).group(1).splitlines()


@pytest.mark.timeout(1200)
def test_commissioning_section_runs_as_written(tmp_path):
    group, port = free_udp_bus()
    lines = [ln.split("#", 1)[0].rstrip() for ln in section("Commissioning a drive over CAN")]
    res = run_block(lines, tmp_path, ["--channel", group, "--port", str(port)])
    for line, r in res.items():
        assert r.returncode == 0, (line, r.stdout[-2000:], r.stderr[-2000:])
    arm = json.loads(res["tuner commission --node 6 --model declared --json"].stdout)
    assert arm["method"] == "pid-pzc" and arm["status"] == "accepted"
    m = arm["loop_margins"]["measured"]
    assert m["gain_margin_db"] >= 8.5 and m["phase_margin_deg"] >= 35.0
    assert (tmp_path / "out" / "n5" / "summary.md").stat().st_size > 0


@pytest.mark.timeout(600)
def test_serve_example_drives_are_both_tunable(tmp_path):
    """``drive-emulator --node 5:lens --node 6:arm`` (the serve example): the arm gets
    the pid structure, and both commission with the defaults."""
    group, port = free_udp_bus()
    drives = next(ln for ln in section("The Zenoh service (remote watching and tuning)")
                  if ln.startswith("drive-emulator"))
    assert shlex.split(drives.split("#", 1)[0])[-1] == "&"
    lines = [drives.split("#", 1)[0].rstrip(), "tuner commission --node 5 --json",
             "tuner commission --node 6 --json"]
    res = run_block(lines, tmp_path, ["--channel", group, "--port", str(port)])
    for line in lines[1:]:
        d = json.loads(res[line].stdout)
        assert res[line].returncode == 0 and d["status"] == "accepted", d["reason"]
    assert json.loads(res[lines[2]].stdout)["method"] == "pid-pzc"
