"""Liveliness: the drive's ``alive`` token goes away within 3 heartbeat periods after the
drive process is killed, and comes back when it restarts (udp_multicast, subprocess)."""
import json
import queue
import time

import pytest
import zenoh

from drive_emulator.testing import wait_until

pytestmark = [pytest.mark.bus, pytest.mark.zenoh]


@pytest.mark.timeout(60)
def test_alive_token_follows_the_drive_process(servotwin_udp_drives, servotwin_service,
                                               servotwin_zenoh):
    emu = servotwin_udp_drives("5:lens")
    client = servotwin_zenoh()
    changes: queue.Queue = queue.Queue()
    client.liveliness().declare_subscriber(
        "servo/@v1/*/alive", lambda s: changes.put((time.monotonic(), str(s.key_expr), s.kind)),
        history=True)
    svc = servotwin_service(emu.bus_config, speed=1.0)

    def next_change(timeout):
        return changes.get(timeout=timeout)

    t, k, kind = next_change(10)
    assert (k, kind) == ("servo/@v1/udp-5/alive", zenoh.SampleKind.PUT)
    # the heartbeat period the service uses is the drive's own 0x1017 (read by SDO)
    assert wait_until(lambda: svc.monitor.heartbeat._nodes.get(5) is not None
                      and svc.monitor.heartbeat._nodes[5].learned, 10)
    period = svc.monitor.heartbeat.period(5)
    assert period == pytest.approx(1.0)
    events = []
    client.declare_subscriber("servo/@v1/udp-5/events",
                              lambda s: events.append(s.payload.to_bytes()))

    t_kill = time.monotonic()
    emu.kill()
    t, k, kind = next_change(3 * period + 2)
    assert (k, kind) == ("servo/@v1/udp-5/alive", zenoh.SampleKind.DELETE)
    print(f"alive token undeclared {t - t_kill:.2f} s after the kill "
          f"(heartbeat period {period:g} s)")
    assert [r for r in client.liveliness().get("servo/@v1/*/alive", timeout=1.0)
            if r.ok is not None] == []
    # the event is a separate sample from the token's DELETE: it may come just after it
    assert wait_until(lambda: any(b'"heartbeat_lost"' in e for e in events), 5)
    (lost,) = [json.loads(e) for e in events if b'"heartbeat_lost"' in e]
    assert lost["detail"]["timeout_s"] == pytest.approx(2 * period)   # consumer time
    # the spec, in the service's own clock rather than the test's: the loss is declared
    # 2 periods after the last heartbeat, which came at most 1 period before the kill,
    # so the token goes within 3 heartbeat periods of the kill
    since_last = lost["time"] - lost["detail"]["last_heartbeat"]
    assert 2 * period <= since_last < 3 * period

    emu.start()                                     # the same drives, a new process
    t, k, kind = next_change(10)
    assert (k, kind) == ("servo/@v1/udp-5/alive", zenoh.SampleKind.PUT)
    assert wait_until(lambda: any(b'"bootup"' in e for e in events), 5)
    # and telemetry flows again (the service NMT-started the rebooted drive)
    got = []
    client.declare_subscriber("servo/@v1/udp-5/telemetry", lambda s: got.append(1))
    assert wait_until(lambda: len(got) >= 2, 10)
