"""The service's bus edge: the master's bus loop with the service's monitor on it.

:class:`BusLoop` is :class:`tuner.master.loop.MasterLoop` (the one reader thread, the
``canopen.Network`` fed from it, the bus clock) with the pure
:class:`~tuner.service.decode.BusMonitor` on top: every frame also goes to the monitor,
whose outputs go to ``sink``; the monitor tells the clock when the drives it is not
tracking have sent their synchronous TPDOs of a cycle (``cycle_complete``) and when some
drive is operational (``ready``: the free run starts only then); every SYNC is counted
by the monitor before it goes out.

SYNC production is the clock's (:mod:`tuner.master.clock`), one producer per bus for
telemetry and every commissioning job: ``lockstep`` (the free run paced at ``speed``
while no job asks for cycles; jobs lease cycles), ``realtime`` (a SYNC every cycle of
wall clock), ``off`` (another master produces SYNC).
"""
from __future__ import annotations

import threading
import time
from typing import Any, Callable, Sequence

import can

from protocol.bus import BusConfig
from protocol.od import NmtCommand
from tuner.master.bus import open_bus
from tuner.master.clock import SYNC_MODES, SyncSettings
from tuner.master.loop import MasterLoop
from tuner.service.decode import BusMonitor, Output, StartNode

__all__ = ["SYNC_MODES", "BusLoop", "SyncSettings"]


class BusLoop(MasterLoop):
    """The master's loop + the service's monitor on one bus.

    Parameters
    ----------
    bus : can.BusABC
        An open bus; :meth:`close` shuts it down when ``owns_bus``.
    monitor : BusMonitor
    sink : callable
        ``sink(outputs)`` for every non-empty list of monitor outputs (under the
        monitor lock: one thread at a time).
    sync : SyncSettings
    echoes : bool
        The bus returns our own frames (udp_multicast); SYNC/NMT echoes are ignored.
    """

    def __init__(self, bus: can.BusABC, monitor: BusMonitor,
                 sink: Callable[[Sequence[Output]], None], sync: SyncSettings = SyncSettings(),
                 echoes: bool = False, owns_bus: bool = True,
                 monotonic: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time) -> None:
        self.monitor = monitor
        self.sink = sink
        self._mon_lock = threading.RLock()      # monitor + sink: one thread at a time
        #: called every 50 ms in the loop thread with the wall time (partial batches)
        self.on_tick: Callable[[float], None] | None = None
        super().__init__(bus, sync, echoes, owns_bus, monotonic, wall)

    @classmethod
    def open(cls, config: BusConfig, monitor: BusMonitor,
             sink: Callable[[Sequence[Output]], None], sync: SyncSettings = SyncSettings()
             ) -> "BusLoop":
        """Open the bus of ``config`` (:func:`tuner.master.bus.open_bus`) and build the
        loop on it."""
        return cls(open_bus(config), monitor, sink, sync, echoes=config.echoes)

    # ------------------------------------------------------------- hooks
    def cycle_complete(self) -> bool:
        with self._mon_lock:
            return self.monitor.cycle_complete()

    def ready(self) -> bool:
        with self._mon_lock:
            return self.monitor.ready()

    def on_sync(self, index: int) -> None:
        with self._mon_lock:
            out = self.monitor.on_sync(index)
            if out:
                self._emit(out)

    def handle(self, can_id: int, data: bytes, t: float) -> None:
        with self._mon_lock:
            out = self.monitor.notify(can_id, data, t)
            if out:
                self._emit(out)

    def tick(self, wall: float) -> None:
        with self._mon_lock:
            out = self.monitor.check(wall)
            if out:
                self._emit(out)
            if self.on_tick is not None:
                self.on_tick(wall)

    def run_call(self, fn: Callable[[], Any]) -> None:
        """A queued call runs under the monitor lock; its outputs go to the sink."""
        with self._mon_lock:
            out = fn()
            if out:
                self._emit(out)

    def locked(self) -> Any:
        """The monitor lock (to read the monitor from another thread)."""
        return self._mon_lock

    def _emit(self, out: Sequence[Output]) -> None:
        for o in out:
            if isinstance(o, StartNode):
                self.nmt(NmtCommand.START, o.node)
        self.sink(out)
