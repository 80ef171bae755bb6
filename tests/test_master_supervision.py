"""The master's side of node guarding (tuner.master.supervision): the commissioning run
and the service send a heartbeat and tell the drives they master to watch it (0x1016),
put the entries back when they end cleanly, and a master that dies leaves the drive to
its abort connection option (0x6007 = 1: fault, EMCY 0x8130)."""
from __future__ import annotations

import can
import pytest

from drive_emulator.cli import NodeSpec, build_node
from drive_emulator.node.runner import NodeRunner
from drive_emulator.testing import wait_until
from protocol.bus import BusConfig
from protocol.catalog import get_model
from protocol.od import Index, State402
from support import unique_channel
from tuner.commissioning.design import design_lpp_pzc
from tuner.commissioning.options import CommissionOptions
from tuner.master.bus import close_network, open_network
from tuner.master.client import DriveClient
from tuner.master.commission import commission
from tuner.master.supervision import (
    CONSUMER_TIME_MS, MASTER_NODE_ID, MasterHeartbeat, MasterWatch, consumer_entry,
)

pytestmark = pytest.mark.bus

ENTRY = consumer_entry()
LENS = design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params


def test_the_entry():
    assert ENTRY == (127 << 16) | 1500 == (MASTER_NODE_ID << 16) | CONSUMER_TIME_MS
    assert consumer_entry(9, 250) == 0x000900FA


@pytest.fixture
def rig():
    ch = unique_channel()
    node = build_node(NodeSpec(5, "lens", params=LENS), 1e-2, False)
    bus = can.Bus(interface="virtual", channel=ch)
    runner = NodeRunner(bus, [node]).start_thread()
    net = open_network(BusConfig("virtual", ch))
    try:
        yield node, net
    finally:
        close_network(net)
        runner.stop()
        bus.shutdown()
        assert runner.error is None


def test_watch_keeps_the_users_entry(rig):
    node, net = rig
    client = DriveClient(net, 5)
    try:
        client.write(Index.HEARTBEAT_CONSUMER, 1, consumer_entry(9, 300))   # the user's
        watch = MasterWatch(client)
        assert watch.arm() and watch.sub == 2                  # a free entry, not theirs
        assert node.values[(Index.HEARTBEAT_CONSUMER, 2)] == ENTRY
        assert watch.arm()                                     # again: same entry
        watch.release()
        assert [node.values[(Index.HEARTBEAT_CONSUMER, i)] for i in (1, 2)] == \
            [consumer_entry(9, 300), 0]
        client.write(Index.HEARTBEAT_CONSUMER, 3, ENTRY)       # left by an earlier run
        stale = MasterWatch(client)
        assert stale.arm() and stale.sub == 3
        stale.release()
        assert node.values[(Index.HEARTBEAT_CONSUMER, 3)] == 0
    finally:
        client.close()


def test_commission_watches_and_releases(rig):
    node, net = rig
    seen = []

    def progress(step: str, msg: str) -> None:
        if step == "verify" and msg == "start":
            seen.append((node.values[(Index.HEARTBEAT_CONSUMER, 1)],
                         node.heartbeat.next_deadline(0.0) is not None,
                         MasterHeartbeat.of(net).running))

    res = commission(net, 5, CommissionOptions(model="declared", store=False), progress)
    assert res.status == "accepted", res.reason
    assert seen == [(ENTRY, True, True)]            # armed, beating, monitored mid-run
    assert node.values[(Index.HEARTBEAT_CONSUMER, 1)] == 0
    assert not MasterHeartbeat.of(net).running
    assert node.state402 not in (State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE)


def test_a_master_that_dies_faults_the_enabled_drive(rig):
    node, net = rig
    client = DriveClient(net, 5)
    hb = MasterHeartbeat.of(net)
    hb.acquire()
    try:
        assert MasterWatch(client).arm()
        assert wait_until(lambda: node.heartbeat.next_deadline(0.0) is not None, 5)
        client.write(Index.CONTROLWORD, 0, 0x06)
        client.write(Index.CONTROLWORD, 0, 0x07)
        client.write(Index.CONTROLWORD, 0, 0x0F)
        assert node.state402 is State402.OPERATION_ENABLED
        hb.release()                                # the master's heartbeat ends
        assert wait_until(lambda: node.state402 is State402.FAULT, 5)
        assert node.values[(Index.ERROR_CODE, 0)] == 0x8130
        assert client.read(Index.ERROR_FIELD, 1) & 0xFFFF == 0x8130
    finally:
        hb.release()
        client.close()


@pytest.mark.zenoh
def test_the_service_watches_and_releases(servotwin_virtual_drives, servotwin_service):
    drives = servotwin_virtual_drives("5:lens")
    node = drives.nodes[0]
    svc = servotwin_service(drives.bus_config)
    assert wait_until(lambda: node.values[(Index.HEARTBEAT_CONSUMER, 1)] == ENTRY, 10)
    assert wait_until(lambda: node.heartbeat.next_deadline(0.0) is not None, 5)
    svc.close()
    assert node.values[(Index.HEARTBEAT_CONSUMER, 1)] == 0
