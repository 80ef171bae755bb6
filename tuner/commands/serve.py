"""``tuner serve``: the CANopen master of a bus and the Zenoh face of its drives.

::

    tuner serve                                    # udp_multicast bus, embedded router
    tuner serve --interface virtual --channel t1 --realtime
    tuner serve --connect tcp/zenoh:7447 --zenoh-user tuner \\
                --zenoh-password-file /run/secrets/zenoh_password --enable-remote-tuning
    tuner serve --config serve.json

Precedence: flags over the ``--config`` JSON file over the defaults. The file::

    {"interface": "udp_multicast", "channel": "239.74.163.12", "port": 43114,
     "sync": "lockstep", "cycle": "1ms", "speed": 1.0, "batch_size": 50,
     "encoding": "cbor", "enable_remote_tuning": false,
     "zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"], "listen": [],
               "config": "router.json5", "user": "tuner",
               "password_file": "/run/secrets/zenoh_password"}}

Prints one JSON line ``{"event": "ready", ...}`` when the bus and the session are open,
serves until SIGINT/SIGTERM, then prints a summary line (``--json``: both are JSON;
otherwise the summary is human readable) and exits 0.
"""
from __future__ import annotations

import argparse
import json
import re
import signal
import threading
from pathlib import Path
from typing import Any

from protocol.bus import INTERFACES, BusConfig
from protocol.errors import ConfigError
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT
from tuner.service.link import SyncSettings
from tuner.service.service import ENCODINGS, ServiceConfig
from tuner.service.zconfig import (
    DEFAULT_LISTEN, MODES, ZenohSettings, add_zenoh_arguments, credentials_from_args,
)

FILE_KEYS = {"interface", "channel", "port", "sync", "cycle", "speed", "batch_size",
             "encoding", "enable_remote_tuning", "zenoh", "max_cycles", "bus_name",
             "journal"}
ZENOH_KEYS = {"mode", "connect", "listen", "config", "user", "password", "password_file"}


