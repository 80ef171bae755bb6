"""Shared helpers of the node tests (buses that are always closed, designed controller
sets, unique channels) and the self-test of the leak check."""
from __future__ import annotations

import itertools
import os
import uuid
from typing import Iterator

import can
import pytest

from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner
from drive_emulator.node.runner import open_bus as open_config_bus
from drive_emulator.sim.drive import DriveConfig
from protocol.bus import BusConfig
from protocol.catalog import get_model
from protocol.od import DEFAULT_UDP_PORT

_OPEN: list[can.BusABC] = []
_PORTS = itertools.count(45000 + (os.getpid() % 500) * 20)


def open_bus(interface: str, channel: str, port: int = DEFAULT_UDP_PORT) -> can.BusABC:
    """A bus opened as the emulator opens its own (tuned), registered with the leak
    check."""
    bus = open_config_bus(BusConfig(interface, channel, port))
    _OPEN.append(bus)
    return bus


def leaked_buses() -> list[can.BusABC]:
    return [b for b in _OPEN if not getattr(b, "_is_shutdown", True)]


def unique_channel() -> str:
    return f"st-{uuid.uuid4().hex[:12]}"


def unique_group() -> tuple[str, int]:
    """A multicast group and port no other test (or process) of this run uses."""
    n = next(_PORTS)
    return f"239.74.{(n // 250) % 250 + 1}.{n % 250 + 1}", n


def lens_params(tau: float = 0.006) -> dict[str, float]:
    """A real LPP design for the lens (tuner.design), no feedforward."""
    from tuner.design.lpp import design_lens

    d = design_lens(get_model("lens"), tau)
    return {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz, "dz": 0.0, "ez": 0.0}


def make_node(node_id: int = 5, store=None, realtime: bool = False,
              params: dict[str, float] | None = None, plant: str = "lens") -> DriveNode:
    cfg = DriveConfig(plant=plant, structure="lpp", cycle_ratio=10, params=params)
    return DriveNode(NodeConfig(node_id, increments_per_unit=100.0, realtime=realtime),
                     servo_drive_factory(cfg), store)


@pytest.fixture
def no_leaks() -> Iterator[None]:
    before = set(map(id, leaked_buses()))
    yield
    leaked = [b for b in leaked_buses() if id(b) not in before]
    for b in leaked:
        b.shutdown()
    assert not leaked, f"test leaked {len(leaked)} bus(es)"


def served(bus: can.BusABC, nodes: list[DriveNode], realtime: bool = False,
           echoes: bool = False) -> NodeRunner:
    return NodeRunner(bus, nodes, realtime=realtime, echoes=echoes).start_thread()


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
