"""Which CAN bus to use: one frozen record shared by the drive emulator and the tuner.

Pure: :meth:`BusConfig.can_kwargs` gives the keyword arguments of ``can.Bus``; each side
opens the bus itself at its I/O edge. Default: ``udp_multicast`` on the project's fixed
loopback group, so two processes on one machine share a bus with no kernel module.
"""
from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Any

from protocol.errors import ConfigError
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT

INTERFACES = ("udp_multicast", "virtual", "socketcan")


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
