"""The bus edge: python-can in, :class:`DriveNode` frames out, the clock and the pacer.

This is the only module of the node that touches a bus or the clock. One
:class:`NodeRunner` serves several nodes on one bus (one process can host several
drives); frames one local node sends are also handed to the other local nodes, as a
real bus would, and their copies that ``udp_multicast`` echoes back are dropped
(matched by identifier and data against what this runner sent, each echo consumed
once), so a node never processes its own frames twice.

Lockstep mode: nothing runs without SYNC (each SYNC runs one cycle in the node).
Real-time mode: the pacer runs a cycle every ``k * Ts`` of wall clock for every node;
a cycle that starts more than one period late counts one overrun (0x2400:2) and the
schedule restarts from now (cycles are skipped, never run in a burst).

With a ``bitrate`` the runner keeps the emulated bus within it (:class:`BitrateGate`):
every frame on the bus -- sent, or received from another process -- takes its
worst-case bit time (:func:`protocol.busload.worst_case_bits`); the frames to send wait
until the bus is free and then go in CAN-id order, as arbitration would order them.
A frame that had to wait counts in its node's 0x2400:12.
"""
from __future__ import annotations

import heapq
import itertools
import time
from typing import Any, Callable, Iterable, Sequence

import can

from drive_emulator.node.device import DriveNode, Frame
from protocol.bus import BusConfig, EchoFilter, FrameLoss
from protocol.busload import worst_case_bits
from protocol.errors import ConfigError
from protocol.threads import StoppableLoop

def open_bus(config: BusConfig) -> can.BusABC:
    """The emulator's one opener of a bus: ``can.Bus`` of ``config`` with the socket
    options of :meth:`protocol.bus.BusConfig.socket_options` applied (best effort). The
    caller closes it with ``shutdown()``.

    Raises
    ------
    ConfigError
        The bus cannot be opened (names interface and channel).
    """
    try:
        bus = can.Bus(**config.can_kwargs())
    except Exception as err:  # python-can raises several types here
        raise ConfigError(f"cannot open {config.interface} bus {config.channel!r}: "
                          f"{err}") from err
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is not None:
        for level, option, value in config.socket_options(sock.family):
            try:
                sock.setsockopt(level, option, value)
            except OSError:
                pass
    return bus


class BitrateGate:
    """The occupancy of a bus of ``bitrate`` [bit/s] as seen from one process (pure; time
    is an argument).

    ``free_at`` is when the bus is next free. A frame sent or seen takes its worst-case
    bit time; frames to send wait in a queue ordered by CAN id (arbitration) and leave
    when the bus is free, with ``horizon`` [s] of look-ahead so that a burst does not
    need one wake-up per frame (over any window the bus carries at most
    ``(window + horizon) * bitrate`` bits).
    """

    def __init__(self, bitrate: int, horizon: float = 2e-4) -> None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
            raise ConfigError(f"bitrate (={bitrate!r}) must be a positive integer [bit/s]")
        self.bitrate = bitrate
        self.horizon = horizon
        self.free_at = 0.0
        self._queue: list[tuple[int, int, Frame, Any]] = []
        self._seq = itertools.count()
        self._bit_time = [worst_case_bits(n) / bitrate for n in range(9)]

    def _duration(self, frame: Frame) -> float:
        return self._bit_time[0 if frame.rtr else min(len(frame.data), 8)]

    def seen(self, frame: Frame, now: float) -> None:
        """A frame of another sender went over the bus, complete at ``now``."""
        self.free_at = max(self.free_at + self._duration(frame), now)

    def push(self, frame: Frame, tag: Any = None) -> None:
        heapq.heappush(self._queue, (frame.can_id, next(self._seq), frame, tag))

    def pop(self, now: float) -> tuple[Frame, Any, bool] | None:
        """The next frame to send now (with its tag and whether it waited), or None."""
        if not self._queue or self.free_at > now + self.horizon:
            return None
        _, _, frame, tag = heapq.heappop(self._queue)
        waited = self.free_at > now
        self.free_at = max(self.free_at, now) + self._duration(frame)
        return frame, tag, waited

    @property
    def pending(self) -> int:
        return len(self._queue)

    def next_time(self) -> float | None:
        """When :meth:`pop` can give the next frame, None when nothing waits."""
        return self.free_at - self.horizon if self._queue else None