def parse_cycle(text: Any) -> float:
    """'1ms', '500us', '0.002s', 0.001 -> seconds."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return float(text)
    m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*(s|ms|us)?\s*", str(text))
    if not m:
        raise ConfigError(f"cycle (={text!r}) must look like 1ms, 500us or 0.001s")
    try:
        v = float(m.group(1))
    except ValueError as err:
        raise ConfigError(f"cycle (={text!r}) must look like 1ms, 500us or 0.001s") from err
    return v * {"s": 1.0, "ms": 1e-3, "us": 1e-6, None: 1.0}[m.group(2)]


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("serve", help="CANopen master + Zenoh face of the drives "
                                            "on a bus (telemetry, state, tune)")
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    b = p.add_argument_group("CAN bus")
    b.add_argument("--interface", choices=INTERFACES, default=None)
    b.add_argument("--channel", default=None,
                   help=f"multicast group / virtual channel / netdev ({DEFAULT_UDP_GROUP})")
    b.add_argument("--port", type=int, default=None, help=f"UDP port ({DEFAULT_UDP_PORT})")
    b.add_argument("--bus-name", default=None,
                   help="<bus> of the drive ids (default: udp, virtual or the netdev)")
    s = p.add_argument_group("SYNC")
    m = s.add_mutually_exclusive_group()
    m.add_argument("--lockstep", dest="sync", action="store_const", const="lockstep",
                   help="lockstep SYNC handshake: one SYNC per cycle once the drives' "
                        "TPDOs are in (default)")
    m.add_argument("--realtime", dest="sync", action="store_const", const="realtime",
                   help="SYNC producer at the cycle rate of the wall clock")
    m.add_argument("--no-sync", dest="sync", action="store_const", const="off",
                   help="produce no SYNC (another master does)")
    s.add_argument("--cycle", default=None, help="communication cycle (1ms)")
    s.add_argument("--speed", type=float, default=None,
                   help="lockstep pacing in x real time (1); 0 = as fast as the drives")
    s.add_argument("--max-cycles", type=int, default=None, help="stop SYNC after N cycles")
    t = p.add_argument_group("service")
    t.add_argument("--batch-size", type=int, default=None, help="samples per batch (50)")
    t.add_argument("--encoding", choices=ENCODINGS, default=None,
                   help="telemetry payload (cbor)")
    t.add_argument("--enable-remote-tuning", action="store_true", default=None,
                   help="answer tune requests (moves motors; off by default)")
    t.add_argument("--journal", default=None, metavar="FILE",
                   help="job journal: a restarted service reports the jobs it lost "
                        "'interrupted' and applies the restart policy (default: memory)")
    t.add_argument("--config", default=None, metavar="FILE", help="JSON config file")
    t.add_argument("--json", action="store_true", help="JSON summary line at exit")
    add_zenoh_arguments(p)


def _load(path: str) -> dict[str, Any]:
    try:
        d = json.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"config file {path!r} cannot be read: {err}") from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"config file {path!r} is not valid JSON: {err}") from err
    if not isinstance(d, dict):
        raise ConfigError(f"config file {path!r} must hold a JSON object")
    bad = sorted(set(d) - FILE_KEYS)
    if bad:
        raise ConfigError(f"config file key {bad[0]!r} is unknown; allowed: "
                          f"{sorted(FILE_KEYS)}")
    z = d.get("zenoh", {})
    if not isinstance(z, dict) or set(z) - ZENOH_KEYS:
        raise ConfigError(f"config file 'zenoh' must be an object with keys in "
                          f"{sorted(ZENOH_KEYS)}")
    return d


def config_from_args(args: argparse.Namespace) -> ServiceConfig:
    """The frozen service config: flags > config file > defaults."""
    f = _load(args.config) if args.config else {}

    def pick(flag: Any, k: str, default: Any) -> Any:
        return flag if flag is not None else f.get(k, default)

    interface = pick(args.interface, "interface", "udp_multicast")
    default_channel = DEFAULT_UDP_GROUP if interface == "udp_multicast" else \
        "vcan0" if interface == "socketcan" else "servotwin"
    port = pick(args.port, "port", DEFAULT_UDP_PORT)
    bus = BusConfig(interface=interface, port=port,
                    channel=pick(args.channel, "channel", default_channel))
    speed = pick(args.speed, "speed", 1.0)
    if speed is not None and speed == 0:
        speed = None
    sync = SyncSettings(mode=pick(args.sync, "sync", "lockstep"),
                        cycle=parse_cycle(pick(args.cycle, "cycle", "1ms")), speed=speed,
                        max_cycles=pick(args.max_cycles, "max_cycles", None))
    z = f.get("zenoh", {})
    zmode = args.zenoh_mode or z.get("mode")
    connect = tuple(args.connect) or tuple(z.get("connect", ()))
    listen = tuple(args.listen) or tuple(z.get("listen", ()))
    zfile = args.zenoh_config or z.get("config")
    if zmode is None:
        zmode = "client" if connect and not listen else "router"
    if zmode not in MODES:
        raise ConfigError(f"zenoh mode (={zmode!r}) must be one of {list(MODES)}")
    if not listen and zmode == "router" and zfile is None:
        listen = DEFAULT_LISTEN
    user, password = credentials_from_args(args, z)
    zs = ZenohSettings(mode=zmode, connect=connect, listen=listen, config_file=zfile,
                       user=user, password=password)
    remote = pick(args.enable_remote_tuning, "enable_remote_tuning", False)
    if not isinstance(remote, bool):
        raise ConfigError(f"enable_remote_tuning (={remote!r}) must be true or false")
    return ServiceConfig(bus=bus, sync=sync, zenoh=zs,
                         batch_size=pick(args.batch_size, "batch_size", 50),
                         encoding=pick(args.encoding, "encoding", "cbor"),
                         enable_remote_tuning=remote,
                         bus_name=pick(args.bus_name, "bus_name", None),
                         journal=pick(args.journal, "journal", None))


def run(args: argparse.Namespace) -> int:
    from tuner.service.service import TunerService

    cfg = config_from_args(args)
    stop = threading.Event()

    def _stop(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with TunerService(cfg) as svc:
            print(json.dumps({"event": "ready", "bus": {
                "interface": cfg.bus.interface, "channel": cfg.bus.channel,
                "port": cfg.bus.port, "name": cfg.name},
                "sync": {"mode": cfg.sync.mode, "cycle": cfg.sync.cycle,
                         "speed": cfg.sync.speed},
                # as the session uses them: a --zenoh-config file's endpoints too
                "zenoh": {k: v for k, v in cfg.zenoh.effective().items() if k != "user"},
                "remote_tuning": cfg.enable_remote_tuning}), flush=True)
            svc.run_forever(stop)
            assert svc.loop is not None, "the service is entered"
            summary: dict[str, Any] = {
                       "event": "stopped", "sync_sent": svc.loop.sync_sent,
                       "late_cycles": svc.loop.late_cycles,
                       "published_batches": svc.published_batches,
                       "published_samples": svc.published_samples,
                       "dropped_batches": svc.dropped_batches,
                       "drives": sorted(svc.monitor.drive_name(n)
                                        for n in svc.monitor.drives)}
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print(f"tuner serve: stopped after {summary['sync_sent']} SYNC, "
              f"{summary['published_samples']} samples published, "
              f"{summary['dropped_batches']} batches dropped; drives "
              f"{', '.join(summary['drives']) or 'none'}", flush=True)
    return 0
