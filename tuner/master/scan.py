"""``scan``: which CANopen nodes are on the bus, and what the servotwin drives are.

Active search (an SDO read of 0x1000 to every node id 1..127, canopen's ``NodeScanner``)
plus whatever heartbeats, SDO responses, PDOs and EMCY frames arrive meanwhile; then
each responder is read by SDO (identity, plant, loop structure, active set).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import canopen

from protocol.errors import ConfigError, ServotwinError
from protocol.od import DEVICE_TYPE
from tuner.commissioning.records import Identity
from tuner.master.client import DriveClient


@dataclass(frozen=True)
class ScanEntry:
    """One node found on the bus.

    Attributes
    ----------
    node_id : int
    identity : Identity or None
        None when the node does not answer the identity reads.
    servo_drive : bool
        Device type 0x00020192 (CiA 402 servo drive).
    plant, structure : str
        Simulated plant and controller structure (servotwin drives; else "").
    set_id, crc32, n_params : int
        Active controller set.
    error : str
        What could not be read.
    """

    node_id: int
    identity: Identity | None
    servo_drive: bool
    plant: str = ""
    structure: str = ""
    set_id: int = 0
    crc32: int = 0
    n_params: int = 0
    error: str = ""


def scan(network: canopen.Network, listen_s: float = 0.5, limit: int = 127,
         sdo_timeout: float = 0.2) -> tuple[ScanEntry, ...]:
    """Find the nodes on ``network`` and describe them (sorted by node id).

    Parameters
    ----------
    listen_s : float
        How long to collect answers after the search frames [s].
    limit : int
        Highest node id probed (1..127).
    """
    if not 1 <= limit <= 127:
        raise ConfigError(f"limit (={limit!r}) must be in [1, 127]")
    network.scanner.reset()
    network.scanner.search(limit)
    time.sleep(listen_s)
    out = []
    for nid in sorted(set(network.scanner.nodes)):
        cl = DriveClient(network, nid, sdo_timeout=sdo_timeout, retries=1)
        try:
            out.append(_describe(cl))
        finally:
            cl.close()
    return tuple(out)


def _describe(cl: DriveClient) -> ScanEntry:
    nid = cl.node_id
    try:
        ident = cl.identity()
    except ServotwinError as err:
        return ScanEntry(nid, None, False, error=str(err))
    if ident.device_type != DEVICE_TYPE:
        return ScanEntry(nid, ident, False)
    try:
        sid, crc, n = cl.read(0x2103, 1), cl.read(0x2103, 2), cl.read(0x2103, 3)
        return ScanEntry(nid, ident, True, plant=cl.plant_name(),
                         structure=str(cl.read(0x2010, 8)), set_id=sid, crc32=crc,
                         n_params=n)
    except ServotwinError as err:
        return ScanEntry(nid, ident, True, error=str(err))
