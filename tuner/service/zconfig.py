"""Zenoh session settings of the tuner service, built at the CLI edge.

Precedence (lowest to highest): zenoh's defaults, ``--zenoh-config FILE`` (JSON5), then the
flags ``--zenoh-mode``, ``--connect``, ``--listen``, ``--zenoh-user``.
With no flags at all the service opens an embedded router listening on loopback, so one
machine needs nothing else. Multicast scouting stays off unless asked for.

Credentials (:func:`credentials_from_args`) come from a file or the environment, so that
no password shows in ``ps``: ``--zenoh-password-file FILE`` (first line; a Docker secret
such as ``/run/secrets/zenoh_password``), else ``$SERVOTWIN_ZENOH_PASSWORD_FILE``, else
``$SERVOTWIN_ZENOH_PASSWORD``; the user from ``--zenoh-user`` else
``$SERVOTWIN_ZENOH_USER``. ``--zenoh-password`` on the command line still works but is
visible to every user of the machine.
"""
from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from protocol.errors import ConfigError

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
ENV_USER = "SERVOTWIN_ZENOH_USER"
ENV_PASSWORD = "SERVOTWIN_ZENOH_PASSWORD"
ENV_PASSWORD_FILE = "SERVOTWIN_ZENOH_PASSWORD_FILE"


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

    def effective(self) -> dict[str, Any]:
        """Mode, listen and connect endpoints as the session will use them (the config
        file's included): what a ``ready`` line reports."""
        cfg = self.to_config()

        def get(k: str, default: Any) -> Any:
            try:
                v = json.loads(cfg.get_json(k))
            except Exception:  # noqa: BLE001 - key absent in this zenoh version
                return default
            return default if v is None else v

        listen = get("listen/endpoints", list(self.listen))
        connect = get("connect/endpoints", list(self.connect))
        if isinstance(listen, dict):            # per-mode form {router: [...], ...}
            listen = listen.get(self.mode, [])
        if isinstance(connect, dict):
            connect = connect.get(self.mode, [])
        return {"mode": self.mode, "listen": list(listen) if self.mode != "client" else [],
                "connect": list(connect), "user": self.user}


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=MODES, default=None,
                   help="session mode (default: router, embedded, on loopback)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="JSON5 config file")
    g.add_argument("--zenoh-user", default=None, help=f"user name (or ${ENV_USER})")
    g.add_argument("--zenoh-password-file", default=None, metavar="FILE",
                   help=f"file whose first line is the password (or ${ENV_PASSWORD_FILE}, "
                        f"or ${ENV_PASSWORD})")
    g.add_argument("--zenoh-password", default=None,
                   help="password on the command line (visible in ps: prefer "
                        "--zenoh-password-file)")


def read_password_file(path: str | os.PathLike[str], what: str = "--zenoh-password-file"
                       ) -> str:
    """The first line of a password file (a Docker secret), without its newline.

    Raises
    ------
    ConfigError
        The file cannot be read or its first line is empty.
    """
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"{what} {str(path)!r} cannot be read: {err.strerror}") from err
    line = text.splitlines()[0].strip() if text.strip() else ""
    if not line:
        raise ConfigError(f"{what} {str(path)!r} holds no password (first line empty)")
    return line


def credentials_from_args(args: argparse.Namespace, file_cfg: Mapping[str, Any] | None = None,
                          env: Mapping[str, str] | None = None
                          ) -> tuple[str | None, str | None]:
    """``(user, password)``: flags, then the environment, then a config file's ``user`` /
    ``password`` / ``password_file`` (see the module docstring). Both or neither."""
    env = os.environ if env is None else env
    f = dict(file_cfg or {})
    user = getattr(args, "zenoh_user", None) or env.get(ENV_USER) or f.get("user")
    pw_file = getattr(args, "zenoh_password_file", None)
    password: str | None = None
    if pw_file:
        password = read_password_file(pw_file)
    elif getattr(args, "zenoh_password", None):
        password = args.zenoh_password
    elif env.get(ENV_PASSWORD_FILE):
        password = read_password_file(env[ENV_PASSWORD_FILE], f"${ENV_PASSWORD_FILE}")
    elif env.get(ENV_PASSWORD):
        password = env[ENV_PASSWORD]
    elif f.get("password_file"):
        password = read_password_file(f["password_file"], "config file password_file")
    elif f.get("password"):
        password = str(f["password"])
    if (user is None) != (password is None):
        missing = "a password (--zenoh-password-file FILE or $" + ENV_PASSWORD + ")" \
            if password is None else "a user (--zenoh-user or $" + ENV_USER + ")"
        raise ConfigError(f"zenoh credentials need {missing}: user and password go together")
    return user, password


def settings_from_args(args: argparse.Namespace, default_mode: str | None = None,
                       default_connect: Sequence[str] = ()) -> ZenohSettings:
    """The session settings of the zenoh flags. ``default_mode`` / ``default_connect``:
    a client command's defaults (``tuner watch``, ``tuner tune``)."""
    connect = tuple(args.connect) or (() if args.zenoh_config else tuple(default_connect))
    mode = args.zenoh_mode or default_mode or ("client" if connect and not args.listen
                                               else "router")
    listen: Sequence[str] = tuple(args.listen)
    if not listen and mode == "router" and args.zenoh_config is None:
        listen = DEFAULT_LISTEN
    user, password = credentials_from_args(args)
    return ZenohSettings(mode=mode, connect=connect, listen=tuple(listen),
                         config_file=args.zenoh_config, user=user, password=password)


def router_config(path: str | os.PathLike[str], listen: Sequence[str] = (),
                  connect: Sequence[str] = ()) -> Any:
    """A ``zenoh.Config`` for a router from a JSON5 file (``tuner router``): mode
    ``router`` whatever the file says, ``listen`` / ``connect`` endpoints (when given)
    in place of the file's, and a relative ``transport/auth/usrpwd/dictionary_file``
    taken relative to the file's folder (as it reads in the file), not to the current
    directory.

    Raises
    ------
    ConfigError
        The file cannot be read or parsed, or an endpoint is malformed.
    """
    import zenoh

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"router config {str(p)!r} is not a file")
    ZenohSettings(mode="router", connect=tuple(connect), listen=tuple(listen))  # endpoints
    try:
        cfg = zenoh.Config.from_file(str(p))
    except (zenoh.ZError, ValueError) as err:
        raise ConfigError(f"router config {str(p)!r} cannot be parsed: {err}") from err
    cfg.insert_json5("mode", json.dumps("router"))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    try:
        dic = json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file"))
    except Exception:  # noqa: BLE001 - no usrpwd section in this file
        dic = None
    if isinstance(dic, str) and dic and not Path(dic).is_absolute():
        full = (p.resolve().parent / dic)
        if not full.is_file():
            raise ConfigError(f"router config {str(p)!r}: dictionary_file {dic!r} is not "
                              f"a file next to it ({full})")
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(full)))
    return cfg


def endpoints_of(cfg: Any, name: str, mode: str = "router") -> list[str]:
    """``listen`` or ``connect`` endpoints of a ``zenoh.Config`` (plain or per mode)."""
    try:
        v = json.loads(cfg.get_json(f"{name}/endpoints"))
    except Exception:  # noqa: BLE001 - key absent
        return []
    if isinstance(v, dict):
        v = v.get(mode, [])
    return [str(e) for e in v or []]
