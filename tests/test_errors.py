"""The error tree: complete in its drawing, one exit rule for both command-line tools,
one SDO abort type."""
from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import protocol.errors as errors
from protocol.errors import (ConfigError, DesignError, ProtocolError, SdoAbortError,
                             ServotwinError, ServotwinTimeoutError, exit_status)
from protocol.od import SdoAbort


def _error_classes() -> set[type]:
    found: set[type] = set()
    for top in ("protocol", "drive_emulator", "tuner"):
        pkg = importlib.import_module(top)
        for info in pkgutil.walk_packages(pkg.__path__, f"{top}."):
            if info.name.endswith(("testing", "__main__")):
                continue
            mod = importlib.import_module(info.name)
            for _, obj in inspect.getmembers(mod, inspect.isclass):
                if issubclass(obj, ServotwinError) and obj.__module__ == info.name:
                    found.add(obj)
    return found


def test_the_drawn_tree_names_every_public_error_class():
    classes = {c for c in _error_classes() if not c.__name__.startswith("_")}
    assert len(classes) >= 13          # the tree as drawn today; new classes join it
    drawn = errors.__doc__ or ""
    missing = sorted(c.__name__ for c in classes if f"+-- {c.__name__}" not in drawn
                     and c is not ServotwinError)
    assert not missing, f"protocol/errors.py docstring does not draw {missing}"


@pytest.mark.parametrize("err, status", [
    (ConfigError("x"), 2), (DesignError("x"), 2), (ServotwinTimeoutError("x"), 1),
    (ProtocolError("x"), 1), (SdoAbortError(0x06010002), 1), (RuntimeError("x"), 1)])
def test_exit_status_two_for_bad_input_one_for_runtime_failures(err, status):
    assert exit_status(err) == status


def test_busy_is_not_bad_input():
    from tuner.service.jobs import Busy

    b = Busy("udp-5", "j1")
    assert not isinstance(b, ConfigError) and exit_status(b) == 1


def test_one_sdo_abort_type_labels_known_and_unknown_codes():
    e = SdoAbortError(SdoAbort.READ_ONLY, "0x1000 is read only")
    assert str(e) == "SDO abort 0x06010002 (READ_ONLY): 0x1000 is read only"
    assert e.label == "READ_ONLY" and isinstance(e, ProtocolError)
    u = SdoAbortError(0x06060000, node_id=5, index=0x2106, subindex=0, what="write")
    assert u.label == "unknown"
    assert str(u) == "drive 5 refused write 0x2106:0: SDO abort 0x06060000 (unknown)"
