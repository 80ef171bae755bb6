"""Which CAN bus to use and how to tune it: one frozen record shared by the drive emulator
and the tuner.

Pure: :meth:`BusConfig.can_kwargs` gives the keyword arguments of ``can.Bus`` and
:meth:`BusConfig.socket_options` the socket options of a drive's ``udp_multicast`` socket.
Each side has one opener at its I/O edge (the emulator's
:func:`drive_emulator.node.runner.open_bus`, which applies both, and the tuner's
:func:`tuner.master.bus.open_bus`; the two packages never import each other, and this
one opens nothing). Default:
``udp_multicast`` on the project's fixed loopback group, so two processes on one machine
share a bus with no kernel module. That interface returns a process's own frames to it:
:class:`EchoFilter` is how either side drops them.
"""
from __future__ import annotations

import collections
import ipaddress
import random
import socket
from dataclasses import dataclass
from typing import Any

from protocol.errors import ConfigError
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT

INTERFACES = ("udp_multicast", "virtual", "socketcan")
#: receive buffer of a udp_multicast socket [bytes]: a block of 127 SDO segments or a
#: train of SYNCs and TPDOs is not dropped by the kernel
UDP_RECEIVE_BUFFER = 1 << 22
#: Linux IP_MULTICAST_ALL (the socket module names it from Python 3.12 on)
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


@dataclass(frozen=True)
class BusConfig:
    """Which CAN bus to open.

    Parameters
    ----------
    interface : str
        ``udp_multicast`` (default, a loopback multicast group), ``virtual`` (in-process)
        or ``socketcan`` (vcan0, can0).
    channel : str
        Multicast group, virtual channel name, or network interface.
    port : int
        UDP port (udp_multicast only).
    bitrate : int, optional
        Informational for socketcan (set by ``ip link``), ignored by the others.
    """

    interface: str = "udp_multicast"
    channel: str = DEFAULT_UDP_GROUP
    port: int = DEFAULT_UDP_PORT
    bitrate: int | None = None

    def __post_init__(self) -> None:
        if self.interface not in INTERFACES:
            raise ConfigError(f"interface (={self.interface!r}) must be one of "
                              f"{list(INTERFACES)}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) \
                or not 1 <= self.port <= 65535:
            raise ConfigError(f"port (={self.port!r}) must be an integer in [1, 65535]")
        if not isinstance(self.channel, str) or not self.channel:
            raise ConfigError(f"channel (={self.channel!r}) must be a non-empty string")
        if self.interface == "udp_multicast":
            try:
                ok = ipaddress.ip_address(self.channel).is_multicast
            except ValueError:
                ok = False
            if not ok:
                raise ConfigError(f"channel (={self.channel!r}) must be a multicast group "
                                  "address for udp_multicast, e.g. 239.74.163.12")

    @property
    def echoes(self) -> bool:
        """udp_multicast delivers a process's own frames back to it."""
        return self.interface == "udp_multicast"

    @property
    def name(self) -> str:
        """Short bus name for drive ids (``<bus>-<node>``): ``udp``, ``virtual``, ``can0``."""
        if self.interface == "udp_multicast":
            return "udp"
        if self.interface == "virtual":
            return "virtual"
        return "".join(c for c in self.channel.lower() if c.isalnum() or c == "_") or "can"

    def can_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``can.Bus(**kwargs)`` for this bus."""
        if self.interface == "udp_multicast":
            return {"interface": "udp_multicast", "channel": self.channel, "port": self.port,
                    "fd": False}
        if self.interface == "virtual":
            return {"interface": "virtual", "channel": self.channel}
        return {"interface": "socketcan", "channel": self.channel}

    def socket_options(self, family: int = socket.AF_INET) -> tuple[tuple[int, int, int], ...]:
        """``(level, option, value)`` to set, best effort, on a drive's socket of this bus
        (of address ``family``): for ``udp_multicast`` a larger receive buffer
        (:data:`UDP_RECEIVE_BUFFER`) and, for IPv4, ``IP_MULTICAST_ALL = 0`` so that the
        socket only receives the group it joined, not every group another socket of the
        host joined on the same port; nothing for the other interfaces.

        The emulator applies them; the tuner's master socket stays as python-can opens
        it: tuned the same way, the recorder's block uploads from a drive process failed
        under load (CRC and sequence errors in 3 of 4 end-to-end runs on this 2-core
        machine at a load of 8-11, none in 3 runs untuned) -- not understood yet."""
        if self.interface != "udp_multicast":
            return ()
        opts = [(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)]
        if family == socket.AF_INET:
            opts.append((socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0))
        return tuple(opts)


class FrameLoss:
    """Seeded loss of CAN frames, both directions (the rehearsal of a bad bus: the
    emulator's ``--loss``, the tuner's test wrapper ``tuner.master.bus.LossyBus``).

    Parameters
    ----------
    rate : float
        Probability in [0, 0.5] that one frame is lost.
    seed : int
        The same seed loses the same frame numbers.
    """

    def __init__(self, rate: float, seed: int = 0) -> None:
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) \
                or not 0.0 <= float(rate) <= 0.5:
            raise ConfigError(f"loss rate (={rate!r}) must be in [0, 0.5]")
        self.rate = float(rate)
        self._rng = random.Random(seed)
        self.seen = self.lost = 0

    def drop(self) -> bool:
        """Whether the next frame is lost (counted). Not thread safe: one caller."""
        self.seen += 1
        if self.rate and self._rng.random() < self.rate:
            self.lost += 1
            return True
        return False


class EchoFilter:
    """Drops the echoes of frames we sent (identifier + data), each at most once.

    ``udp_multicast`` delivers every frame a process sends back to that process; both
    sides (the emulator's runner, the tuner's :func:`tuner.master.bus.open_network` with
    ``filter_echoes``) record what they send and drop the copies that come back (pure:
    no lock, the callers serialise)."""

    def __init__(self, horizon: int = 4096) -> None:
        self._pending: collections.Counter[tuple[int, bytes]] = collections.Counter()
        self._order: collections.deque[tuple[int, bytes]] = collections.deque()
        self._horizon = horizon

    def sent(self, can_id: int, data: bytes) -> None:
        key = (can_id, bytes(data))
        self._pending[key] += 1
        self._order.append(key)
        if len(self._order) > self._horizon:      # echoes that never came (UDP loss)
            old = self._order.popleft()
            self._pending[old] -= 1
            if self._pending[old] <= 0:
                del self._pending[old]

    def is_echo(self, can_id: int, data: bytes) -> bool:
        key = (can_id, bytes(data))
        if self._pending.get(key, 0) > 0:
            self._pending[key] -= 1
            if self._pending[key] == 0:
                del self._pending[key]
            try:
                self._order.remove(key)
            except ValueError:
                pass
            return True
        return False
