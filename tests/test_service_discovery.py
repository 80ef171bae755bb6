"""Discovery by SDO is tried again when a read fails: a drive whose TPDOs are mapped
otherwise than the EDS defaults gives telemetry only once its layout has been read (with
the defaults assumed, the service waits for TPDOs the drive no longer sends)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from drive_emulator.testing import wait_until
from protocol.errors import ServotwinTimeoutError
from tuner.master.bus import close_network, open_network
from tuner.service.service import TunerService

_spec = importlib.util.spec_from_file_location(
    "bench_zenoh", Path(__file__).resolve().parents[1] / "bench" / "zenoh.py")
_bench = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _bench
_spec.loader.exec_module(_bench)

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]


def _one_tpdo(bus_config, node: int) -> None:
    """TPDO1 = statusword + position, TPDO2 and TPDO3 off: the load bench's layout."""
    net = open_network(bus_config)
    try:
        _bench.one_tpdo_layout(net, node)
    finally:
        close_network(net)


@pytest.mark.timeout(120)
def test_a_failed_layout_read_is_tried_again(servotwin_udp_drives, servotwin_service,
                                             monkeypatch):
    emu = servotwin_udp_drives("5:lens")
    _one_tpdo(emu.bus_config, 5)
    real = TunerService._upload
    failures = {"left": 2}

    def flaky(self, node):
        up = real(self, node)

        class _Up:
            def upload(self, index, sub):
                if failures["left"] > 0:
                    failures["left"] -= 1
                    raise ServotwinTimeoutError("SDO upload timed out (test)")
                return up.upload(index, sub)
        return _Up()

    monkeypatch.setattr(TunerService, "_upload", flaky)
    svc = servotwin_service(emu.bus_config, speed=1.0)
    assert wait_until(lambda: svc.statistics()["samples_produced"] > 50, 60), \
        svc.statistics()
    assert failures["left"] == 0                    # both failures were met, then read
    layout = svc.monitor._layouts.get(5)
    assert layout is not None
