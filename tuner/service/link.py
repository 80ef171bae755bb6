"""The service's bus edge: one python-can bus, one reader loop, the SYNC producer.

:class:`BusLoop` is the only part of the service that touches the CAN bus and the clock.
Its one thread receives every frame and feeds it, through one seam, to

* a ``canopen.Network`` (``network.notify``: SDO clients, the master's DriveClient) that
  sends through the same bus (``network.bus``) -- no second reader, no notifier thread;
* the pure :class:`~tuner.service.decode.BusMonitor`, whose outputs go to ``sink``.

SYNC production (the service is the bus master):

``lockstep``
    send SYNC ``k``, wait until every operational drive has sent all its synchronous
    TPDOs of that cycle (or ``lockstep_timeout``), then SYNC ``k + 1``: drives advance one
    communication cycle per SYNC, as fast as they answer (``speed=None``) or paced at
    ``speed`` times real time. No SYNC while no drive is operational (the drives wait
    with their clocks stopped until the master takes their TPDOs).
``realtime``
    SYNC every cycle period of wall clock (the drives' pacers run the loops).
``off``
    no SYNC (another master produces it).

:meth:`BusLoop.hold_sync` pauses the producer (a commissioning that drives SYNC itself).
"""
from __future__ import annotations

import contextlib
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import can
import canopen

from protocol.bus import BusConfig
from protocol.errors import ConfigError
from protocol.od import FunctionCode, NmtCommand
from protocol.threads import StoppableLoop
from tuner.master.bus import open_bus
from tuner.master.supervision import MASTER_NODE_ID
from tuner.service.decode import SYNC_ID, BusMonitor, Output, StartNode

SYNC_MODES = ("lockstep", "realtime", "off")
#: frames of a master, not of a drive: NMT, SYNC, the master heartbeat
_MASTER_IDS = frozenset({0, SYNC_ID, FunctionCode.HEARTBEAT + MASTER_NODE_ID})


@dataclass(frozen=True)
class SyncSettings:
    """How the service produces SYNC.

    Parameters
    ----------
    mode : str
        ``lockstep``, ``realtime`` or ``off``.
    cycle : float
        Communication cycle [s] (1 ms: 1 kHz telemetry).
    speed : float or None
        Lockstep only: pace at ``speed`` x real time; None = as fast as the drives answer.
    lockstep_timeout : float
        Lockstep: longest wait for a cycle's TPDOs before the next SYNC [s].
    max_cycles : int or None
        Stop producing SYNC after this many (tests, benchmarks).
    """

    mode: str = "lockstep"
    cycle: float = 1e-3
    speed: float | None = 1.0
    lockstep_timeout: float = 0.1
    max_cycles: int | None = None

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


class _Network(canopen.Network):
    """The loop's ``canopen.Network``: SYNC sent through it by another producer (the
    commissioning's lockstep handshake) is counted like the loop's own."""

    def __init__(self, loop: "BusLoop", bus: can.BusABC) -> None:
        super().__init__(bus)
        self._loop = loop

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if can_id == SYNC_ID and not remote:
            self._loop._count_sync()
        super().send_message(can_id, data, remote)


