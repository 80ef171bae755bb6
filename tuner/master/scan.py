"""``scan``: which CANopen nodes are on the bus, and what the servotwin drives are.

Active search (an SDO read of 0x1000 to every node id 1..127, canopen's ``NodeScanner``)
plus whatever heartbeats, SDO responses, PDOs and EMCY frames arrive meanwhile; then
each responder is read by SDO (identity, plant, loop structure, active set, and the bus
load its configuration declares in 0x2400:8-10). :func:`bus_load` adds the drives up:
their own frames plus the SYNC once.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import canopen

from protocol.errors import ConfigError, ServotwinError
from protocol.od import DEVICE_TYPE, Index, Statistic
from tuner.commissioning.records import Identity
from tuner.master.client import DriveClient
from tuner.master.supervision import MASTER_NODE_ID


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
    bus_bits, sync_bits, bitrate : int or None
        0x2400:8-10: bit/s of the drive's configured frames and of its SYNC, and the
        bitrate they are computed for (None: the drive does not declare them).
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
    bus_bits: int | None = None
    sync_bits: int | None = None
    bitrate: int | None = None
    error: str = ""


@dataclass(frozen=True)
class BusLoad:
    """The load the drives' configurations put on their bus together.

    Attributes
    ----------
    drives : int
        Drives that declare their load.
    bits_per_s : int
        Their frames plus one SYNC stream (the largest of theirs) [bit/s].
    bitrate : int
        The bus bitrate the drives declare (the lowest, if they differ) [bit/s].
    load_pct : float
        ``bits_per_s / bitrate`` [%].
    fits : bool
        The load is within the bitrate.
    """

    drives: int
    bits_per_s: int
    bitrate: int
    load_pct: float
    fits: bool


def bus_load(entries: tuple[ScanEntry, ...]) -> BusLoad | None:
    """Add up the declared loads of ``entries`` (pure); None when no drive declares one."""
    known = [e for e in entries if e.bus_bits is not None and e.sync_bits is not None
             and e.bitrate]
    if not known:
        return None
    bits = sum(int(e.bus_bits or 0) for e in known) + max(int(e.sync_bits or 0) for e in known)
    bitrate = min(int(e.bitrate or 0) for e in known)
    pct = 100.0 * bits / bitrate
    return BusLoad(len(known), bits, bitrate, round(pct, 2), bits <= bitrate)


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
    for nid in sorted(set(network.scanner.nodes) - {MASTER_NODE_ID}):   # not a drive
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
        plant, structure = cl.plant_name(), str(cl.read(0x2010, 8))
    except ServotwinError as err:
        return ScanEntry(nid, ident, True, error=str(err))
    load: list[int | None]
    try:
        load = [int(cl.read(Index.STATISTICS, s)) for s in
                (Statistic.BUS_BITS, Statistic.SYNC_BITS, Statistic.BITRATE)]
    except ServotwinError:
        load = [None, None, None]                # a drive that does not declare its load
    return ScanEntry(nid, ident, True, plant=plant, structure=structure, set_id=sid,
                     crc32=crc, n_params=n, bus_bits=load[0], sync_bits=load[1],
                     bitrate=load[2])