class NodeRunner(StoppableLoop):
    """Runs nodes on a bus until stopped.

    Parameters
    ----------
    bus : can.BusABC
        An open bus (owned by the caller).
    nodes : sequence of DriveNode
    realtime : bool
        Pace cycles against the wall clock (else lockstep on SYNC).
    echoes : bool
        The bus echoes our own frames (udp_multicast): filter them.
    clock : callable
        Monotonic time source [s].
    bitrate : int, optional
        Keep the bus within this bitrate [bit/s] (``--enforce-bitrate``); None: send at
        once.
    loss : FrameLoss, optional
        Lose this share of the frames sent and received (``--loss``: rehearse a bad bus).
    """

    thread_name = "drive-node-runner"

    def __init__(self, bus: can.BusABC, nodes: Sequence[DriveNode], realtime: bool = False,
                 echoes: bool = False, clock: Callable[[], float] = time.monotonic,
                 bitrate: int | None = None, loss: FrameLoss | None = None) -> None:
        ids = [n.node_id for n in nodes]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"node ids must be unique on one bus, got {ids}")
        super().__init__()
        self.bus = bus
        self.nodes = list(nodes)
        self.realtime = realtime
        self.clock = clock
        self.echo = EchoFilter() if echoes else None
        self._next_cycle = 0.0
        self._next_tick = 0.0
        #: heartbeat, SDO timeout and event-TPDO checks run at most this often [s]
        self.tick_period = 5e-4
        self.gate = BitrateGate(bitrate) if bitrate is not None else None
        #: frames lost on purpose, sent and received (``drive-emulator --loss``)
        self.loss = loss
        self._draining = False

    # ------------------------------------------------------------------ I/O
    def _send(self, frames: Iterable[Frame], origin: DriveNode | None, depth: int = 0
              ) -> None:
        if self.gate is None:
            for f in frames:
                self._transmit(f, origin, depth)
            return
        for f in frames:
            self.gate.push(f, (origin, depth))
        self._drain()

    def _drain(self) -> None:
        """Send what the bitrate allows now (lowest CAN id first)."""
        if self.gate is None or self._draining:
            return
        self._draining = True
        try:
            while (item := self.gate.pop(self.clock())) is not None:
                f, (origin, depth), waited = item
                if waited and origin is not None:
                    origin.count_delayed()
                self._transmit(f, origin, depth)
        finally:
            self._draining = False

    def _transmit(self, f: Frame, origin: DriveNode | None, depth: int) -> None:
        if self.loss is not None and self.loss.drop():
            return                              # lost on the wire (rehearsal)
        if self.echo is not None:
            self.echo.sent(f.can_id, f.data)
        self.bus.send(can.Message(arbitration_id=f.can_id, data=f.data,
                                  is_extended_id=False, is_remote_frame=f.rtr))
        if depth < 2 and len(self.nodes) > 1:
            now = self.clock()
            for n in self.nodes:
                if n is not origin and n.consumes(f.can_id):
                    self._send(n.handle(f, now), n, depth + 1)

    def start(self) -> None:
        """Power on every node (boot-up frames)."""
        now = self.clock()
        for n in self.nodes:
            self._send(n.power_on(now), n)
        self._next_cycle = now + min(n.cycle_period for n in self.nodes)

    def poll(self, timeout: float) -> None:
        """Receive the frames that are waiting (the first up to ``timeout``), dispatch
        them, run the node ticks when due (every :attr:`tick_period`) and, in real-time
        mode, the due cycles."""
        msg = self.bus.recv(timeout=max(0.0, timeout))
        for i in range(64):
            if i:
                msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            now = self.clock()
            if self.loss is not None and self.loss.drop():
                continue                        # lost on the wire (rehearsal)
            if not msg.is_error_frame and not msg.is_extended_id:
                rtr = bool(msg.is_remote_frame)
                data = b"" if rtr else bytes(msg.data)
                if rtr or self.echo is None or not self.echo.is_echo(msg.arbitration_id, data):
                    f = Frame(msg.arbitration_id, data, rtr)
                    if self.gate is not None:
                        self.gate.seen(f, now)
                    for n in self.nodes:
                        out = n.handle(f, now)
                        if out:
                            self._send(out, n)
        now = self.clock()
        if now >= self._next_tick:
            self._next_tick = now + self.tick_period
            for n in self.nodes:
                out = n.tick(now)
                if out:
                    self._send(out, n)
        if self.realtime:
            self._pace(now)
        self._drain()

    def _pace(self, now: float) -> None:
        if now < self._next_cycle:
            return
        period = min(n.cycle_period for n in self.nodes)
        late = now - self._next_cycle
        for n in self.nodes:
            if late > period:
                n.count_overrun()
            self._send(n.run_cycle(now), n)
        self._next_cycle = now + period if late > period else self._next_cycle + period

    def _timeout(self) -> float:
        now = self.clock()
        t = min(min(n.next_deadline(now) for n in self.nodes), self._next_tick)
        if self.realtime:
            t = min(t, self._next_cycle)
        if self.gate is not None and (g := self.gate.next_time()) is not None:
            t = min(t, g)
        return max(0.0, t - now)

    def serve(self) -> None:
        """Poll until :meth:`stop` (:meth:`run` keeps the error in :attr:`error`)."""
        while not self.stopping:
            self.poll(min(self._timeout(), 0.05))

    # -------------------------------------------------------------- thread
    def start_thread(self) -> "NodeRunner":
        """Power on and serve in a daemon thread (tests, embedding)."""
        self.start()
        self.run_in_thread()
        return self

    def __enter__(self) -> "NodeRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
