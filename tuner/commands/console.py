"""``tuner console``: the web console of the drives (HTTP + WebSocket, per-user Zenoh sessions).

::

    tuner console                                   # http://127.0.0.1:8765, router on loopback
    tuner console --http 0.0.0.0:8765 --connect tcp/site:7447

Runs anywhere on the Zenoh network, next to ``tuner serve`` or on another machine. Each
browser user logs in with a Zenoh user of the router (``operator``, ``monitor``): the
console opens that user's own session, so the router's access control decides what the
user may do; where the router asks no credentials there is no login. Prints one JSON
line ``{"event": "ready", "http": URL, ...}`` when it listens; serves until SIGINT or
SIGTERM.
"""
from __future__ import annotations

import argparse
import json
from typing import Any

DEFAULT_HTTP = "127.0.0.1:8765"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("console", help="web console: drives, scope, identification, "
                                              "tune, events (per-user Zenoh sessions)")
    p.add_argument("--http", default=DEFAULT_HTTP, metavar="HOST:PORT",
                   help=f"where the console listens ({DEFAULT_HTTP}; port 0: any free)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"the Zenoh router ({DEFAULT_CONNECT}; repeatable)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="JSON5 Zenoh config of the users' sessions (e.g. TLS)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from tuner.console.server import ConsoleConfig, parse_http, serve
    from tuner.service.zconfig import ZenohSettings

    host, port = parse_http(args.http)
    connect = tuple(args.connect) or (DEFAULT_CONNECT,)
    ZenohSettings(mode="client", connect=connect, listen=())        # validates endpoints
    cfg = ConsoleConfig(host=host, port=port, connect=connect, zenoh_config=args.zenoh_config)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for s in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(s, stop.set)
        await serve(cfg, lambda d: print(json.dumps(d), flush=True), stop)

    asyncio.run(main())
    print(json.dumps({"event": "stopped"}), flush=True)
    return 0
