"""The bus clock: the one SYNC producer of a bus, shared by telemetry and every job.

One :class:`BusClock` per bus, driven by the bus loop's thread (it never blocks there):
the loop asks :meth:`BusClock.due` whether a SYNC is to go out now, tells
:meth:`BusClock.sent` when one did, and feeds it every received frame
(:meth:`BusClock.on_frame`). Jobs (in their own threads) ask it for cycles of their
drive (:meth:`BusClock.advance`) and never send a SYNC themselves.

Lockstep handshake. A tracked drive (:meth:`BusClock.track`) has its TPDO4 mapped to its
cycle counter 0x2400:1 (UNSIGNED32, transmission type 1: after every SYNC); the clock
reads the counters. A cycle is complete when every live tracked drive reported a new
count and the loop's other condition holds (the service's monitor: every drive's
synchronous TPDOs are in), or after ``lockstep_timeout``; only then goes the next SYNC.
No SYNC is ever resent: a drive that lost a SYNC ran no cycle and still counts as
wanting one (its counter says so), one whose TPDO was lost shows two cycles at its next
report. A tracked drive silent for :data:`STALL_CYCLES` cycles is no longer waited for
(until it reports again).

Production:

* **free run** (``free_run``, the service): cycles go out continuously, paced at
  ``speed`` x real time (``speed=None``: as fast as the drives answer);
* **on demand** (while a job holds the clock -- :meth:`BusClock.hold` -- or always when
  ``free_run`` is off, ``tuner commission``): cycles go out only while a job waits for
  some, as fast as the drives answer; between a job's SDO exchanges the bus stands still,
  so one job on a bus runs exactly as it would alone;
* **realtime**: SYNC every cycle of wall clock (the drives pace themselves); a job's
  :meth:`advance` waits for its drive's counter.

Several jobs on different drives of one bus share the cycles: each waits for its own
drive's counter to advance by the cycles it asked for, counted from the first SYNC sent
after the request; the clock runs while any of them waits (the others' drives run those
cycles too, at rest between the steps of their workflow).
"""
from __future__ import annotations

import contextlib
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol

from protocol.errors import ConfigError, ProtocolError, ServotwinError, ServotwinTimeoutError
from protocol.od import pdo_mapping

SYNC_MODES = ("lockstep", "realtime", "off")
MAP_CYCLES = pdo_mapping(0x2400, 1, 32)        # cycles run, UNSIGNED32
COUNTER_COB = 0x480                            # TPDO4 of node n: 0x480 + n
#: consecutive cycles without a report after which a tracked drive is not waited for
STALL_CYCLES = 3
_U32 = struct.Struct("<I")


class ClockStopped(ServotwinError):
    """The bus clock stopped (the service is closing): a waiting job ends."""


@dataclass(frozen=True)
class SyncSettings:
    """How the bus clock produces SYNC.

    Parameters
    ----------
    mode : str
        ``lockstep``, ``realtime`` or ``off``.
    cycle : float
        Communication cycle [s] (1 ms: 1 kHz telemetry).
    speed : float or None
        Lockstep free run: pace at ``speed`` x real time; None = as fast as the drives
        answer. (Cycles a job asks for always run as fast as the drives answer.)
    lockstep_timeout : float
        Lockstep: longest wait for a cycle's TPDOs before the next SYNC [s].
    max_cycles : int or None
        Stop producing SYNC after this many (tests, benchmarks).
    free_run : bool
        Produce cycles while no job asks for them (the service); off: only on demand
        (``tuner commission``).
    max_silent : int
        A waiting job gives up after this many cycles in a row without its drive
        running one (lost SYNCs or a drive gone).
    """

    mode: str = "lockstep"
    cycle: float = 1e-3
    speed: float | None = 1.0
    lockstep_timeout: float = 0.1
    max_cycles: int | None = None
    free_run: bool = True
    max_silent: int = 20

    def __post_init__(self) -> None:
        if self.mode not in SYNC_MODES:
            raise ConfigError(f"sync mode (={self.mode!r}) must be one of {list(SYNC_MODES)}")
        if not (isinstance(self.cycle, (int, float)) and 1e-4 <= self.cycle <= 1.0):
            raise ConfigError(f"cycle (={self.cycle!r}) must be in [0.0001, 1] s")
        if self.speed is not None and not self.speed > 0:
            raise ConfigError(f"speed (={self.speed!r}) must be > 0 (or None: unpaced)")
        if not 0 < self.lockstep_timeout <= 10:
            raise ConfigError(f"lockstep timeout (={self.lockstep_timeout!r}) must be in "
                              "(0, 10] s")
        if self.max_cycles is not None and (not isinstance(self.max_cycles, int)
                                            or self.max_cycles < 0):
            raise ConfigError(f"max cycles (={self.max_cycles!r}) must be an integer >= 0")
        if not isinstance(self.max_silent, int) or self.max_silent < 1:
            raise ConfigError(f"max silent cycles (={self.max_silent!r}) must be an "
                              "integer >= 1")


