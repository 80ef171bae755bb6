"""The bus clock: the one SYNC producer of a bus, shared by telemetry and every job.

One :class:`BusClock` per bus. It decides when a SYNC goes out; the bus loop
(:class:`tuner.master.loop.MasterLoop`) sends it, feeds it every received frame
(:meth:`BusClock.on_frame`) and calls :meth:`BusClock.pump` after each batch of frames
and at the timeouts it asks for. A job thread may pump too (a job that asks for cycles
does not wait for the loop's next turn). The clock never does I/O on the loop's thread:
the SDO work of :meth:`BusClock.track` and of a lease's checks runs in the caller's
thread.

The drive's own counter. A tracked drive (:meth:`BusClock.track`) has its TPDO4 mapped
to its cycle counter 0x2400:1 (UNSIGNED32, transmission type 1: sent after every SYNC,
after its other synchronous TPDOs); the clock unwraps the counts it reports. Every
count the clock acts on is the drive's own: no SYNC is ever resent on a guess.

Lockstep. After SYNC *k* the cycle is open until every live tracked drive has reported
a new count and the loop's own condition holds (the service's monitor: the synchronous
TPDOs of the drives not tracked are in), or ``lockstep_timeout`` passed (a *late*
cycle). A tracked drive silent for :data:`STALL_CYCLES` cycles is not waited for until
it reports again. Then:

* **leases** (jobs, :meth:`BusClock.lease`): while at least one lease exists, a SYNC
  goes out only when *every* lease is waiting for cycles (:meth:`ClockLease.advance`).
  A lease is done when its drive's counter reached what it asked for; its job then
  does its SDO steps while the bus stands still. So every job's drive runs exactly the
  cycles its job asked for, between exactly the same SDO steps, whatever the other jobs
  on the bus do: jobs on different drives run at once and give the results they give
  alone, and the SYNCs they wait for at the same time are shared. When a cycle closes
  late without a report of a lease's drive, no SYNC goes out until the lease's job has
  read the counter by SDO (:meth:`ClockLease.advance` does): one ahead -- the report
  was lost, the cycle counts; unchanged -- the drive lost the SYNC and the next one
  runs it (a cycle never runs twice, never one too many).
* **free run** (no lease; ``free_run``: the service): cycles go out continuously, paced
  at ``speed`` x real time (None: as fast as the drives answer), once ``ready`` (some
  drive is operational). Without ``free_run`` (``tuner commission``) no SYNC goes out
  but for a lease.

Realtime. The drives pace themselves; a SYNC goes out every ``cycle`` of wall clock
(a late one restarts the schedule) and leases wait for their drive's counter.

A wrong step anywhere shows: a lease whose drive runs no cycle for ``max_silent``
SYNCs in a row raises :class:`~protocol.errors.ServotwinTimeoutError`; :meth:`abort`
(the loop stops) makes every waiting lease raise :class:`ClockStopped`.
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
#: consecutive late cycles without a report after which a tracked drive is not waited for
STALL_CYCLES = 3
_U32 = struct.Struct("<I")


class ClockStopped(ServotwinError):
    """The bus clock stopped (the loop or the service is closing): a waiting job ends."""


@dataclass(frozen=True)
class SyncSettings:
    """How the bus clock produces SYNC.

    Parameters
    ----------
    mode : str
        ``lockstep``, ``realtime`` or ``off`` (another master produces SYNC).
    cycle : float
        Communication cycle [s] (1 ms: 1 kHz telemetry).
    speed : float or None
        Lockstep free run: pace at ``speed`` x real time; None = as fast as the drives
        answer. (Cycles a job asks for always run as fast as the drives answer.)
    lockstep_timeout : float
        Lockstep: longest wait for a cycle's reports before it closes late [s].
    max_cycles : int or None
        Stop producing SYNC after this many (tests, benchmarks).
    free_run : bool
        Produce cycles while no job asks for them (the service); off: only for leases
        (``tuner commission``, the master's tools).
    max_silent : int
        A waiting lease gives up after this many SYNCs in a row without its drive
        running a cycle (lost SYNCs or a drive gone).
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
        if not (isinstance(self.lockstep_timeout, (int, float))
                and 0 < self.lockstep_timeout <= 10):
            raise ConfigError(f"lockstep timeout (={self.lockstep_timeout!r}) must be in "
                              "(0, 10] s")
        if self.max_cycles is not None and (not isinstance(self.max_cycles, int)
                                            or self.max_cycles < 0):
            raise ConfigError(f"max cycles (={self.max_cycles!r}) must be an integer >= 0")
        if isinstance(self.max_silent, bool) or not isinstance(self.max_silent, int) \
                or self.max_silent < 1:
            raise ConfigError(f"max silent cycles (={self.max_silent!r}) must be an "
                              "integer >= 1")


class SdoDrive(Protocol):
    """What the clock needs of a drive client (the master's DriveClient)."""

    node_id: int

    def read(self, index: int, subindex: int = 0) -> Any: ...

    def write(self, index: int, subindex: int, value: Any) -> None: ...

    def nmt_start(self) -> None: ...

    def check_alive(self, what: str = "") -> None: ...


@dataclass(frozen=True)
class Tpdo4:
    """TPDO4's communication and mapping parameters (0x1803:1-2, 0x1A03)."""

    cob: int
    trans: int
    n: int
    maps: tuple[int, ...]

    @property
    def is_handshake(self) -> bool:
        return (self.n == 1 and self.maps[:1] == (MAP_CYCLES,)
                and not self.cob & 0x80000000 and self.trans == 1)

    @classmethod
    def handshake(cls, node: int) -> "Tpdo4":
        return cls(COUNTER_COB + node, 1, 1, (MAP_CYCLES,))

    @classmethod
    def read(cls, client: SdoDrive) -> "Tpdo4":
        n = int(client.read(0x1A03, 0))
        return cls(cob=int(client.read(0x1803, 1)), trans=int(client.read(0x1803, 2)), n=n,
                   maps=tuple(int(client.read(0x1A03, i)) for i in range(1, n + 1)))

    def write(self, client: SdoDrive) -> None:
        """Map per CiA 301: invalidate, mapping count 0, entries, count, type, COB-ID."""
        client.write(0x1803, 1, (self.cob & 0x7FF) | 0x80000000)
        client.write(0x1A03, 0, 0)
        for i, m in enumerate(self.maps[:self.n], 1):
            client.write(0x1A03, i, m)
        client.write(0x1A03, 0, self.n)
        client.write(0x1803, 2, self.trans)
        client.write(0x1803, 1, self.cob)


@dataclass
class _Node:
    node: int
    count: int | None = None          # unwrapped counter of the last report
    at_send: int | None = None        # count when the last SYNC went out
    silent: int = 0                   # late cycles in a row without a report
    users: int = 0                    # leases on this drive
    kept: bool = False                # tracked for the service (telemetry)
    found: Tpdo4 | None = None        # TPDO4 before it was mapped (restored at the end)
    mapped: bool = False
    suspended: bool = False           # TPDO4 put back for a store: not waited for

    @property
    def tracked(self) -> bool:
        return (self.kept or self.users > 0) and self.mapped and not self.suspended

    @property
    def reported(self) -> bool:
        """A new count came since the last SYNC went out."""
        return self.count is not None and self.count != self.at_send


@dataclass
class ClockStats:
    sent: int = 0                     # SYNCs sent
    closed: int = 0                   # cycles closed
    late: int = 0                     # cycles closed by the timeout (lockstep) or SYNCs
                                      # sent late (realtime)
    demanded: int = 0                 # cycles leases asked for
    checks: int = 0                   # counters read by SDO after a late cycle
    lost_reports: int = 0             # ... which showed the cycle ran (report lost)
    lost_syncs: int = 0               # ... which showed it did not (SYNC lost)

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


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
        self._lock = threading.Lock()
        self._nodes: dict[int, _Node] = {}
        self._leases: list[ClockLease] = []
        self._in_flight = False
        self._in_flight_done = threading.Condition(self._lock)
        self._sent_at = 0.0
        self._next_due = clock()
        self._aborted: str | None = None
        self._send: Callable[[int], None] | None = None
        self._complete: Callable[[], bool] = lambda: True
        self._ready: Callable[[], bool] = lambda: True
        self._pump_lock = threading.Lock()
        if sync.mode == "realtime":
            self._period = sync.cycle
        else:
            self._period = 0.0 if sync.speed is None else sync.cycle / sync.speed

    # ================================================================ loop side
    def attach(self, send: Callable[[int], None], complete: Callable[[], bool] | None = None,
               ready: Callable[[], bool] | None = None) -> None:
        """The loop's part: ``send(k)`` sends SYNC number ``k``; ``complete()`` is its own
        condition for closing a lockstep cycle; ``ready()`` lets the free run start."""
        self._send = send
        if complete is not None:
            self._complete = complete
        if ready is not None:
            self._ready = ready

    def on_frame(self, can_id: int, data: bytes) -> None:
        """Every received frame (the loop's thread); the tracked drives' counters."""
        nid = can_id - COUNTER_COB
        if not 1 <= nid <= 127 or len(data) < 4:
            return
        with self._lock:
            n = self._nodes.get(nid)
            if n is None or not n.tracked:
                return
            raw = _U32.unpack_from(bytes(data))[0]
            if n.count is None:
                n.count = raw
            else:
                step = (raw - n.count) & 0xFFFFFFFF
                n.count = n.count + step if step < 1 << 31 else raw   # back: a reset
            n.silent = 0
            for lease in self._leases:
                if lease.realtime:
                    lease._on_count(self)

    def pump(self) -> float | None:
        """Close the cycle in flight if it is over; send the next SYNC if one is due.

        Returns the time [s] after which to pump again at the latest (a timeout or the
        next paced SYNC), or None when only a frame or a lease can change anything.
        Thread safe (the loop and job threads pump)."""
        s = self.sync
        if s.mode == "off" or self._send is None:
            return None
        complete, ready = self._complete(), self._ready()
        with self._pump_lock:                # one SYNC decision at a time
            with self._lock:
                idx = self._decide(self.clock(), complete, ready)
                if isinstance(idx, float) or idx is None:
                    return idx
            self._send(idx)
        return self._period if s.mode == "realtime" else self._timeout()

    def _decide(self, now: float, complete: bool, ready: bool) -> int | float | None:
        """(lock held) The number of the SYNC to send now (int), or how long until the
        next look (float), or None."""
        s = self.sync
        if self._aborted is not None or (s.max_cycles is not None
                                         and self.stats.sent >= s.max_cycles):
            if self._in_flight and s.mode == "lockstep":
                self._close(late=not self._all_reported())
            return None
        if s.mode == "realtime":
            if now < self._next_due:
                return self._next_due - now
            self._in_flight = False
            self.stats.closed += 1
            self._reserve(now)
            return self.stats.sent
        if self._in_flight:
            if self._all_reported() and complete:
                self._close(late=False)
            else:
                left = self._sent_at + self._timeout() - now
                if left > 0:
                    return left
                self._close(late=True)
        steps = [lease for lease in self._leases if not lease.realtime]
        if steps:
            if not all(lease._state == "waiting" for lease in steps):
                return None                  # a job is at its SDO steps, or checks
        elif not s.free_run or not ready:
            return None
        elif self._period and now < self._next_due:
            return self._next_due - now
        self._reserve(now)
        return self.stats.sent

    def _timeout(self) -> float:
        t = self.sync.lockstep_timeout
        for lease in self._leases:
            if lease.timeout is not None:
                t = min(t, lease.timeout)
        return t

    def _all_reported(self) -> bool:
        return all(n.reported for n in self._nodes.values()
                   if n.tracked and n.silent < STALL_CYCLES)

    def _reserve(self, now: float) -> None:
        """(lock held) SYNC number ``sent + 1`` goes out now."""
        self.stats.sent += 1
        self._sent_at = now
        self._in_flight = True
        for n in self._nodes.values():
            n.at_send = n.count
        if self.sync.mode == "realtime":
            self._next_due += self._period
            if self._next_due < now:                # late: restart the schedule
                self.stats.late += 1
                self._next_due = now + self._period
        else:
            self._next_due = max(self._next_due + self._period, now)

    def _close(self, late: bool) -> None:
        """(lock held) The lockstep cycle in flight is over: leases advance."""
        self._in_flight = False
        self.stats.closed += 1
        if late:
            self.stats.late += 1
            for n in self._nodes.values():
                if n.tracked and not n.reported:
                    n.silent += 1
        for lease in self._leases:
            lease._on_close(self, late)
        self._in_flight_done.notify_all()

    def _count(self, node: int) -> int | None:
        n = self._nodes.get(node)
        return None if n is None else n.count

    # ================================================================ job side
    @property
    def sent_count(self) -> int:
        return self.stats.sent

    def counter(self, node: int) -> int | None:
        """The last cycle count ``node`` reported (None: not tracked or not yet)."""
        with self._lock:
            return self._count(node)

    def tracked(self, node: int) -> bool:
        with self._lock:
            n = self._nodes.get(node)
            return n is not None and n.tracked

    def track(self, client: SdoDrive, keep: bool = False) -> None:
        """Map ``client``'s TPDO4 to its cycle counter (what was there is kept for
        :meth:`untrack`), NMT-start it, read its counter. ``keep``: tracked for the
        service's telemetry (until :meth:`untrack`); else by a lease (counted). Called
        again after a boot-up (:meth:`forget`) it maps again."""
        nid = client.node_id
        with self._lock:
            n = self._nodes.setdefault(nid, _Node(nid))
            mapped = n.mapped
        if not mapped:
            found = Tpdo4.read(client)
            if not found.is_handshake:
                Tpdo4.handshake(nid).write(client)
            client.nmt_start()
            count = int(client.read(0x2400, 1))
            with self._lock:
                if n.found is None or not found.is_handshake:
                    n.found = found
                n.mapped, n.count, n.at_send, n.silent = True, count, count, 0
        with self._lock:
            if keep:
                n.kept = True
            else:
                n.users += 1

    def forget(self, node: int) -> None:
        """``node`` booted: its mapping and count are gone (a later :meth:`track` maps
        it again); it is not waited for meanwhile."""
        with self._lock:
            n = self._nodes.get(node)
            if n is not None:
                n.mapped = False
                n.count = n.at_send = None

    def untrack(self, client: SdoDrive, keep: bool = False) -> None:
        """Undo one :meth:`track` (``keep``: the service's). When nobody tracks the
        drive any more its TPDO4 is put back as found (best effort: it may be gone)."""
        nid = client.node_id
        with self._lock:
            n = self._nodes.get(nid)
            if n is None:
                return
            if keep:
                n.kept = False
            elif n.users > 0:
                n.users -= 1
            if n.kept or n.users > 0:
                return
            found, was_mapped = n.found, n.mapped
            del self._nodes[nid]
            self._in_flight_done.notify_all()
        if found is None or found.is_handshake or not was_mapped:
            return
        try:
            found.write(client)
        except Exception:  # noqa: BLE001 - the drive may have rebooted or gone
            pass

    @contextlib.contextmanager
    def suspended(self, client: SdoDrive) -> Iterator[None]:
        """TPDO4 of ``client`` as found before it was tracked, for the block (a store
        0x1010 must not persist the handshake); mapped again after, its counter read
        anew. The drive is not waited for meanwhile (no lease may wait on it)."""
        nid = client.node_id
        with self._lock:
            n = self._nodes.get(nid)
            found = n.found if n is not None and n.mapped else None
            if n is not None:
                n.suspended = True
        try:
            if found is not None and not found.is_handshake:
                found.write(client)
            yield
        finally:
            try:
                if found is not None and not found.is_handshake:
                    Tpdo4.handshake(nid).write(client)
                count = int(client.read(0x2400, 1)) if n is not None else None
            finally:
                with self._lock:
                    if n is not None:
                        n.suspended = False
                        n.count = n.at_send = count if n.mapped else None

    def lease(self, client: SdoDrive, cycle: float, timeout: float | None = None,
              realtime: bool = False) -> "ClockLease":
        """A job's use of the clock for ``client``'s drive (tracked for it): see
        :class:`ClockLease`. ``timeout``: this job's lockstep timeout (the clock uses
        the shortest of its own and its leases'); ``realtime``: the drive paces itself
        (0x2010:6), the lease waits for its counter and holds no SYNC back."""
        lease = ClockLease(self, client, cycle, timeout, realtime)
        self.track(client)
        with self._lock:
            self._leases.append(lease)
        return lease

    def _drop(self, lease: "ClockLease") -> None:
        with self._lock:
            if lease in self._leases:
                self._leases.remove(lease)
        self.untrack(lease.client)
        self.pump()                          # the others may be waiting for this one

    def abort(self, reason: str) -> None:
        """Every waiting (and future) :meth:`ClockLease.advance` raises
        :class:`ClockStopped`."""
        with self._lock:
            self._aborted = reason
            for lease in self._leases:
                lease._event.set()
            self._in_flight_done.notify_all()

    def untrack_all(self, client_of: Callable[[int], SdoDrive]) -> None:
        """The service closes: every drive's TPDO4 as found (best effort)."""
        with self._lock:
            nodes = [nid for nid, n in self._nodes.items() if n.kept]
        for nid in nodes:
            try:
                self.untrack(client_of(nid), keep=True)
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass


class ClockLease:
    """One job's use of the bus clock for one drive (:meth:`BusClock.lease`).

    :meth:`advance` asks for cycles and returns when the drive's own counter shows
    them run; between two calls the drive runs no cycle (lockstep: the clock waits for
    every lease). :meth:`close` ends the lease (idempotent).

    Parameters
    ----------
    clock : BusClock
    client : SdoDrive
        The job's drive client (``check_alive`` is called while waiting; the counter
        is read by SDO after a late cycle).
    cycle : float
        The drive's communication cycle [s] (simulated time).
    """

    def __init__(self, clock: BusClock, client: SdoDrive, cycle: float,
                 timeout: float | None = None, realtime: bool = False) -> None:
        if not (isinstance(cycle, (int, float)) and cycle > 0):
            raise ConfigError(f"cycle (={cycle!r}) must be > 0 s")
        if timeout is not None and not 0 < timeout <= 10:
            raise ConfigError(f"lockstep timeout (={timeout!r}) must be in (0, 10] s")
        self.clock = clock
        self.client = client
        self.node = client.node_id
        self.cycle = float(cycle)
        self.timeout = timeout
        #: the drive paces itself (its 0x2010:6, or a realtime bus): not in the barrier
        self.realtime = realtime or clock.sync.mode == "realtime"
        self.cycles_run = 0
        self.checks = self.lost_reports = self.lost_syncs = 0
        self._state = "idle"              # idle, waiting, check, done
        self._want = 0
        self._event = threading.Event()
        self._closed = False

    # ------------------------------------------------------------- clock side
    def _on_close(self, clock: BusClock, late: bool) -> None:
        """(clock lock held) A lockstep cycle closed."""
        if self._state != "waiting" or self.realtime:
            return
        n = clock._nodes.get(self.node)
        if n is None or n.count is None:
            self._state = "check"
        elif n.count >= self._want:
            self._state = "done"
        elif n.reported:
            return
        else:
            self._state = "check"
        self._event.set()

    def _on_count(self, clock: BusClock) -> None:
        """(clock lock held) A count came (realtime leases)."""
        c = clock._count(self.node)
        if self.realtime and self._state == "waiting" and c is not None and c >= self._want:
            self._state = "done"
            self._event.set()

    # ------------------------------------------------------------- job side
    @property
    def simulated_time(self) -> float:
        """Cycles this job asked for and ran x the cycle [s]."""
        return self.cycles_run * self.cycle

    def advance(self, n: int, what: str = "") -> None:
        """Block until the drive ran ``n`` more cycles (counted by its own counter).

        Raises
        ------
        ClockStopped
            The clock was aborted (the loop or the service stops).
        ServotwinTimeoutError
            ``max_silent`` SYNCs in a row without the drive running a cycle (lockstep),
            or not ``n`` cycles in 3 x their time + 2 s (realtime).
        DriveRebootedError
            (from ``check_alive``) the drive rebooted meanwhile.
        """
        if self._closed:
            raise ProtocolError("the clock lease is closed")
        n = int(n)
        if n <= 0:
            return
        clk = self.clock
        with clk._lock:
            while clk._in_flight and clk._aborted is None and not self.realtime \
                    and clk.sync.mode == "lockstep":
                clk._in_flight_done.wait(0.05)     # a cycle another party started
            base = clk._count(self.node)
        if base is None:
            base = self._read_counter()
        with clk._lock:
            self._want = base + n
            self._state = "waiting"
            self._event.clear()
            clk.stats.demanded += n
        try:
            if self.realtime:
                self._wait_realtime(n, base, what)
            else:
                self._wait_lockstep(base, what)
        finally:
            with clk._lock:
                self._state = "idle"
        self.cycles_run += n

    def _wake(self, what: str) -> str:
        """Wait for the clock's word (or a poll period); the lease's state."""
        clk = self.clock
        self._event.wait(0.05)
        self.client.check_alive(what or "a SYNC cycle")
        with clk._lock:
            if clk._aborted is not None:
                raise ClockStopped(f"{clk._aborted}{' during ' + what if what else ''}")
            self._event.clear()
            return self._state

    def _wait_lockstep(self, base: int, what: str) -> None:
        clk = self.clock
        last, silent = base, 0
        while True:
            clk.pump()
            state = self._wake(what)
            if state == "done":
                return
            if state != "check":
                continue
            # the cycle closed late without our drive's report: ask the drive
            c = self._read_counter()
            with clk._lock:
                clk.stats.checks += 1
                self.checks += 1
                node = clk._nodes.get(self.node)
                if node is not None and node.at_send is not None and c != node.at_send:
                    clk.stats.lost_reports += 1          # it ran: the report was lost
                    self.lost_reports += 1
                else:
                    clk.stats.lost_syncs += 1            # it did not: the SYNC was lost
                    self.lost_syncs += 1
                if node is not None:
                    node.count = node.at_send = c
                self._state = "done" if c >= self._want else "waiting"
                if self._state == "done":
                    return
            if c != last:
                last, silent = c, 0
            else:
                silent += 1
                if silent > clk.sync.max_silent:
                    raise ServotwinTimeoutError(
                        f"drive {self.node} ran no cycle after {silent} SYNCs"
                        f"{' during ' + what if what else ''}")

    def _wait_realtime(self, n: int, base: int, what: str) -> None:
        """The drive paces itself: its reports (TPDO4 after a SYNC, when some master
        sends one) or else its counter read by SDO, until it ran ``n`` cycles."""
        clk = self.clock
        deadline = time.monotonic() + n * self.cycle * 3 + 2.0
        poll = max(0.002, min(0.05, n * self.cycle / 4))
        last_report = time.monotonic()
        last = base
        while True:
            clk.pump()
            state = self._wake(what) if poll >= 0.05 else self._wake_short(poll, what)
            if state == "done":
                return
            with clk._lock:
                c = clk._count(self.node)
            if c is not None and c != last:
                last, last_report = c, time.monotonic()
            elif time.monotonic() - last_report >= poll:
                c = self._read_counter()
                with clk._lock:
                    clk.stats.checks += 1
                    self.checks += 1
                    node = clk._nodes.get(self.node)
                    if node is not None:
                        node.count = c
                    if c >= self._want:
                        self._state = "done"
                        return
                last, last_report = c, time.monotonic()
            if time.monotonic() > deadline:
                raise ServotwinTimeoutError(
                    f"real-time drive {self.node} did not run {n} cycles in time"
                    f"{' during ' + what if what else ''}")

    def _wake_short(self, poll: float, what: str) -> str:
        clk = self.clock
        self._event.wait(poll)
        self.client.check_alive(what or "a cycle")
        with clk._lock:
            if clk._aborted is not None:
                raise ClockStopped(f"{clk._aborted}{' during ' + what if what else ''}")
            self._event.clear()
            return self._state

    def _read_counter(self) -> int:
        """The drive's counter by SDO, unwrapped against the last report."""
        raw = int(self.client.read(0x2400, 1)) & 0xFFFFFFFF
        with self.clock._lock:
            last = self.clock._count(self.node)
        if last is None:
            return raw
        step = (raw - last) & 0xFFFFFFFF
        return last + step if step < 1 << 31 else raw

    def unmapped(self) -> Any:
        """The drive's TPDO4 as it was before it was tracked, for a store (0x1010) that
        must not persist the handshake (:meth:`BusClock.suspended`)."""
        return self.clock.suspended(self.client)

    def close(self) -> None:
        """End the lease: the drive is no longer waited for by this job (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.clock._drop(self)
