"""The pytest plugin as a user sees it: the example of docs/testing.md, run for real."""
import pytest
import zenoh

from drive_emulator.testing import wait_until

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]


def test_lens_tunes_and_streams(servotwin_stack):
    st = servotwin_stack
    batch = st.next_telemetry("virtual-5")
    assert batch.statusword[-1] & 0x4F == 0x40
    reply = st.tune("virtual-5", {"method": "lpp-pzc", "model": "declared"})
    assert reply["ok"] and reply["result"]["verified"]
    params = st.get_json("virtual-5", "params")
    assert params["active_set"]["id"] == reply["result"]["committed"]["set_id"]


def test_my_client_sees_a_drive_die(servotwin_udp_drives, servotwin_service,
                                    servotwin_zenoh):
    emu = servotwin_udp_drives("5:lens", "6:arm")
    svc = servotwin_service(emu.bus_config, speed=1.0)
    z = servotwin_zenoh()
    gone = []
    z.liveliness().declare_subscriber(
        "servo/@v1/*/alive",
        lambda s: gone.append(str(s.key_expr)) if s.kind == zenoh.SampleKind.DELETE else None,
        history=True)
    assert wait_until(lambda: {"udp-5", "udp-6"} <= {svc.monitor.drive_name(n)
                                                    for n in svc.monitor.heartbeat.alive}, 10)
    emu.kill()
    assert wait_until(lambda: set(gone) == {"servo/@v1/udp-5/alive",
                                            "servo/@v1/udp-6/alive"}, 10)


def test_plugin_is_registered(pytestconfig):
    assert pytestconfig.pluginmanager.has_plugin("servotwin")