class SdoDrive(Protocol):
    """What the clock needs of a drive client to map its handshake TPDO."""

    node_id: int

    def read(self, index: int, subindex: int = 0) -> Any: ...

    def write(self, index: int, subindex: int, value: Any) -> None: ...

    def nmt_start(self) -> None: ...

    def check_alive(self, what: str = "") -> None: ...


@dataclass(frozen=True)
class _Tpdo4:
    cob: int
    trans: int
    n: int
    maps: tuple[int, ...]


@dataclass
class _Node:
    node: int
    count: int | None = None          # unwrapped counter of the last report
    at_send: int | None = None        # count when the last SYNC went out
    silent: int = 0                   # cycles in a row without a report
    users: int = 0                    # track() calls not yet released
    saved: _Tpdo4 | None = None
    reports: int = 0
    suspended: bool = False           # TPDO4 put back for a store: not waited for


@dataclass
class _Waiter:
    node: int | None                  # None: counts SYNC cycles (an untracked drive)
    n: int
    after: int                        # cycles closed when it was made
    base: int | None = None
    done: bool = False
    silent_since: int = 0


@dataclass
class ClockStats:
    sent: int = 0                     # SYNCs sent
    late: int = 0                     # cycles closed by the timeout
    closed: int = 0                   # cycles closed
    demanded: int = 0                 # cycles asked for by jobs


def _is_handshake(t: _Tpdo4) -> bool:
    return t.n == 1 and t.maps[0] == MAP_CYCLES and not t.cob & 0x80000000 and t.trans == 1


def _write_tpdo4(client: SdoDrive, t: _Tpdo4) -> None:
    """Re-map TPDO4 per CiA 301: invalidate, mapping count 0, entries, count, type,
    COB-ID (valid)."""
    client.write(0x1803, 1, (t.cob & 0x7FF) | 0x80000000)
    client.write(0x1A03, 0, 0)
    for i, m in enumerate(t.maps, 1):
        if i <= t.n:
            client.write(0x1A03, i, m)
    client.write(0x1A03, 0, t.n)
    client.write(0x1803, 2, t.trans)
    client.write(0x1803, 1, t.cob)


