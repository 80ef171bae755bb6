"""The console's pure parts: scope frames (gaps and lost records are breaks), the CSV of
a window, the drives table, the capability probe's reading, the pages, ``--http``, and
the vendored plotting library (unchanged from the registry's tarball)."""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from protocol.schemas import DriveState, TelemetryBatch, TelemetryGap
from tuner.console.hub import capability_of
from tuner.console.model import DriveTable, ScopeBuffer, ScopeFeed, csv_window, \
    response_plot
from tuner.console.pages import login_html, page_html
from tuner.console.server import parse_http

VENDOR = Path(__file__).resolve().parents[1] / "tuner" / "console" / "static" / "vendor"


def batch(seq, cycle, n, epoch="e1", boot=0, drive="can0-5"):
    return TelemetryBatch(drive, epoch, seq, cycle, n, cycle * 1e-3, 1e-3,
                          tuple(float(cycle + i) for i in range(n)), (2.0,) * n,
                          (float("nan"),) * n, (0x27,) * n, boot=boot)


def test_scope_feed_columns_and_position_demand():
    f = ScopeFeed("can0-5")
    fr = f.add(batch(0, 10, 3))
    assert fr["reset"] and fr["t"] == pytest.approx([0.010, 0.011, 0.012])
    assert fr["position"] == [10.0, 11.0, 12.0]
    assert fr["position_demand"] == [12.0, 13.0, 14.0]      # actual + following error
    assert fr["torque"] == [None] * 3                       # no torque mapped (NaN)
    assert fr["end"] == pytest.approx(0.013)
    assert f.stats.samples == 3


def test_a_gap_record_and_a_lost_record_are_breaks_in_the_line():
    f = ScopeFeed("can0-5")
    f.add(batch(0, 0, 5))
    g = f.add(TelemetryGap("can0-5", "e1", 1, 5, 4, "no_tpdo", 1e-3))
    assert g["t"] == pytest.approx([0.005]) and g["position"] == [None]
    assert g["end"] == pytest.approx(0.009)
    ok = f.add(batch(2, 9, 2))                  # starts where the gap ended: no break
    assert None not in ok["position"]
    lost = f.add(batch(4, 20, 2))               # seq 3 lost in transit
    assert lost["position"][0] is None and lost["t"][0] == pytest.approx(0.011)
    assert f.stats.lost_records == 1 and f.stats.missing["no_tpdo"] == 4
    assert f.add(batch(0, 0, 1, epoch="e2"))["reset"]      # a new service run
    with pytest.raises(ValueError, match="can0-6"):
        f.add(batch(0, 0, 1, drive="can0-6"))


def test_csv_of_a_window_keeps_the_gap_rows():
    f, buf = ScopeFeed("can0-5"), ScopeBuffer(10.0)
    buf.add(f.add(batch(0, 0, 5)))
    buf.add(f.add(TelemetryGap("can0-5", "e1", 1, 5, 4, "no_tpdo", 1e-3)))
    buf.add(f.add(batch(2, 9, 2)))
    text = csv_window(buf.columns(), 0.002, 0.0095).splitlines()
    assert text[0] == "t_s,position_inc,position_demand_inc,following_error_inc," \
                      "torque_demand_permille"
    assert [r.split(",")[0] for r in text[1:]] == ["0.002000", "0.003000", "0.004000",
                                                   "0.005000", "0.009000"]
    assert text[4] == "0.005000,,,,"
    with pytest.raises(ValueError, match="t1"):
        csv_window(buf.columns(), 1.0, 0.5)


def test_scope_buffer_keeps_the_last_seconds():
    f, buf = ScopeFeed("can0-5"), ScopeBuffer(0.01)
    for k in range(10):
        buf.add(f.add(batch(k, 5 * k, 5)))
    t = buf.columns()["t"]
    assert t[-1] - t[0] <= 0.01 + 1e-9 and t[0] > 0.030 and len(buf) == len(t)
    with pytest.raises(ValueError, match="> 0"):
        ScopeBuffer(0)


