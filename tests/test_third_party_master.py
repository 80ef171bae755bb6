"""A third-party master on udp_multicast: canopen's BaseNode402 walks the CiA 402 state
machine of an emulated drive (its own process) through ``open_network(...,
filter_echoes=True)``; on a plain ``canopen.Network`` the same walk stalls, because the
bus hands canopen its own RPDO1 back and canopen then takes that PDO for a periodic one
and stops sending controlwords."""
from __future__ import annotations

from pathlib import Path

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from protocol import paramset
from support import lens_params
from tuner.master.bus import EchoFilteringNetwork, close_network, open_network

pytestmark = pytest.mark.bus

NODE = 5
EDS = str(Path(__file__).resolve().parents[1] / "protocol" / "servotwin.eds")


def _walk(net: canopen.Network) -> BaseNode402:
    drive = BaseNode402(NODE, EDS)
    net.add_node(drive)
    drive.sdo.RESPONSE_TIMEOUT = 2.0
    for attr in ("TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_SWITCH_STATE_FINAL",
                 "TIMEOUT_CHECK_TPDO", "TIMEOUT_SWITCH_OP_MODE"):
        setattr(drive, attr, 3.0)
    names = drive.sdo[0x2101].raw.split(",")
    p = lens_params()
    drive.sdo[0x2106].raw = paramset.pack([p[n] for n in names])
    drive.sdo[0x2102].raw = 1
    drive.sdo[0x1017].raw = 100
    drive.nmt.wait_for_heartbeat(3.0)
    drive.setup_402_state_machine()                  # reads the PDO maps by SDO
    drive.nmt.state = "OPERATIONAL"
    net.sync.start(0.002)
    drive.op_mode = "PROFILED POSITION"
    drive.state = "SWITCH ON DISABLED"
    drive.state = "OPERATION ENABLED"
    return drive


def test_base_node_402_walks_through_the_helper(servotwin_udp_drives):
    emu = servotwin_udp_drives("5:lens")
    net = open_network(emu.bus_config, filter_echoes=True)
    try:
        assert isinstance(net, EchoFilteringNetwork)
        drive = _walk(net)
        assert drive.state == "OPERATION ENABLED"
        drive.state = "SWITCH ON DISABLED"
        assert drive.state == "SWITCH ON DISABLED"
    finally:
        net.sync.stop()
        close_network(net)


@pytest.mark.slow
def test_without_the_filter_the_walk_stalls(servotwin_udp_drives):
    emu = servotwin_udp_drives("5:lens")
    net = open_network(emu.bus_config)               # a plain canopen.Network
    try:
        assert not isinstance(net, EchoFilteringNetwork)
        with pytest.raises(RuntimeError, match="[Tt]imeout"):
            _walk(net)
    finally:
        net.sync.stop()
        close_network(net)