class BusLoop(StoppableLoop):
    """Reader loop + SYNC producer on one bus.

    Parameters
    ----------
    bus : can.BusABC
        An open bus; :meth:`close` shuts it down when ``owns_bus``.
    monitor : BusMonitor
    sink : callable
        ``sink(outputs)`` for every non-empty list of monitor outputs (loop thread).
    sync : SyncSettings
    echoes : bool
        The bus returns our own frames (udp_multicast); SYNC/NMT echoes are ignored.
    """

    thread_name = "tuner-bus-loop"

    def __init__(self, bus: can.BusABC, monitor: BusMonitor,
                 sink: Callable[[Sequence[Output]], None], sync: SyncSettings = SyncSettings(),
                 echoes: bool = False, owns_bus: bool = True,
                 clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time) -> None:
        super().__init__()
        self.bus = bus
        self.monitor = monitor
        self.sink = sink
        self.sync = sync
        self.echoes = echoes
        self.owns_bus = owns_bus
        self.clock = clock
        self.wall = wall
        self.network = _Network(self, bus)      # fed by notify() from this loop
        self._send_lock = self.network.send_lock
        self._mon_lock = threading.RLock()      # monitor + sink: one thread at a time
        self._hold = threading.Event()
        self.sync_sent = 0
        self.late_cycles = 0
        self.frames_in = 0
        self._taps: list[Callable[[int, bytes, float], None]] = []
        #: called every 50 ms in the loop thread with the wall time (partial batches)
        self.on_tick: Callable[[float], None] | None = None
        self._calls: "queue.SimpleQueue[Callable[[], Sequence[Output] | None]]" = \
            queue.SimpleQueue()

    @classmethod
    def open(cls, config: BusConfig, monitor: BusMonitor,
             sink: Callable[[Sequence[Output]], None], sync: SyncSettings = SyncSettings()
             ) -> "BusLoop":
        """Open the bus of ``config`` (:func:`tuner.master.bus.open_bus`) and build the
        loop on it."""
        return cls(open_bus(config), monitor, sink, sync, echoes=config.echoes)

    # ----------------------------------------------------------------- send
    def send(self, can_id: int, data: bytes) -> None:
        """Send one frame (thread safe)."""
        with self._send_lock:
            self.bus.send(can.Message(arbitration_id=can_id, data=bytes(data),
                                      is_extended_id=False))

    def nmt(self, command: NmtCommand, node: int = 0) -> None:
        self.send(0x000, bytes([int(command), node]))

    def tap(self, fn: Callable[[int, bytes, float], None]) -> None:
        """Also call ``fn(can_id, data, t)`` for every received frame (benchmarks)."""
        self._taps.append(fn)

    def call_soon(self, fn: Callable[[], Sequence[Output] | None]) -> None:
        """Run ``fn()`` in the loop thread (the monitor is not thread safe); its
        outputs, if any, go to the sink."""
        self._calls.put(fn)

    def _run_calls(self) -> None:
        while True:
            try:
                fn = self._calls.get_nowait()
            except queue.Empty:
                return
            out = fn()
            if out:
                self._emit(out)

    @contextlib.contextmanager
    def hold_sync(self) -> Iterator[None]:
        """Pause SYNC production while the block runs."""
        self._hold.set()
        try:
            yield
        finally:
            self._hold.clear()

    # ----------------------------------------------------------------- loop
    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cid = msg.arbitration_id
        if cid in _MASTER_IDS:          # our own NMT / SYNC / heartbeat (udp echo) or
            return                      # another master's

        data = bytes(msg.data)
        self.frames_in += 1
        t = msg.timestamp or self.wall()
        for fn in self._taps:
            fn(cid, data, t)
        self.network.notify(cid, msg.data, t)     # canopen takes python-can's bytearray
        with self._mon_lock:
            out = self.monitor.notify(cid, data, t)
            if out:
                self._emit(out)

    def _emit(self, out: Sequence[Output]) -> None:
        for o in out:
            if isinstance(o, StartNode):
                self.nmt(NmtCommand.START, o.node)
        self.sink(out)

    def _send_sync(self) -> None:
        self._count_sync()
        self.send(SYNC_ID, b"")

    def _count_sync(self) -> None:
        """A SYNC goes out (ours or the commissioning's): close the cycle."""
        with self._mon_lock:
            idx = self.sync_sent + 1
            out = self.monitor.on_sync(idx)
            self.sync_sent = idx
            if out:
                self._emit(out)

    def _sync_due(self) -> bool:
        s = self.sync
        return s.mode != "off" and not self._hold.is_set() and \
            (s.max_cycles is None or self.sync_sent < s.max_cycles)

    def serve(self) -> None:
        """Read, dispatch and produce SYNC until :meth:`stop` (:meth:`run` keeps the error
        in :attr:`error`)."""
        s = self.sync
        period = s.cycle if s.speed is None else s.cycle / s.speed
        if s.mode == "realtime":
            period = s.cycle
        next_sync = self.clock()
        sent_at = -1.0
        next_check = self.clock()
        while not self.stopping:
            now = self.clock()
            if now >= next_check:
                with self._mon_lock:
                    self._run_calls()
                    out = self.monitor.check(self.wall())
                    if out:
                        self._emit(out)
                    if self.on_tick is not None:
                        self.on_tick(self.wall())
                next_check = now + 0.05
            if self._sync_due():
                if s.mode == "lockstep":
                    waiting = sent_at >= 0 and not self.monitor.cycle_complete()
                    if waiting and now - sent_at > s.lockstep_timeout:
                        self.late_cycles += 1
                        waiting = False
                    # no SYNC before a drive is operational: lockstep drives only
                    # advance when their TPDOs will be taken
                    if not waiting and self._operational() and \
                            (s.speed is None or now >= next_sync):
                        self._send_sync()
                        sent_at = now
                        next_sync = max(next_sync + period, now) if s.speed else now
                        continue
                elif now >= next_sync:
                    self._send_sync()
                    next_sync += period
                    if next_sync < now:         # overrun: restart the schedule
                        self.late_cycles += 1
                        next_sync = now + period
                    continue
                if s.mode == "lockstep" and (waiting or not self._operational()):
                    timeout = 0.002 if waiting else 0.01
                else:
                    timeout = next_sync - now
                timeout = max(0.0, min(timeout, next_check - now, 0.01))
            else:
                timeout = max(0.0, min(next_check - now, 0.05))
                sent_at = -1.0
            msg = self.bus.recv(timeout)
            if msg is not None:
                self._dispatch(msg)
                # drain what is already queued without waiting (bounded: SYNC and
                # the heartbeat check keep their turn under a stream of frames)
                for _ in range(64):
                    msg = self.bus.recv(0.0)
                    if msg is None:
                        break
                    self._dispatch(msg)

    def _operational(self) -> bool:
        return self.monitor.operational()

    # --------------------------------------------------------------- thread
    def start(self) -> "BusLoop":
        """Serve in a daemon thread."""
        self.run_in_thread()
        return self

    def close(self) -> None:
        self.stop()
        if self.owns_bus:
            self.bus.shutdown()

    def __enter__(self) -> "BusLoop":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
