"""SYNC producer with a lockstep handshake, and simulated-time bookkeeping.

In lockstep mode a drive runs one communication cycle per SYNC and then sends its
synchronous TPDOs. The producer maps TPDO4 of each tracked drive to ``0x2400:1``
(cycles run, UNSIGNED32, transmission type 1: every SYNC), NMT-starts it, and for each
cycle sends one SYNC and waits until every tracked drive reports the expected cycle
count. When a report does not come within ``timeout``:

* the drive's cycle counter is read by SDO: one ahead means the SYNC ran and only the
  TPDO was lost (go on); unchanged means the SYNC was lost: it is sent again (at most
  ``max_resends`` times in a row); anything else is a protocol error;
* the drives' boot-up / heartbeat monitors are checked (a reboot stops everything).

A SYNC is never resent when a drive already ran the cycle, so a lost frame never runs
a cycle twice. :meth:`SyncProducer.close` restores TPDO4's previous configuration.
Real-time drives (0x2010:6 = 1) pace themselves: :meth:`advance` then waits for the
cycle counter instead of sending SYNCs.
"""
from __future__ import annotations

import struct
import threading
import time
from dataclasses import dataclass
from typing import Sequence

import canopen

from protocol.errors import ConfigError, ProtocolError, ServotwinTimeoutError
from protocol.od import pdo_mapping
from tuner.master.client import DriveClient

_MAP_CYCLES = pdo_mapping(0x2400, 1, 32)        # cycles run, UNSIGNED32


@dataclass(frozen=True)
class _Tpdo4:
    cob: int
    trans: int
    n: int
    maps: tuple[int, ...]


class SyncProducer:
    """Lockstep SYNC producer for the drives in ``clients``.

    Parameters
    ----------
    network : canopen.Network
    clients : sequence of DriveClient
        Drives whose cycle reports are awaited (others on the bus simply follow SYNC).
    cycle : float
        Communication cycle k Ts [s] (for the simulated-time count).
    timeout : float
        Wait for the reports of one cycle [s].
    max_resends : int
        Consecutive SYNC resends before giving up.
    realtime : bool
        The drives pace themselves (no SYNC sent by :meth:`advance`).
    """

    def __init__(self, network: canopen.Network, clients: Sequence[DriveClient],
                 cycle: float, timeout: float = 0.25, max_resends: int = 5,
                 realtime: bool = False) -> None:
        if not clients:
            raise ConfigError("the SYNC producer needs at least one drive to track")
        if not cycle > 0:
            raise ConfigError(f"cycle (={cycle!r}) must be > 0 s")
        self.network = network
        self.clients = list(clients)
        self.cycle = float(cycle)
        self.timeout = float(timeout)
        self.max_resends = int(max_resends)
        self.realtime = realtime
        self.cycles_sent = 0
        self.syncs_resent = 0
        self.tpdos_lost = 0
        self._cond = threading.Condition()
        self._count: dict[int, int] = {}
        self._expected: dict[int, int] = {}
        self._saved: dict[int, _Tpdo4] = {}
        self._ready = False

    # ---------------------------------------------------------------- setup
    def _on_tpdo4(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 4:
            return
        nid = can_id - 0x480
        (c,) = struct.unpack_from("<I", bytes(data))
        with self._cond:
            self._count[nid] = c
            self._cond.notify_all()

    def setup(self) -> None:
        """Map TPDO4 to the cycle counter on every tracked drive and NMT-start them."""
        for cl in self.clients:
            nid = cl.node_id
            saved = _Tpdo4(cob=cl.read(0x1803, 1), trans=cl.read(0x1803, 2),
                           n=cl.read(0x1A03, 0),
                           maps=tuple(cl.read(0x1A03, i) for i in range(1, 9)))
            self._saved[nid] = saved
            cl.write(0x1803, 1, (saved.cob & 0x7FF) | 0x80000000)     # invalidate
            cl.write(0x1A03, 0, 0)
            cl.write(0x1A03, 1, _MAP_CYCLES)
            cl.write(0x1A03, 0, 1)
            cl.write(0x1803, 2, 1)                                    # every SYNC
            cl.write(0x1803, 1, 0x480 + nid)                          # valid
            self.network.subscribe(0x480 + nid, self._on_tpdo4)
            cl.nmt_start()
            self._expected[nid] = cl.cycles_run()
        self._ready = True

    def close(self) -> None:
        """Restore TPDO4 as found (best effort; the drive may be gone)."""
        for cl in self.clients:
            nid = cl.node_id
            try:
                self.network.unsubscribe(0x480 + nid, self._on_tpdo4)
            except Exception:  # noqa: BLE001
                pass
            s = self._saved.pop(nid, None)
            if s is None:
                continue
            try:
                cl.write(0x1803, 1, (s.cob & 0x7FF) | 0x80000000)
                cl.write(0x1A03, 0, 0)
                for i, m in enumerate(s.maps, 1):
                    if i <= s.n:
                        cl.write(0x1A03, i, m)
                cl.write(0x1A03, 0, s.n)
                cl.write(0x1803, 2, s.trans)
                cl.write(0x1803, 1, s.cob)
            except Exception:  # noqa: BLE001 - the drive may have rebooted
                pass
        self._ready = False

    # ---------------------------------------------------------------- cycles
    @property
    def simulated_time(self) -> float:
        """Cycles run by this producer x the cycle [s]."""
        return self.cycles_sent * self.cycle

    def advance(self, n: int, what: str = "") -> None:
        """Run ``n`` communication cycles (lockstep handshake, see module docstring)."""
        if not self._ready:
            raise ProtocolError("SyncProducer.setup() first")
        if self.realtime:
            self._wait_realtime(n, what)
            return
        for _ in range(int(n)):
            self._one(what)

    def _one(self, what: str) -> None:
        want = {nid: (c + 1) & 0xFFFFFFFF for nid, c in self._expected.items()}
        resends = 0
        while True:
            self.network.send_message(0x080, b"")
            if self._wait(want, self.timeout):
                break
            for cl in self.clients:
                cl.check_alive(what or "a SYNC cycle")
            ran = {cl.node_id: cl.cycles_run() for cl in self.clients}
            if all(ran[nid] == want[nid] for nid in want):
                self.tpdos_lost += 1
                break
            if all(ran[nid] == self._expected[nid] for nid in want):
                resends += 1
                self.syncs_resent += 1
                if resends > self.max_resends:
                    raise ServotwinTimeoutError(
                        f"no drive ran a cycle after {resends} SYNCs"
                        f"{' during ' + what if what else ''}")
                continue
            raise ProtocolError(f"drive cycle counters {ran} do not match the expected "
                                f"{want} (a cycle ran without our SYNC, or twice)")
        self._expected = want
        self.cycles_sent += 1

    def _wait(self, want: dict[int, int], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if all(self._count.get(nid) == c for nid, c in want.items()):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)

    def _wait_realtime(self, n: int, what: str) -> None:
        want = {nid: (c + int(n)) & 0xFFFFFFFF for nid, c in self._expected.items()}
        deadline = time.monotonic() + n * self.cycle * 3 + 2.0
        while True:
            ran = {cl.node_id: cl.cycles_run() for cl in self.clients}
            if all(((ran[nid] - want[nid]) & 0xFFFFFFFF) < 1 << 31 for nid in want):
                break
            for cl in self.clients:
                cl.check_alive(what)
            if time.monotonic() > deadline:
                raise ServotwinTimeoutError(f"real-time drives did not run {n} cycles in time")
            time.sleep(min(0.05, self.cycle * n))
        self._expected = ran
        self.cycles_sent += int(n)
