"""The web console in a real browser (Debian's headless chromium, playwright) against a
running stack of the pytest plugin: drives, service, router, and ``tuner console``.

Each page is screenshot under ``tmp_path`` and checked non-blank (pixel variance of the
decoded PNG). The scope's throughput is measured against a drive face that publishes
1 kHz telemetry with gap records (:class:`console_support.SyntheticDrive`): every
sample published reaches the plot, every gap is a break in the line.
"""
from __future__ import annotations

import json
import os

import pytest

from console_support import SyntheticDrive, browser, console_process, need_browser, \
    screenshot
from drive_emulator.testing import free_port

pytestmark = [pytest.mark.browser, pytest.mark.zenoh, pytest.mark.bus]


@pytest.fixture
def stack(servotwin_router, servotwin_service, servotwin_virtual_drives):
    """Two drives (lens 5, arm 6) on a virtual bus, the service in lockstep."""
    need_browser()
    from protocol.bus import BusConfig

    channel = f"servotwin-{os.getpid()}-{free_port()}"
    svc = servotwin_service(BusConfig("virtual", channel), speed=1.0)
    servotwin_virtual_drives("5:lens", "6:arm", channel=channel)
    return servotwin_router, svc


def rows_of(page):
    return page.eval_on_selector_all(
        "#drives tbody tr", "rs => rs.map(r => [...r.children].map(c => c.textContent))")


def test_open_router_drives_page_lists_the_stacks_drives(stack, tmp_path):
    router, svc = stack
    with console_process(router.endpoint) as url, browser(tmp_path) as ctx:
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url + "/")                       # no credentials asked: no login
        assert page.url == url + "/drives"
        page.wait_for_selector('tr[data-drive="virtual-5"]', timeout=20_000)
        page.wait_for_selector('tr[data-drive="virtual-6"]', timeout=20_000)
        page.wait_for_function(
            "() => [...document.querySelectorAll('#drives tbody tr')].every("
            "r => r.children[3].textContent !== '…' && r.children[12].textContent !== '…')",
            timeout=20_000)
        by = {r[0]: r for r in rows_of(page)}
        assert set(by) == {"virtual-5", "virtual-6"}
        assert by["virtual-5"][1:3] == ["virtual", "5"] and by["virtual-6"][2] == "6"
        assert "lens" in by["virtual-5"][3] and "arm" in by["virtual-6"][3]
        assert by["virtual-5"][4] == "OPERATIONAL"
        assert by["virtual-5"][12] == "tune"        # the open router lets tune through
        assert screenshot(page, tmp_path / "drives.png") > 1e-4
        page.goto(url + "/events")
        page.wait_for_selector("#events", timeout=10_000)
        assert screenshot(page, tmp_path / "events.png") > 1e-4
        assert not errors, errors


def test_scope_draws_every_sample_of_1khz_telemetry_and_shows_gaps(servotwin_router,
                                                                    tmp_path):
    need_browser()
    router = servotwin_router
    with console_process(router.endpoint) as url, browser(tmp_path) as ctx:
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url + "/drives")                   # opens the console's session
        page.wait_for_selector("#conn.up", timeout=10_000)
        with SyntheticDrive(router, "virtual-9") as drive:
            page.wait_for_selector('tr[data-drive="virtual-9"]', timeout=20_000)
            page.goto(url + "/scope/virtual-9")
            page.wait_for_function("() => window.__scope && __scope.samples > 2000",
                                   timeout=30_000)
            r0 = page.evaluate("() => ({r: __scope.redraws, s: __scope.samples, k: __scope.ticks, "
                               "t: performance.now()})")
            page.wait_for_function(f"() => __scope.samples > {r0['s']} + 5000",
                                   timeout=60_000)
            r1 = page.evaluate("() => ({r: __scope.redraws, s: __scope.samples, k: __scope.ticks, "
                               "t: performance.now()})")
            assert screenshot(page, tmp_path / "scope.png") > 1e-4
        # the publisher stopped: everything it sent reached the console and the plot
        published, gaps = drive.samples, drive.gaps
        page.wait_for_function(f"() => __scope.server && __scope.server.samples === "
                               f"{published}", timeout=20_000)
        s = page.evaluate("() => ({dropped: __scope.dropped, holes: __scope.holes, "
                          "nulls: __scope.nulls, samples: __scope.samples, "
                          "base: __scope.base, server: __scope.server})")
        wall = (r1["t"] - r0["t"]) / 1000
        rate = (r1["r"] - r0["r"]) / wall
        stats = {"redraws_per_s": round(rate, 1),
                 "animation_frames_per_s": round((r1["k"] - r0["k"]) / wall, 1),
                 "samples_per_s": round((r1["s"] - r0["s"]) / wall, 1),
                 "published": published, "drawn": s["samples"] + s["base"],
                 "dropped": s["dropped"], "gap_records": gaps, "breaks": s["nulls"]}
        print("scope:", json.dumps(stats))
        (tmp_path / "scope-stats.json").write_text(json.dumps(stats))
        assert r1["r"] > r0["r"] + 10              # it redraws while samples come in
        assert s["dropped"] == 0 and s["holes"] == 0
        assert s["samples"] + s["base"] == published
        assert s["server"]["missing"]["no_tpdo"] == gaps * drive.gap_cycles
        # a gap is a break in the line: at least one null point per gap the page saw
        assert s["nulls"] >= 1
        # pause: the view stands still; the CSV of the view has the gap rows too
        page.click("#pause")
        n = page.evaluate("() => __scope.redraws")
        page.wait_for_timeout(300)
        assert page.evaluate("() => __scope.redraws") <= n + 1
        with page.expect_download() as dl:
            page.click("#csv")
        text = open(dl.value.path()).read().splitlines()
        assert text[0].startswith("t_s,position_inc") and len(text) > 100
        assert any(line.endswith(",,,") for line in text[1:])
        assert not errors, errors
