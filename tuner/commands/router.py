"""``tuner router --config FILE``: a Zenoh router of a site, without zenohd.

::

    tuner router --config deploy/zenoh/router.json5 --listen tcp/127.0.0.1:7447
    tuner router --config deploy/zenoh/site-b/router.json5 \\
                 --listen tcp/127.0.0.1:7448 --connect tcp/127.0.0.1:7447

Opens one Zenoh session in router mode from the JSON5 file (the same file zenohd takes
with ``-c``: listen and connect endpoints, ``usrpwd`` authentication, access control),
``--listen`` / ``--connect`` replacing the file's endpoints; a relative
``dictionary_file`` is read next to the file. Prints one JSON line ``{"event": "ready",
"zid": ..., "listen": [...], "connect": [...]}`` once the router listens, routes until
SIGINT/SIGTERM, then prints ``{"event": "stopped", ...}`` (``--json``; otherwise one
human line) and exits 0. A router that connects to another one keeps retrying while the
other is unreachable: two such routers mesh two sites (``docs/service.md``).
"""
from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from typing import Any

from protocol.errors import ConfigError


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("router", help="a Zenoh router from a JSON5 config (a site's "
                                             "router without zenohd)")
    p.add_argument("--config", required=True, metavar="FILE",
                   help="router JSON5 (e.g. deploy/zenoh/router.json5)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen here instead of the file's endpoints (repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="connect here instead of the file's endpoints (repeatable)")
    p.add_argument("--json", action="store_true", help="JSON line at exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from tuner.service.zconfig import endpoints_of, router_config

    cfg = router_config(args.config, args.listen, args.connect)
    listen, connect = endpoints_of(cfg, "listen"), endpoints_of(cfg, "connect")
    stop = threading.Event()

    def _stop(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    try:
        try:
            session = zenoh.open(cfg)
        except zenoh.ZError as err:
            raise ConfigError(f"cannot open the router ({args.config}, listen {listen}, "
                              f"connect {connect}): {err}") from err
        try:
            zid = str(session.zid())
            print(json.dumps({"event": "ready", "zid": zid, "config": str(args.config),
                              "listen": listen, "connect": connect}), flush=True)
            while not stop.wait(0.2):      # a timed wait: the handlers get to run
                pass
            routers = sorted(str(z) for z in session.info.routers_zid())
            summary = {"event": "stopped", "zid": zid, "routers": routers,
                       "uptime_s": round(time.monotonic() - t0, 3)}
        finally:
            session.close()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print(f"tuner router: stopped after {summary['uptime_s']:.0f} s; connected "
              f"routers at the end: {', '.join(routers) or 'none'}", flush=True)
    return 0
