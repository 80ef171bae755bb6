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

from console_support import USERS, SyntheticDrive, browser, console_process, login, \
    need_browser, open_acl_router, screenshot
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
                               "ms: __scope.renderMs, "
                               "t: performance.now()})")
            page.wait_for_function(f"() => __scope.samples > {r0['s']} + 5000",
                                   timeout=60_000)
            r1 = page.evaluate("() => ({r: __scope.redraws, s: __scope.samples, k: __scope.ticks, "
                               "ms: __scope.renderMs, t: performance.now()})")
            assert screenshot(page, tmp_path / "scope.png") > 1e-4
            drives = ctx.new_page()
            drives.goto(url + "/drives")
            drives.wait_for_selector('tr[data-drive="virtual-9"]', timeout=20_000)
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
                 "ms_per_redraw": round((r1["ms"] - r0["ms"]) / max(1, r1["r"] - r0["r"]), 2),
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
        # the drive's liveliness token went with it: its row left the drives page live
        drives.wait_for_selector('tr[data-drive="virtual-9"]', state="detached",
                                 timeout=20_000)
        assert not errors, errors


@pytest.fixture
def acl_stack(monkeypatch, servotwin_virtual_drives):
    """The shipped deployment's router (users and ACL), the service logged in as
    ``tuner``, one lens drive."""
    need_browser()
    from protocol.bus import BusConfig
    from tuner.service import ServiceConfig, SyncSettings, TunerService, ZenohSettings

    router, ep = open_acl_router(monkeypatch)
    channel = f"servotwin-{os.getpid()}-{free_port()}"
    z = ZenohSettings(mode="client", connect=(ep,), listen=(), user="tuner",
                      password=USERS["tuner"])
    svc = TunerService(ServiceConfig(bus=BusConfig("virtual", channel),
                                     sync=SyncSettings("lockstep", speed=1.0), zenoh=z,
                                     enable_remote_tuning=True)).__enter__()
    servotwin_virtual_drives("5:lens", channel=channel)
    try:
        yield ep, svc
    finally:
        svc.close()
        router.close()


def cell(page, drive, col):
    return page.eval_on_selector(f'tr[data-drive="{drive}"]',
                                 f"r => r.children[{col}].textContent")


def test_monitor_cannot_tune_and_an_operator_tune_shows_the_new_set(acl_stack, tmp_path):
    ep, svc = acl_stack
    with console_process(ep) as url, browser(tmp_path) as ctx:
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url + "/")
        assert page.url == url + "/login"           # the router asks credentials
        assert screenshot(page, tmp_path / "login.png") > 1e-4
        cookie_flags = None
        login(page, url, "monitor")
        cookie_flags = [(c["httpOnly"], c["sameSite"]) for c in ctx.cookies()
                        if c["name"] == "servotwin_console"]
        assert cookie_flags == [(True, "Strict")]
        page.wait_for_selector('tr[data-drive="virtual-5"]', timeout=20_000)
        page.wait_for_function("() => { const r = document.querySelector("
                               "'tr[data-drive=\"virtual-5\"]'); return r && "
                               "r.children[12].textContent === 'watch'; }", timeout=20_000)
        page.goto(url + "/tune/virtual-5")
        page.wait_for_function("() => document.getElementById('may').className === 'warn'",
                               timeout=20_000)
        assert page.is_disabled("#tune")
        page.click("#predict")                      # params may be read: predict works
        page.wait_for_selector("#plot-predicted .uplot", timeout=30_000)
        assert screenshot(page, tmp_path / "tune-monitor.png") > 1e-4
        # a forged request: the console sends it on the monitor's session, the router
        # drops it, the console answers 403
        forged = page.evaluate(
            "async () => { const r = await fetch('/api/drives/virtual-5/tune', {method: "
            "'POST', headers: {'Content-Type': 'application/json'}, body: JSON.stringify("
            "{model: 'declared'})}); return [r.status, (await r.json()).error]; }")
        assert forged[0] == 403 and "access control" in forged[1], forged
        page.click("#logout")
        page.wait_for_url(url + "/login")

        login(page, url, "operator")
        page.goto(url + "/tune/virtual-5")
        page.wait_for_function("() => !document.getElementById('tune').disabled",
                               timeout=20_000)
        page.select_option("#model", "identify")
        page.click("#predict")          # no identification yet: the page says so
        page.wait_for_function("() => /identification/.test(document.getElementById("
                               "'tune-msg').textContent)", timeout=30_000)
        page.select_option("#model", "declared")
        page.click("#predict")
        page.wait_for_selector("#plot-predicted .uplot", timeout=30_000)
        page.select_option("#model", "identify")
        page.click("#tune")
        page.wait_for_function("() => /ACCEPTED|REJECTED|FAILED/.test("
                               "document.getElementById('verdict').textContent)",
                               timeout=240_000)
        verdict = page.text_content("#verdict")
        assert verdict.startswith("ACCEPTED"), verdict
        page.wait_for_selector("#plot-measured .uplot", timeout=20_000)
        assert screenshot(page, tmp_path / "tune.png") > 1e-4
        page.goto(url + "/drives")
        want = str(svc.journal.verified("virtual-5").set_id)
        page.wait_for_function(f"() => {{ const r = document.querySelector("
                               f"'tr[data-drive=\"virtual-5\"]'); return r && "
                               f"r.children[7].textContent === '{want}'; }}",
                               timeout=30_000)
        assert want != "0"
        page.goto(url + "/events")                  # the job's commit, store and end
        page.wait_for_function("() => ['commit', 'store', 'job'].every(k => [...document."
                               "querySelectorAll('#events tbody tr')].some(r => "
                               "r.children[2].textContent === k))", timeout=20_000)
        assert screenshot(page, tmp_path / "events.png") > 1e-4
        page.goto(url + "/ident/virtual-5")
        page.wait_for_selector("#plot-pz .uplot", timeout=20_000)
        assert screenshot(page, tmp_path / "ident.png") > 1e-4
        assert not errors, errors


def test_demo_html_report_opens_from_disk_and_draws_every_figure(tmp_path):
    need_browser()
    from tuner.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--report", str(out), "--design-only"]) == 0
    text = (out / "index.html").read_text()
    figs = json.loads(text.split("const FIGURES = ", 1)[1].split(";</script>", 1)[0]
                      .replace("<\\/", "</"))
    with browser(tmp_path) as ctx:
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((out / "index.html").as_uri())
        page.wait_for_selector(".uplot", timeout=20_000)
        n = page.eval_on_selector_all(".uplot", "e => e.length")
        assert n == sum(len(f["axes"]) for f in figs) > 0
        assert page.eval_on_selector_all("canvas", "e => e.length") >= n
        assert screenshot(page, tmp_path / "report.png") > 1e-4
        assert not errors, errors
