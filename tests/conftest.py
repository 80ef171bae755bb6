"""Fixtures shared by the tests (the servotwin pytest plugin adds the stack fixtures).

Markers (registered in pyproject.toml): ``bus`` (opens a CAN bus or runs drive
processes), ``zenoh`` (opens Zenoh sessions), ``slow`` (long even without I/O),
``browser`` (drives a headless browser). ``make test-fast`` runs the rest.
"""
from __future__ import annotations

from typing import Iterator

import pytest

from support import leaked_buses


@pytest.fixture
def no_leaks() -> Iterator[None]:
    before = set(map(id, leaked_buses()))
    yield
    leaked = [b for b in leaked_buses() if id(b) not in before]
    for b in leaked:
        b.shutdown()
    assert not leaked, f"test leaked {len(leaked)} bus(es)"
