"""The master's side of node guarding: its heartbeat, and the drives told to watch it.

A servotwin master (a commissioning run, the service) sends a heartbeat as node
:data:`MASTER_NODE_ID` (CAN id ``0x700 + 127``, state OPERATIONAL) every
:data:`HEARTBEAT_PERIOD` and writes a heartbeat-consumer entry for itself into each drive
it masters (0x1016, ``node id << 16 | time [ms]``, :data:`CONSUMER_TIME_MS`). When the
master dies -- killed, hung, unplugged -- its heartbeat stops and the drive reacts by its
abort connection option code 0x6007 (default: fault) instead of holding an unverified
controller set in OPERATION ENABLED. A master that ends cleanly puts the drive's entry
back first (:meth:`MasterWatch.release`), then stops beating.

The consumer time is 7.5 producer periods: a loaded host that stalls the master for a
second is not a lost master; a dead one is noticed within 1.5 s.
"""
from __future__ import annotations

import threading
from typing import Any

import canopen

from protocol.errors import ServotwinError
from protocol.od import HEARTBEAT_CONSUMERS, FunctionCode, Index, NmtState

#: The node id of a servotwin master's heartbeat (drives use 1..126 beside it; the
#: service and ``tuner scan`` do not take it for a drive).
MASTER_NODE_ID = 127
#: Heartbeat producer period of the master [s].
HEARTBEAT_PERIOD = 0.2
#: Heartbeat consumer time the master writes into a drive's 0x1016 [ms].
CONSUMER_TIME_MS = 1500


def consumer_entry(node_id: int = MASTER_NODE_ID, time_ms: int = CONSUMER_TIME_MS) -> int:
    """A 0x1016 entry: monitor ``node_id`` with ``time_ms`` (pure)."""
    return (int(node_id) & 0xFF) << 16 | (int(time_ms) & 0xFFFF)


class MasterHeartbeat:
    """The master heartbeat on one network, shared by its users (reference counted): the
    first :meth:`acquire` starts it, the last :meth:`release` stops it."""

    # one per network in use, by id (a canopen.Network is a mapping: not hashable); the
    # last release drops the entry
    _of: dict[int, "MasterHeartbeat"] = {}
    _of_lock = threading.Lock()

    def __init__(self, network: canopen.Network, node_id: int = MASTER_NODE_ID,
                 period: float = HEARTBEAT_PERIOD) -> None:
        self.network = network
        self.node_id = node_id
        self.period = period
        self._users = 0
        self._task: Any = None
        self._lock = threading.Lock()

    @classmethod
    def of(cls, network: canopen.Network) -> "MasterHeartbeat":
        """The heartbeat of ``network`` (one per network)."""
        with cls._of_lock:
            hb = cls._of.get(id(network))
            if hb is None or hb.network is not network:
                hb = cls._of[id(network)] = cls(network)
            return hb

    @property
    def running(self) -> bool:
        return self._task is not None

    def acquire(self) -> None:
        with self._lock:
            self._users += 1
            if self._task is None:
                self._task = self.network.send_periodic(
                    FunctionCode.HEARTBEAT + self.node_id, bytes([NmtState.OPERATIONAL]),
                    self.period)

    def release(self) -> None:
        with self._lock:
            self._users = max(0, self._users - 1)
            if self._users == 0 and self._task is not None:
                task, self._task = self._task, None
                try:
                    task.stop()
                except Exception:  # noqa: BLE001 - the bus may be closing
                    pass
        if self._users == 0:
            with self._of_lock:
                if self._of.get(id(self.network)) is self:
                    del self._of[id(self.network)]


class MasterWatch:
    """A drive told to watch the master's heartbeat (one 0x1016 entry).

    Parameters
    ----------
    client : DriveClient
        The drive (its SDO channel).
    entry : int
        The 0x1016 value to write (:func:`consumer_entry`).

    :meth:`arm` picks the entry that already names the master, else a free one, else
    sub-index 1, and remembers what it held; :meth:`release` writes that back -- 0 when
    it named the master already (an entry an earlier run left, e.g. saved by 0x1010 while
    armed, is not a setting of the user's). A drive without 0x1016 is left alone
    (``armed`` stays False).
    """

    def __init__(self, client: Any, entry: int = consumer_entry()) -> None:
        #: the drive's client (a caller may give a fresh one before each arm / release)
        self.client = client
        self.entry = int(entry)
        self.sub: int | None = None
        self.previous = 0

    @property
    def armed(self) -> bool:
        return self.sub is not None

    def arm(self) -> bool:
        """Write the entry; False when the drive has no heartbeat consumer (or refuses
        the entry). Armed
        again (after the drive rebooted), it keeps what the entry held first."""
        if self.sub is not None:
            try:
                self.client.write(Index.HEARTBEAT_CONSUMER, self.sub, self.entry)
                return True
            except ServotwinError:
                return False
        nid = (self.entry >> 16) & 0xFF
        try:
            values = [int(self.client.read(Index.HEARTBEAT_CONSUMER, i))
                      for i in range(1, HEARTBEAT_CONSUMERS + 1)]
        except ServotwinError:
            return False
        subs = [i for i, v in enumerate(values, 1) if (v >> 16) & 0xFF == nid] or \
            [i for i, v in enumerate(values, 1) if not v & 0xFFFF or not v >> 16] or [1]
        sub = subs[0]
        try:
            self.client.write(Index.HEARTBEAT_CONSUMER, sub, self.entry)
        except ServotwinError:                      # refused: the drive is not watched
            return False
        old = values[sub - 1]
        self.sub, self.previous = sub, 0 if (old >> 16) & 0xFF == nid else old
        return True

    def release(self) -> None:
        """Put the entry back (best effort: the drive may be gone)."""
        if self.sub is None:
            return
        sub, self.sub = self.sub, None
        try:
            self.client.write(Index.HEARTBEAT_CONSUMER, sub, self.previous)
        except ServotwinError:
            pass
