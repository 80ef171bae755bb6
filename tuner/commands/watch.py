"""``tuner watch <drive>``: live telemetry and state of one drive, from anywhere on Zenoh.

::

    tuner watch udp-5                                  # router on tcp/127.0.0.1:7447
    tuner watch udp-5 --connect tcp/site:7447 --zenoh-user monitor --zenoh-password-file F
    tuner watch udp-5 --duration 5 --plot last5s.png --json

The terminal view refreshes twice a second until Ctrl-C (or ``--duration`` seconds);
``--plot FILE.png`` saves the last ``--window`` seconds of drive time at the end;
``--json`` prints the final summary (samples, losses, state, last events) as JSON.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from protocol.keys import Topic, key, parse_drive_id
from protocol.schemas import DriveEvent, DriveState, SchemaError
from tuner.commands._common import emit
from tuner.service.zconfig import ZenohSettings, add_zenoh_arguments, settings_from_args

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("watch", help="live telemetry and state of one drive "
                                            "(terminal view, --plot PNG)")
    p.add_argument("drive", help="<bus>-<node>, e.g. udp-5")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--window", type=float, default=5.0,
                   help="seconds of drive time kept for --plot (5)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="save the last --window seconds as a PNG at the end")
    p.add_argument("--json", action="store_true", help="JSON summary at the end, no view")
    add_zenoh_arguments(p)
    p.set_defaults(func=run)


def _settings(args: argparse.Namespace) -> ZenohSettings:
    return settings_from_args(args, "client", (DEFAULT_CONNECT,))


def run(args: argparse.Namespace) -> int:
    import zenoh

    from protocol.errors import ConfigError
    from tuner.service.service import decode_telemetry
    from tuner.service.watch import WatchView, plot_window

    parse_drive_id(args.drive)
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration (={args.duration!r}) must be > 0 s")
    view = WatchView(args.drive, args.window)
    settings = _settings(args)
    lock = threading.Lock()
    stop = threading.Event()
    bad = []

    def guarded(fn):
        def cb(sample: Any) -> None:
            try:
                with lock:
                    fn(sample)
            except SchemaError as err:
                bad.append(str(err))
        return cb

    old = {s: signal.signal(s, lambda *a: stop.set()) for s in (signal.SIGINT,
                                                                  signal.SIGTERM)}
    try:
        try:
            session_cm = zenoh.open(settings.to_config())
        except zenoh.ZError as err:
            raise ConfigError(f"cannot open a Zenoh session ({settings.mode}, connect "
                              f"{list(settings.connect)}): {err}") from err
        with session_cm as session:
            d = args.drive
            session.declare_subscriber(key(d, Topic.TELEMETRY),
                                       guarded(lambda s: view.add_record(decode_telemetry(s))))
            session.declare_subscriber(key(d, Topic.STATE), guarded(
                lambda s: view.add_state(DriveState.from_dict(json.loads(
                    s.payload.to_bytes())))))
            session.declare_subscriber(key(d, Topic.EVENTS), guarded(
                lambda s: view.add_event(DriveEvent.from_dict(json.loads(
                    s.payload.to_bytes())))))
            session.liveliness().declare_subscriber(
                key(d, Topic.ALIVE),
                guarded(lambda s: view.set_alive(s.kind == zenoh.SampleKind.PUT)),
                history=True)
            # state is published on change: a late joiner asks params for the current one
            try:
                for r in session.get(key(d, Topic.PARAMS), timeout=5.0):
                    if r.ok is not None:
                        st = json.loads(r.ok.payload.to_bytes()).get("state")
                        if st is not None:
                            with lock:
                                if view.state is None:
                                    view.add_state(DriveState.from_dict(st))
            except (zenoh.ZError, ValueError, SchemaError):
                pass
            t_end = None if args.duration is None else time.monotonic() + args.duration
            interactive = not args.json and sys.stdout.isatty()
            while not stop.is_set():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                stop.wait(0.5 if t_end is None else min(0.5, max(0.0, t_end
                                                                 - time.monotonic())))
                if interactive:
                    with lock:
                        text = view.render()
                    sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
                    sys.stdout.flush()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    with lock:
        summary = view.summary()
        if view.alive is None:
            summary["alive"] = False
        summary["schema_errors"] = bad[:5]
        if args.plot:
            summary["plot"] = str(plot_window(view, args.plot))
        text = view.render()
    emit(summary, args.json, lambda _: text)
    return 0
