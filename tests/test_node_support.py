"""The self-test of the test helpers: the leak check sees an open bus, groups are unique,
and a tuned udp_multicast socket hears its own group only."""
from __future__ import annotations

import can
import pytest

from support import leaked_buses, open_bus, unique_channel, unique_group

pytestmark = pytest.mark.bus


def test_leak_check_sees_an_open_bus():
    bus = open_bus(interface="virtual", channel=unique_channel())
    assert bus in leaked_buses()
    bus.shutdown()
    assert bus not in leaked_buses()


def test_unique_groups_differ():
    assert unique_group() != unique_group()


def test_sockets_hear_only_their_own_group(no_leaks):
    """Two groups on one port: with IP_MULTICAST_ALL off each bus hears its own only."""
    (g1, port), (g2, _) = unique_group(), unique_group()
    a = open_bus(interface="udp_multicast", channel=g1, port=port)
    b = open_bus(interface="udp_multicast", channel=g2, port=port)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"a", is_extended_id=False))
        got_a = a.recv(1.0)                      # its own echo
        assert got_a is not None and bytes(got_a.data) == b"a"
        assert b.recv(0.3) is None               # the other group stays quiet
    finally:
        a.shutdown()
        b.shutdown()
