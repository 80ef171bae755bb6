"""Opening the CAN bus and the CANopen network, and a loss-injecting bus for tests.

The only place of the tuner that creates a python-can bus (the master and the service
both open theirs here): :func:`open_bus` takes a :class:`protocol.bus.BusConfig`, opens
``can.Bus(**cfg.can_kwargs())`` (the socket as python-can makes it: see
:meth:`~protocol.bus.BusConfig.socket_options` for why the drives' tuning is not applied
here) and optionally wraps it (e.g. in :class:`LossyBus`); :func:`open_network` starts
the master's bus loop on it (:class:`tuner.master.loop.MasterLoop`: the one reader and
the bus clock) and returns its ``canopen.Network``, whose ``clock`` gives the jobs
their cycles. The caller closes it with :func:`close_network` (or
``network.disconnect()``).

``udp_multicast`` hands a process its own frames back. The tuner's own master only
listens to the drives' COB-IDs, but a third-party master on canopen does not expect its
own frames: ``BaseNode402`` "receives" its RPDO1, takes it for a periodic PDO and stops
sending controlwords. ``open_network(cfg, filter_echoes=True)`` gives such a master an
:class:`EchoFilteringNetwork`, which drops those copies before canopen sees them.
"""
from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any, Callable

import can
import canopen

from protocol.bus import BusConfig, EchoFilter, FrameLoss
from protocol.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from tuner.master.clock import SyncSettings

#: receive timeout of a third-party master's notifier thread [s] (bounds its shutdown)
NOTIFIER_CYCLE = 0.05


class LossyBus(can.BusABC):
    """A bus wrapper that drops a fraction of the frames, with a seeded RNG (tests).

    Parameters
    ----------
    inner : can.BusABC
        The real bus (owned: shut down with this one).
    drop_rate : float
        Probability in [0, 0.5] that one frame is dropped.
    seed : int
        Seed of the random generator (the same seed drops the same frame numbers).
    drop_send, drop_recv : bool
        Drop frames this side sends, receives, or both.
    """

    def __init__(self, inner: can.BusABC, drop_rate: float, seed: int = 0,
                 drop_send: bool = True, drop_recv: bool = True, **kwargs: Any) -> None:
        self._loss = FrameLoss(drop_rate, seed)          # ConfigError: the range
        self.inner = inner
        self.drop_send = drop_send
        self.drop_recv = drop_recv
        self._lock = threading.Lock()
        self.sent = self.received = self.dropped_sent = self.dropped_received = 0
        super().__init__(channel=getattr(inner, "channel_info", "lossy"), **kwargs)
        self.channel_info = f"lossy({getattr(inner, 'channel_info', '?')})"

    @property
    def drop_rate(self) -> float:
        return self._loss.rate

    @drop_rate.setter
    def drop_rate(self, rate: float) -> None:
        """Change the share lost from now on (a test's outage: 1.0, then 0.0)."""
        self._loss.rate = float(rate)

    def _drop(self) -> bool:
        with self._lock:
            return self._loss.drop()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1
        if self.drop_send and self._drop():
            self.dropped_sent += 1
            return
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is None:
            return None, False
        self.received += 1
        if self.drop_recv and self._drop():
            self.dropped_received += 1
            return None, False
        return msg, False

    def shutdown(self) -> None:
        try:
            self.inner.shutdown()
        finally:
            super().shutdown()


BusWrapper = Callable[[can.BusABC], can.BusABC]


def open_bus(cfg: BusConfig, wrap: BusWrapper | None = None) -> can.BusABC:
    """Open the bus of ``cfg`` (``wrap`` may wrap it, e.g. in a :class:`LossyBus`).

    Raises
    ------
    ConfigError
        The bus cannot be opened (names interface and channel).
    """
    try:
        bus = can.Bus(**cfg.can_kwargs())
    except Exception as err:  # python-can raises several types here
        raise ConfigError(f"cannot open {cfg.interface} bus {cfg.channel!r}: {err}") from err
    return wrap(bus) if wrap is not None else bus


class EchoFilteringNetwork(canopen.Network):
    """A ``canopen.Network`` that drops the copies of its own frames a ``udp_multicast``
    bus hands back (each frame sent through :meth:`send_message` is dropped once when it
    comes back; frames of periodic tasks are not recorded: canopen ignores a PDO it
    transmits periodically itself)."""

    def __init__(self, bus: can.BusABC | None = None) -> None:
        super().__init__(bus)
        self._echo = EchoFilter()
        self._echo_lock = threading.Lock()

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        if not remote:
            with self._echo_lock:
                self._echo.sent(can_id, bytes(data))
        super().send_message(can_id, data, remote)

    def notify(self, can_id: int, data: Any, timestamp: float) -> None:
        with self._echo_lock:
            echo = self._echo.is_echo(can_id, bytes(data))
        if not echo:
            super().notify(can_id, data, timestamp)


def open_network(cfg: BusConfig, wrap: BusWrapper | None = None,
                 sync: "SyncSettings | None" = None,
                 filter_echoes: bool = False) -> canopen.Network:
    """The network of a started :class:`~tuner.master.loop.MasterLoop` on the bus of
    ``cfg`` (a :class:`~tuner.master.loop.MasterNetwork`; ``sync``: the bus clock's
    settings, default lockstep, cycles only for the jobs that ask).

    ``filter_echoes``: a third-party master's network instead, e.g. for canopen's
    ``BaseNode402``: a plain ``canopen.Network`` with its notifier thread (the caller
    produces SYNC itself; no bus clock), an :class:`EchoFilteringNetwork` when the bus
    echoes (``cfg.echoes``, i.e. udp_multicast)."""
    from tuner.master.clock import SyncSettings
    from tuner.master.loop import MasterLoop

    bus = open_bus(cfg, wrap)
    if filter_echoes:
        net = EchoFilteringNetwork(bus) if cfg.echoes else canopen.Network(bus)
        net.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        net.NOTIFIER_SHUTDOWN_TIMEOUT = 2.0
        net.connect()
        return net
    loop = MasterLoop(bus, sync or SyncSettings(free_run=False), echoes=cfg.echoes)
    return loop.start().network


def close_network(net: canopen.Network) -> None:
    """Stop the notifier and shut the bus down (idempotent)."""
    try:
        net.disconnect()
    except Exception:  # noqa: BLE001 - best effort at shutdown
        pass
