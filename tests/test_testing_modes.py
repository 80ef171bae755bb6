"""The example of docs/testing.md 'Driving each mode of operation', run as written."""
from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.bus
ROOT = Path(__file__).resolve().parents[1]


def _example(section: str = "## Driving each mode of operation") -> str:
    text = (ROOT / "docs" / "testing.md").read_text()
    part = text[text.index(section):]
    return re.search(r"```python\n(.*?)```", part, re.S).group(1)


def test_the_modes_example_runs_as_written(servotwin_virtual_drives, monkeypatch):
    monkeypatch.chdir(ROOT)                          # EDS = "protocol/servotwin.eds"
    ns: dict = {}
    exec(compile(_example(), "docs/testing.md", "exec"), ns)
    ns["test_velocity_then_torque"](servotwin_virtual_drives)
    ns["test_position_modes"](servotwin_virtual_drives)
    assert os.path.exists(ns["EDS"])


def test_the_homing_example_runs_as_written(servotwin_virtual_drives, monkeypatch):
    monkeypatch.chdir(ROOT)
    ns: dict = {}
    exec(compile(_example("## Homing your axis"), "docs/testing.md", "exec"), ns)
    ns["test_homing_on_the_negative_limit_switch"](servotwin_virtual_drives)