class BusClock:
    """The SYNC producer of one bus (see the module docstring).

    Parameters
    ----------
    sync : SyncSettings
    clock : callable
        Monotonic time [s].
    """

    def __init__(self, sync: SyncSettings = SyncSettings(),
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sync = sync
        self.clock = clock
        self.stats = ClockStats()
        self._cond = threading.Condition()
        self._nodes: dict[int, _Node] = {}
        self._waiters: list[_Waiter] = []
        self._holders = 0
        self._in_flight = False
        self._sent_at = 0.0
        self._next_due = clock()
        self._aborted: str | None = None
        period = sync.cycle if sync.speed is None else sync.cycle / sync.speed
        self._period = sync.cycle if sync.mode == "realtime" else period

    # ================================================================ loop side
    @property
    def sent_count(self) -> int:
        return self.stats.sent

    def on_frame(self, can_id: int, data: bytes) -> None:
        """Every received frame (loop thread); the handshake counters are taken."""
        nid = can_id - COUNTER_COB
        if not 1 <= nid <= 127 or len(data) < 4:
            return
        with self._cond:
            n = self._nodes.get(nid)
            if n is None or n.users <= 0 or n.suspended:
                return
            raw = _U32.unpack_from(bytes(data))[0]
            if n.count is None:
                n.count = raw
            else:
                step = (raw - n.count) & 0xFFFFFFFF
                n.count = n.count + step if step < 1 << 31 else raw   # back: a reset
            n.silent = 0
            n.reports += 1
            self._cond.notify_all()

    def _tracked_complete(self) -> bool:
        return all(n.count is not None and n.count != n.at_send
                   for n in self._nodes.values()
                   if n.users > 0 and n.silent < STALL_CYCLES and not n.suspended)

    def due(self, now: float, others_complete: bool = True, ready: bool = True) -> float | None:
        """0: send a SYNC now; > 0: look again within that many seconds; None: nothing to
        send until something changes (look again soon). ``others_complete``: the loop's
        own condition for the cycle in flight (the monitor's TPDOs are in); ``ready``:
        some drive is operational (free run starts only then)."""
        s = self.sync
        if s.mode == "off" or (s.max_cycles is not None and self.stats.sent >= s.max_cycles):
            return None
        with self._cond:
            if s.mode == "realtime":
                if self._in_flight:
                    self._close_cycle(late=False)
                return max(0.0, self._next_due - now)
            if self._in_flight:
                if self._tracked_complete() and others_complete:
                    self._close_cycle(late=False)
                elif now - self._sent_at > s.lockstep_timeout:
                    self._close_cycle(late=True)
                else:
                    return None
            demand = any(not w.done for w in self._waiters)
            if self._holders or not s.free_run:
                return 0.0 if demand else None
            if demand:
                return 0.0
            if not ready:
                return None
            if s.speed is None:
                return 0.0
            return max(0.0, self._next_due - now)

    def sent(self, now: float) -> None:
        """A SYNC went out (loop thread, right after sending it)."""
        with self._cond:
            self.stats.sent += 1
            self._sent_at = now
            self._in_flight = True
            for n in self._nodes.values():
                n.at_send = n.count
            if self.sync.mode == "realtime":
                self._next_due += self._period
                if self._next_due < now:            # overrun: restart the schedule
                    self.stats.late += 1
                    self._next_due = now + self._period
            else:
                self._next_due = max(self._next_due + self._period, now)

    def _close_cycle(self, late: bool) -> None:
        """The cycle in flight is over (lock held): waiters advance."""
        self._in_flight = False
        self.stats.closed += 1
        if late:
            self.stats.late += 1
            for n in self._nodes.values():
                if n.users > 0 and (n.count is None or n.count == n.at_send):
                    n.silent += 1
        for w in self._waiters:
            if w.done:
                continue
            if w.base is None:
                w.base = self._count_of(w.node)
                continue
            if self._count_of(w.node) - w.base >= w.n:
                w.done = True
        self._cond.notify_all()

    def _count_of(self, node: int | None) -> int:
        if node is None:
            return self.stats.closed
        n = self._nodes.get(node)
        return n.count if n is not None and n.count is not None else 0

    # ================================================================ job side
    def counter(self, node: int) -> int | None:
        """The last cycle count ``node`` reported (None: not tracked or not yet)."""
        with self._cond:
            n = self._nodes.get(node)
            return None if n is None else n.count

    def tracked(self, node: int) -> bool:
        with self._cond:
            n = self._nodes.get(node)
            return n is not None and n.users > 0

    def track(self, client: SdoDrive) -> None:
        """Map ``client``'s TPDO4 to its cycle counter (saving what was there) and
        NMT-start it; nested calls count (one mapping)."""
        nid = client.node_id
        with self._cond:
            n = self._nodes.setdefault(nid, _Node(nid))
            if n.users > 0:
                n.users += 1
                return
        saved = _Tpdo4(cob=client.read(0x1803, 1), trans=client.read(0x1803, 2),
                       n=client.read(0x1A03, 0),
                       maps=tuple(client.read(0x1A03, i) for i in range(1, 9)))
        if not _is_handshake(saved):
            _write_tpdo4(client, _Tpdo4(COUNTER_COB + nid, 1, 1, (MAP_CYCLES,)))
        client.nmt_start()
        count = int(client.read(0x2400, 1))
        with self._cond:
            n.saved = saved
            n.users += 1
            n.count = count if n.count is None else n.count
            n.at_send = n.count
            n.silent = 0

    def release(self, client: SdoDrive) -> None:
        """Undo :meth:`track` (the last release restores TPDO4 as found; best effort:
        the drive may be gone)."""
        nid = client.node_id
        with self._cond:
            n = self._nodes.get(nid)
            if n is None or n.users <= 0:
                return
            n.users -= 1
            if n.users > 0:
                return
            s, n.saved = n.saved, None
            n.count = None
            self._cond.notify_all()
        if s is None or _is_handshake(s):
            return                                 # it was the handshake before: keep it
        try:
            _write_tpdo4(client, s)
        except Exception:  # noqa: BLE001 - the drive may have rebooted
            pass

    @contextlib.contextmanager
    def suspended(self, client: SdoDrive) -> Iterator[None]:
        """TPDO4 of ``client`` as it was before it was tracked, for the block (a store
        that must not persist the handshake); the handshake again after, its counter
        read anew. The drive is not waited for meanwhile."""
        nid = client.node_id
        with self._cond:
            n = self._nodes.get(nid)
            saved = n.saved if n is not None and n.users > 0 else None
            if n is not None:
                n.suspended = True
        try:
            if saved is not None and not _is_handshake(saved):
                _write_tpdo4(client, saved)
            yield
        finally:
            if saved is not None and not _is_handshake(saved):
                _write_tpdo4(client, _Tpdo4(COUNTER_COB + nid, 1, 1, (MAP_CYCLES,)))
            with self._cond:
                if n is not None:
                    n.suspended = False
                    n.count = n.at_send = None
            if n is not None:
                count = int(client.read(0x2400, 1))
                with self._cond:
                    if n.count is None:
                        n.count = n.at_send = count

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """While held, cycles run only for the jobs that wait for them."""
        with self._cond:
            self._holders += 1
        try:
            yield
        finally:
            with self._cond:
                self._holders -= 1
                self._cond.notify_all()

    def abort(self, reason: str) -> None:
        """Every waiting (and future) :meth:`advance` raises :class:`ClockStopped`."""
        with self._cond:
            self._aborted = reason
            self._cond.notify_all()

    def advance(self, node: int | None, n: int, what: str = "",
                alive: Callable[[str], None] | None = None, poll: float = 0.05) -> None:
        """Block until drive ``node`` ran ``n`` more cycles (counted from the first SYNC
        after this call); ``node`` None or untracked: ``n`` more cycles of the bus.
        ``alive(what)`` is called while waiting (raises when the drive rebooted).

        Raises
        ------
        ClockStopped
            The clock was aborted.
        ServotwinTimeoutError
            ``max_silent`` cycles in a row without the drive running one.
        """
        if n <= 0:
            return
        with self._cond:
            if node is not None and not (node in self._nodes and self._nodes[node].users):
                node = None
            w = _Waiter(node, int(n), self.stats.closed)
            if not self._in_flight:
                w.base = self._count_of(node)
            w.silent_since = self.stats.closed
            self._waiters.append(w)
            self.stats.demanded += int(n)
            last = self._count_of(node)
        try:
            while True:
                with self._cond:
                    if self._aborted is not None:
                        raise ClockStopped(f"{self._aborted}{' during ' + what if what else ''}")
                    if w.done:
                        return
                    now_count = self._count_of(node)
                    if now_count != last:
                        last, w.silent_since = now_count, self.stats.closed
                    elif self.stats.closed - w.silent_since > self.sync.max_silent:
                        raise ServotwinTimeoutError(
                            f"no cycle ran on drive {node} after "
                            f"{self.stats.closed - w.silent_since} SYNCs"
                            f"{' during ' + what if what else ''}")
                    self._cond.wait(poll)
                if alive is not None:
                    alive(what)
        finally:
            with self._cond:
                self._waiters.remove(w)


class ClockLease:
    """One job's use of the bus clock for one drive: the handshake mapped for the job,
    the clock held, cycles asked for and counted (the commissioning workflow's clock).

    Parameters
    ----------
    clock : BusClock
    client : SdoDrive
        The job's drive client (``check_alive`` is called while waiting).
    cycle : float
        The drive's communication cycle [s] (simulated time).
    """

    def __init__(self, clock: BusClock, client: SdoDrive, cycle: float) -> None:
        if not cycle > 0:
            raise ConfigError(f"cycle (={cycle!r}) must be > 0 s")
        self.clock = clock
        self.client = client
        self.cycle = float(cycle)
        self.cycles_run = 0
        self._hold: contextlib.ExitStack | None = None
        self._start_count: int | None = None

    def setup(self) -> None:
        """Track the drive (map the handshake TPDO, NMT start) and hold the clock."""
        if self._hold is not None:
            return
        self.clock.track(self.client)
        self._hold = contextlib.ExitStack()
        self._hold.enter_context(self.clock.hold())
        self._start_count = self.clock.counter(self.client.node_id)

    @property
    def simulated_time(self) -> float:
        """Cycles this job asked for and ran x the cycle [s]."""
        return self.cycles_run * self.cycle

    @property
    def cycles_sent(self) -> int:
        return self.cycles_run

    @property
    def drive_cycles(self) -> int:
        """Cycles the drive ran since the job started (its own counter)."""
        now = self.clock.counter(self.client.node_id)
        if now is None or self._start_count is None:
            return self.cycles_run
        return now - self._start_count

    def advance(self, n: int, what: str = "") -> None:
        if self._hold is None:
            raise ProtocolError("ClockLease.setup() first")
        self.clock.advance(self.client.node_id, int(n), what, self.client.check_alive)
        self.cycles_run += int(n)

    def unmapped(self) -> Any:
        """The drive's TPDO4 as it was before it was tracked, for a store (0x1010) that
        must not persist the handshake (:meth:`BusClock.suspended`)."""
        return self.clock.suspended(self.client)

    def close(self) -> None:
        """Release the hold and the mapping (idempotent)."""
        if self._hold is None:
            return
        self._hold.close()
        self._hold = None
        self.clock.release(self.client)
