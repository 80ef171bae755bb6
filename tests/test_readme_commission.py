"""The README's serve example drives (``drive-emulator --node 5:lens --node 6:arm``)
are both tunable with the defaults: the arm gets the pid structure, the lens the lens
structure, and both are accepted."""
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


@pytest.mark.timeout(900)
def test_commissioning_section_runs_as_written(tmp_path):
    """The section "Commissioning a drive over CAN", every line as written (comments
    stripped, the test's own bus appended): two emulator processes on one bus, the lens
    identified, the arm on its declared model and then its velocity loop, the paddle by
    PFC + SAC; all accepted."""
    group, port = free_udp_bus()
    lines = [ln.split("#", 1)[0].rstrip()
             for ln in section("Commissioning a drive over CAN")]
    lines = [ln for ln in lines if ln]
    res = run_block(lines, tmp_path, ["--channel", group, "--port", str(port)])
    scan = res["tuner scan"]
    assert scan.returncode == 0, scan.stderr
    for node in ("5", "6"):
        assert node in scan.stdout, scan.stdout
    commissions = [ln for ln in lines if ln.startswith("tuner commission")]
    assert len(commissions) == 4
    for line in commissions:
        r = res[line]
        assert r.returncode == 0, (line, r.stdout[-3000:], r.stderr[-3000:])
    arm = json.loads(res[commissions[1]].stdout)
    assert arm["status"] == "accepted" and arm["method"] == "pid-pzc"
    velocity = res[commissions[2]].stdout
    assert "--loop velocity" in commissions[2]
    assert "ACCEPTED" in velocity and "velocity-pi set" in velocity, velocity
    assert (tmp_path / "out" / "n5").is_dir()
    assert "accepted" in res[commissions[3]].stdout.lower()
