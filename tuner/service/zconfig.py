"""Zenoh session settings of the tuner service, built at the CLI edge.

Precedence (lowest to highest): zenoh's defaults, ``--zenoh-config FILE`` (JSON5), then the
flags ``--zenoh-mode``, ``--connect``, ``--listen``, ``--zenoh-user``/``--zenoh-password``.
With no flags at all the service opens an embedded router listening on loopback, so one
machine needs nothing else. Multicast scouting stays off unless asked for.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import Sequence

from protocol.errors import ConfigError

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


@dataclass(frozen=True)
class ZenohSettings:
    """Everything needed to open the service's one Zenoh session."""

    mode: str = "router"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = DEFAULT_LISTEN
    config_file: str | None = None
    user: str | None = None
    password: str | None = None
    multicast_scouting: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"zenoh mode (={self.mode!r}) must be one of {list(MODES)}")
        for ep in (*self.connect, *self.listen):
            proto, sep, rest = ep.partition("/")
            if not sep or not rest or proto not in ("tcp", "udp", "tls", "quic", "ws",
                                                    "unixsock-stream"):
                raise ConfigError(f"zenoh endpoint (={ep!r}) must look like "
                                  "tcp/127.0.0.1:7447")
        if (self.user is None) != (self.password is None):
            raise ConfigError("zenoh user and password go together (both or neither)")
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ConfigError("zenoh mode 'client' needs --connect ENDPOINT")

    def to_config(self):  # -> zenoh.Config (imported here: protocol stays zenoh-free)
        import zenoh

        cfg = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen and self.mode != "client":
            cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.user is not None:
            cfg.insert_json5("transport/auth/usrpwd",
                             json.dumps({"user": self.user, "password": self.password}))
        return cfg


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=MODES, default=None,
                   help="session mode (default: router, embedded, on loopback)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="JSON5 config file")
    g.add_argument("--zenoh-user", default=None)
    g.add_argument("--zenoh-password", default=None)


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    mode = args.zenoh_mode or ("client" if args.connect and not args.listen else "router")
    listen: Sequence[str] = tuple(args.listen)
    if not listen and mode == "router" and args.zenoh_config is None:
        listen = DEFAULT_LISTEN
    return ZenohSettings(mode=mode, connect=tuple(args.connect), listen=tuple(listen),
                         config_file=args.zenoh_config, user=args.zenoh_user,
                         password=args.zenoh_password)