def test_drive_table_rows_appear_and_disappear_with_liveliness():
    tab = DriveTable()
    assert tab.set_alive("can0-6", True, 1.0) and tab.set_alive("can0-5", True, 1.0)
    assert not tab.set_alive("can0-5", True, 2.0)
    tab.add_state(DriveState("can0-5", "OPERATIONAL", "OPERATION ENABLED", 8, 3, "0x000000AB",
                             time=2.0), wall=3.0)
    tab.add_params("can0-5", {"loop": {"plant": "lens", "variant": "", "heartbeat_ms": 100},
                              "active_set": {"crc32": "0x000000AB"}})
    assert tab.drives() == ["can0-5", "can0-6"]
    row = tab.row("can0-5", now=4.0)
    assert (row["plant"], row["nmt"], row["set_id"], row["heartbeat_ms"]) == \
        ("lens", "OPERATIONAL", 3, 100)
    assert row["age_s"] == pytest.approx(1.0)
    tab.set_alive("can0-5", False)
    assert tab.drives() == ["can0-6"] and tab.row("can0-5") is None
    with pytest.raises(ConfigError):
        tab.set_alive("nope", True)


def test_capability_probe_replies():
    assert capability_of([]) == "denied"
    assert capability_of([(False, {"error": "remote tuning is disabled on this service"})]) \
        == "disabled"
    assert capability_of([(False, {"error": "method (='probe') must be one of ..."})]) \
        == "tune"


def test_response_plot_thins_and_keeps_the_last_point():
    t = [i * 1e-3 for i in range(5001)]
    p = response_plot(t, {"y": [float(i) for i in range(5001)]}, max_points=1000)
    assert len(p["t"]) <= 1001 and p["t"][-1] == t[-1] and p["y"][-1] == 5000.0
    with pytest.raises(ValueError, match="has 2 points"):
        response_plot(t, {"y": [1.0, 2.0]})


def test_pages_escape_what_they_show():
    h = page_html("scope", "can0-5", "<op>", logged_in=True)
    assert "&lt;op&gt;" in h and 'data-drive="can0-5"' in h and 'action="/logout"' in h
    assert "/static/vendor/uPlot.iife.min.js" in h
    assert "Log out" not in page_html("drives", None, None, logged_in=False)
    assert 'type="password"' in login_html("bad <x>", ["tcp/127.0.0.1:7447"])
    assert "bad &lt;x&gt;" in login_html("bad <x>", ["tcp/127.0.0.1:7447"])


@pytest.mark.parametrize("text, want", [("127.0.0.1:8765", ("127.0.0.1", 8765)),
                                        ("[::1]:0", ("::1", 0))])
def test_parse_http(text, want):
    assert parse_http(text) == want


@pytest.mark.parametrize("bad", ["8765", "host:", ":80", "h:99999", "h:x"])
def test_parse_http_refuses(bad):
    with pytest.raises(ConfigError, match=r"--http .* HOST:PORT"):
        parse_http(bad)


def test_vendored_files_match_their_recorded_sums():
    text = (VENDOR / "VENDORED.md").read_text()
    sums = dict(re.findall(r"\| `([^`]+)` \| `([0-9a-f]{64})` \|", text))
    assert set(sums) == {"uPlot.iife.min.js", "uPlot.min.css", "uPlot.LICENSE"}
    for name, want in sums.items():
        assert hashlib.sha256((VENDOR / name).read_bytes()).hexdigest() == want, name


def test_figure_data_reads_what_the_png_shows():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tuner.report.figures import collect, figure_data, note

    fig, (a, b) = plt.subplots(1, 2)
    a.plot([1, 2, 3], [4, float("nan"), 6], "--", color="k", label="measured")
    a.set_xscale("log")
    a.set_title("T")
    sc = b.scatter([0.5, 0.5], [0.2, -0.2], c=[1, 2], label="poles")
    fig.colorbar(sc, ax=b)
    b.set_aspect("equal")
    d = figure_data(fig, "x.png")
    assert d["png"] == "x.png" and len(d["axes"]) == 2          # the colour bar left out
    la, lb = d["axes"]
    assert la["xlog"] and la["title"] == "T" and not la["equal"] and lb["equal"]
    s = la["series"][0]
    assert s["label"] == "measured" and s["dash"] and s["y"] == [4.0, None, 6.0]
    assert lb["series"][0]["x"] == [0.5, 0.5] and not lb["series"][0]["line"]
    with collect() as figs:
        note(fig, "/tmp/y.png")
    note(fig, "/tmp/z.png")                                       # outside: nothing
    assert [f["png"] for f in figs] == ["y.png"]
    plt.close(fig)
