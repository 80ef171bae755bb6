"""``tuner watch``: a separate process follows a drive's telemetry and state over Zenoh
and saves a PNG of the last seconds."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from protocol.schemas import DriveEvent, DriveState, TelemetryBatch
from tuner.service.watch import WatchView, plot_window

TUNER = str(Path(sys.executable).with_name("tuner"))


@pytest.mark.bus
@pytest.mark.zenoh
def test_watch_process_follows_the_drive(servotwin_stack, tmp_path):
    st = servotwin_stack
    png = tmp_path / "watch.png"
    p = subprocess.run([TUNER, "watch", "virtual-5", "--connect", st.router.endpoint,
                        "--duration", "2", "--window", "0.5", "--plot", str(png), "--json"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["drive"] == "virtual-5" and s["alive"] is True
    assert s["samples"] > 100 and s["lost_samples"] == 0 and s["lost_records"] == 0
    assert s["epoch_changes"] == 0 and s["telemetry"]["epochs"] == [st.service.epoch.id]
    assert s["last"]["cia402"] == "SWITCH ON DISABLED"
    # joined after the drive's state was published: it came with the params reply
    assert s["state"]["nmt"] == "OPERATIONAL"
    assert s["state"]["cia402"] == "SWITCH ON DISABLED"
    assert s["schema_errors"] == []
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.zenoh
def test_watch_without_a_router_says_so(tmp_path):
    from drive_emulator.testing import free_port

    p = subprocess.run([TUNER, "watch", "udp-5", "--connect",
                        f"tcp/127.0.0.1:{free_port()}", "--duration", "0.2"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "cannot open a Zenoh session" in p.stderr


def test_view_keeps_the_window_and_renders():
    v = WatchView("can0-5", window=0.1)
    for k in range(4):
        n = 50
        v.add_batch(TelemetryBatch("can0-5", "e0", k, k * n + 1, n, (k * n + 1) * 1e-3, 1e-3,
                                   tuple(float(i) for i in range(n)), (0.0,) * n,
                                   (float("nan"),) * n, (0x0637,) * n))
    assert v.summary()["samples"] == 200
    ts = [p.t for p in v.points]
    assert ts[-1] - ts[0] <= 0.1 + 1e-9 and len(ts) == 101
    v.add_state(DriveState("can0-5", "OPERATIONAL", "OPERATION ENABLED", 1, 3, "0x0000ABCD", 0.2,
                           True))
    v.add_event(DriveEvent("can0-5", "commit", 1.0, "set 3 committed"))
    text = v.render()
    assert "OPERATION ENABLED" in text and "0x0000ABCD" in text and "[commit]" in text
    assert v.summary()["last"]["cia402"] == "OPERATION ENABLED" and "verified" in text


def test_view_reports_service_gaps_and_restarts():
    from protocol.schemas import TelemetryGap

    v = WatchView("can0-5")
    def mk(e, seq, c, n):
        return TelemetryBatch("can0-5", e, seq, c, n, c * 1e-3, 1e-3,
                              (0.0,) * n, (0.0,) * n, (0.0,) * n, (0,) * n)

    v.add_record(mk("e1", 0, 1, 50))
    v.add_record(TelemetryGap("can0-5", "e1", 1, 51, 7, "no_tpdo", 1e-3))
    v.add_record(mk("e1", 2, 58, 50))
    v.add_record(mk("e2", 0, 1, 50))                    # the service restarted
    s = v.summary()
    assert (s["samples"], s["missing_samples"], s["lost_samples"], s["epoch_changes"]) == \
        (150, 7, 0, 1)
    assert "missing 7" in v.render() and "service restarts 1" in v.render()


def test_plot_needs_samples(tmp_path):
    with pytest.raises(ConfigError, match="nothing to plot"):
        plot_window(WatchView("can0-5"), tmp_path / "x.png")
    with pytest.raises(ConfigError, match="window"):
        WatchView("can0-5", window=0)
