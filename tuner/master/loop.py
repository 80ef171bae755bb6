"""The master's bus loop: one python-can bus, one reader thread, the bus clock.

:class:`MasterLoop` is the only reader of the tuner's bus. Its thread receives every
frame and hands it, in this order, to

* the loop's taps (benchmarks);
* a ``canopen.Network`` (:class:`MasterNetwork`, ``network.notify``: the SDO clients,
  the DriveClients' boot-up watch) that sends through the same bus -- no second reader,
  no notifier thread;
* the :class:`~tuner.master.clock.BusClock` (the drives' cycle counters);
* :meth:`MasterLoop.handle` (the service's monitor overrides it);

and then pumps the clock, which sends the next SYNC when it is due
(:mod:`tuner.master.clock`). The same loop serves ``tuner serve`` (with the service's
monitor, :class:`tuner.service.link.BusLoop`), ``tuner commission`` and the master's
other tools (:func:`tuner.master.bus.open_network`), so that a bus has one SYNC
producer whoever drives it.
"""
from __future__ import annotations

import queue
import time
from typing import Any, Callable

import can
import canopen

from protocol.errors import ConfigError
from protocol.od import FunctionCode, NmtCommand
from protocol.threads import StoppableLoop
from tuner.master.clock import BusClock, SyncSettings
from tuner.master.supervision import MASTER_NODE_ID

SYNC_ID = int(FunctionCode.SYNC)
#: frames of a master, not of a drive: NMT, SYNC, the master heartbeat
MASTER_IDS = frozenset({0, SYNC_ID, int(FunctionCode.HEARTBEAT) + MASTER_NODE_ID})
#: the loop's housekeeping period (heartbeat checks, queued calls, ticks) [s]
TICK = 0.05


class MasterNetwork(canopen.Network):
    """The ``canopen.Network`` of a :class:`MasterLoop`: fed by the loop (no notifier),
    sending through its bus; ``clock`` is the bus clock. :meth:`disconnect` stops the
    loop and shuts the bus down."""

    def __init__(self, loop: "MasterLoop", bus: can.BusABC) -> None:
        super().__init__(bus)
        self.loop = loop

    @property
    def clock(self) -> BusClock:
        return self.loop.clock

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if can_id == SYNC_ID and not remote:
            raise ConfigError("SYNC is the bus clock's (tuner.master.clock): ask it for "
                              "cycles with a lease instead of sending SYNC")
        super().send_message(can_id, data, remote)

    def disconnect(self) -> None:
        self.loop.close()


class MasterLoop(StoppableLoop):
    """Reader loop + bus clock on one bus (see the module docstring).

    Parameters
    ----------
    bus : can.BusABC
        An open bus; :meth:`close` shuts it down when ``owns_bus``.
    sync : SyncSettings
        The clock's settings (default: lockstep, only for leases).
    echoes : bool
        The bus returns our own frames (udp_multicast); SYNC/NMT echoes are ignored.
    """

    thread_name = "tuner-bus-loop"

    def __init__(self, bus: can.BusABC, sync: SyncSettings = SyncSettings(free_run=False),
                 echoes: bool = False, owns_bus: bool = True,
                 monotonic: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time) -> None:
        super().__init__()
        self.bus = bus
        self.sync = sync
        self.echoes = echoes
        self.owns_bus = owns_bus
        self.monotonic = monotonic
        self.wall = wall
        self.network = MasterNetwork(self, bus)
        self.clock = BusClock(sync, monotonic)
        self.clock.attach(self._send_sync, self.cycle_complete, self.ready)
        self.frames_in = 0
        self._taps: list[Callable[[int, bytes, float], None]] = []
        self._calls: "queue.SimpleQueue[Callable[[], Any]]" = queue.SimpleQueue()
        self._closed = False

    # ------------------------------------------------------------- hooks
    def cycle_complete(self) -> bool:
        """The loop's own condition for closing a lockstep cycle (beyond the tracked
        drives' counters). Any thread."""
        return True

    def ready(self) -> bool:
        """Whether the free run may produce SYNC (some drive is operational)."""
        return True

    def on_sync(self, index: int) -> None:
        """SYNC number ``index`` is about to go out (the thread that pumps)."""

    def handle(self, can_id: int, data: bytes, t: float) -> None:
        """One received frame, after the network and the clock (the loop's thread)."""

    def tick(self, wall: float) -> None:
        """Every :data:`TICK` in the loop's thread."""

    # ------------------------------------------------------------- sending
    @property
    def sync_sent(self) -> int:
        return self.clock.stats.sent

    @property
    def late_cycles(self) -> int:
        return self.clock.stats.late

    def send(self, can_id: int, data: bytes) -> None:
        """Send one frame (thread safe)."""
        with self.network.send_lock:
            self.bus.send(can.Message(arbitration_id=can_id, data=bytes(data),
                                      is_extended_id=False))

    def nmt(self, command: NmtCommand, node: int = 0) -> None:
        self.send(0x000, bytes([int(command), node]))

    def _send_sync(self, index: int) -> None:
        self.on_sync(index)
        self.send(SYNC_ID, b"")

    def tap(self, fn: Callable[[int, bytes, float], None]) -> None:
        """Also call ``fn(can_id, data, t)`` for every received frame (benchmarks)."""
        self._taps.append(fn)

    def call_soon(self, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` in the loop's thread (at its next housekeeping turn)."""
        self._calls.put(fn)

    def _run_calls(self) -> None:
        while True:
            try:
                fn = self._calls.get_nowait()
            except queue.Empty:
                return
            self.run_call(fn)

    def run_call(self, fn: Callable[[], Any]) -> None:
        fn()

    # ------------------------------------------------------------- the loop
    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cid = msg.arbitration_id
        if cid in MASTER_IDS:           # our own NMT / SYNC / heartbeat (udp echo) or
            return                      # another master's
        data = bytes(msg.data)
        self.frames_in += 1
        t = msg.timestamp or self.wall()
        for fn in self._taps:
            fn(cid, data, t)
        self.network.notify(cid, msg.data, t)     # canopen takes python-can's bytearray
        self.clock.on_frame(cid, data)
        self.handle(cid, data, t)

    def serve(self) -> None:
        """Read, dispatch and pump the clock until :meth:`stop` (:meth:`run` keeps the
        error in :attr:`error`)."""
        next_tick = self.monotonic()
        try:
            while not self.stopping:
                now = self.monotonic()
                if now >= next_tick:
                    self._run_calls()
                    self.tick(self.wall())
                    next_tick = now + TICK
                wait = self.clock.pump()
                now = self.monotonic()
                timeout = max(0.0, min(0.01 if wait is None else wait, next_tick - now))
                msg = self.bus.recv(timeout)
                if msg is None:
                    continue
                self._dispatch(msg)
                # drain what is already queued without waiting (bounded: SYNC and the
                # housekeeping keep their turn under a stream of frames)
                for _ in range(64):
                    msg = self.bus.recv(0.0)
                    if msg is None:
                        break
                    self._dispatch(msg)
        finally:
            self.clock.abort("the bus loop stopped")

    # ------------------------------------------------------------ thread
    def start(self) -> "MasterLoop":
        """Serve in a daemon thread."""
        self.run_in_thread()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self.clock.abort("the bus loop stopped")
        super().stop(timeout)

    def close(self) -> None:
        """Stop the loop; shut the bus down when owned (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        if self.owns_bus:
            self.bus.shutdown()

    def __enter__(self) -> "MasterLoop":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
