"""``tuner tune DRIVE``: commission a drive remotely, from any machine on the Zenoh network.

::

    tuner tune udp-5 --method lpp-pzc --model identify --connect tcp/host:7447 \\
               --zenoh-user operator --zenoh-password-file ~/.servotwin/operator.pw
    SERVOTWIN_ZENOH_USER=operator SERVOTWIN_ZENOH_PASSWORD=... tuner tune udp-5 --json

The request (``servotwin.tune-request/1``) is checked here before it is sent. The
service answers at once with the job id (the client names it: ``tune?job=<id>``, so
that it follows ``jobs/<id>`` from the first record on); a progress bar follows the
job's records, then the result table (``--json``: the final job record). Exit status 0
when the tuning is accepted, 1 when rejected, failed, interrupted or refused by the
service (busy drive, remote tuning off, no reply), 2 for bad arguments (here or in the
service's error reply naming a field).
"""
from __future__ import annotations

import argparse
import json
import queue
import secrets
import sys
import time
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError, ServotwinError
from protocol.keys import Topic, job_key, key, parse_drive_id
from protocol.schemas import JobRecord, SchemaError, TuneRequest
from tuner.commands._common import emit
from tuner.service.zconfig import add_zenoh_arguments, settings_from_args

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class Refused(ServotwinError):
    """The service refused the request or did not answer (exit 1)."""


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("tune", help="commission a drive remotely through the tuner "
                                           "service (progress bar, result table)")
    p.add_argument("drive", help="<bus>-<node>, e.g. udp-5")
    p.add_argument("--method", choices=("lpp-pzc", "pid-pzc", "pfc-sac"), default=None,
                   help="design method (default lpp-pzc)")
    p.add_argument("--model", default="declared",
                   help="declared, identify, or a plant model JSON file sent inline")
    p.add_argument("--tau", type=float, default=None, help="LPP tau [s]")
    p.add_argument("--radius", type=float, default=None,
                   help="determined-pole radius for the automatic tau (0.9)")
    p.add_argument("--max-overshoot", type=float, default=None, help="verify: %% limit")
    p.add_argument("--max-settling", type=float, default=None, help="verify: [s] limit")
    p.add_argument("--min-vibration-ratio", type=float, default=None,
                   help="verify: old / new residual vibration at least this")
    p.add_argument("--max-prediction-error", type=float, default=None,
                   help="verify: relative RMS measured vs predicted")
    p.add_argument("--sac-amplitude", type=float, default=None,
                   help="pfc-sac: square wave amplitude [plant unit]")
    p.add_argument("--sac-half-period", type=float, default=None,
                   help="pfc-sac: square wave half period [s]")
    p.add_argument("--sac-half-periods", type=int, default=None,
                   help="pfc-sac: half periods per run")
    p.add_argument("--no-store", action="store_true", help="do not store when accepted")
    p.add_argument("--job", default=None, help="job id (default: a random one)")
    p.add_argument("--timeout", type=float, default=900.0,
                   help="give up waiting for the job after this many seconds (900)")
    p.add_argument("--json", action="store_true", help="print the final job record as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_zenoh_arguments(p)
    p.set_defaults(func=run)


def request_from_args(args: argparse.Namespace) -> TuneRequest:
    """The request of the command line, validated as the service will (SchemaError)."""
    d: dict[str, Any] = {"schema": "servotwin.tune-request/1"}
    if args.method is not None:
        d["method"] = args.method
    model: Any = args.model
    if model not in ("declared", "identify"):
        try:
            model = json.loads(Path(model).read_text())
        except OSError as err:
            raise ConfigError(f"--model {args.model!r}: not 'declared', 'identify' or a "
                              f"readable plant model file ({err.strerror})") from err
        except json.JSONDecodeError as err:
            raise ConfigError(f"--model {args.model!r} is not valid JSON: {err}") from err
    d["model"] = model
    for flag, name in (("tau", "tau"), ("radius", "radius")):
        v = getattr(args, flag)
        if v is not None:
            d[name] = v
    verify = {k: v for k, v in (("max_overshoot_pct", args.max_overshoot),
                                ("max_settling_s", args.max_settling),
                                ("min_vibration_ratio", args.min_vibration_ratio),
                                ("max_prediction_error", args.max_prediction_error))
              if v is not None}
    if verify:
        d["verify"] = verify
    square = {k: v for k, v in (("amplitude", args.sac_amplitude),
                                ("half_period_s", args.sac_half_period),
                                ("half_periods", args.sac_half_periods)) if v is not None}
    if square:
        d["square"] = square
    if args.no_store:
        d["store"] = False
    return TuneRequest.from_dict(d)


def result_rows(rec: JobRecord) -> list[tuple[str, str]]:
    """The result table of a final job record: (what, value) rows."""
    r = dict(rec.result or {})
    rows = [("drive", rec.drive), ("job", rec.job), ("outcome", rec.state.upper()),
            ("reason", rec.reason or r.get("reason", ""))]
    if r.get("method"):
        rows.append(("method", str(r["method"])))
    des = r.get("design") or {}
    if des.get("params"):
        rows.append(("set", ", ".join(f"{k} = {float(v):.6g}"
                                      for k, v in des["params"].items())))
    if des.get("tau") is not None:
        rows.append(("tau", f"{float(des['tau']) * 1e3:.4f} ms"))
    for k in ("before", "after"):
        m = r.get(k)
        if m and m.get("metrics"):
            mm = m["metrics"]
            rows.append((f"move {k}", f"overshoot {mm['overshoot_pct']:.3f} %, settling "
                                      f"{mm['settling_time'] * 1e3:.2f} ms, residual "
                                      f"vibration {mm['residual_vibration']:.3g}"))
    for k in ("square_before", "square_after"):
        m = r.get(k)
        if m:
            rows.append((k.replace("_", " "), f"vibratory u_p rms {m['vibratory_rms']:.4g}, "
                                              "max steady-state error "
                                              f"{m['max_steady_state_error'] * 100:.2f} %"))
    for c in r.get("checks") or ():
        rows.append(("check", f"[{'ok' if c.get('passed') else 'FAIL'}] {c.get('text', '')}"))
    a = r.get("active")
    if a:
        rows.append(("active set", f"id {a['set_id']} CRC {a['crc32']}"
                                   f"{' (stored)' if r.get('stored') else ''}"))
    rows.append(("time", f"{rec.wall_s:.1f} s wall, {rec.sim_s:.1f} s simulated"))
    return rows


def render_table(rec: JobRecord) -> str:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=f"tuner tune {rec.drive}: {rec.state.upper()}", show_header=False)
    t.add_column("what", style="bold")
    t.add_column("value", overflow="fold")
    for k, v in result_rows(rec):
        t.add_row(escape(k), escape(v))
    con = Console(width=110, record=True, file=open("/dev/null", "w"))   # noqa: SIM115
    con.print(t)
    return con.export_text()


def _error_body(reply: Any) -> dict[str, Any]:
    try:
        d = json.loads(reply.err.payload.to_bytes())
        return d if isinstance(d, dict) else {"error": str(d)}
    except (ValueError, AttributeError):
        return {"error": "the service replied with an error it did not explain"}


class _Bar:
    """Progress on stderr: a rich bar on a terminal, one line per step otherwise."""

    def __init__(self, drive: str, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self.drive = drive
        self._last_step: str | None = None
        self._p: Any = None
        if self.tty:
            from rich.console import Console
            from rich.progress import (BarColumn, Progress, TextColumn,
                                       TimeElapsedColumn)

            self._p = Progress(TextColumn("{task.description}"), BarColumn(),
                               TextColumn("{task.percentage:>3.0f} %"), TimeElapsedColumn(),
                               TextColumn("{task.fields[sim]}"),
                               console=Console(file=sys.stderr), transient=False)
            self._p.start()
            self._task = self._p.add_task(f"{drive}: starting", total=100, sim="")

    def update(self, rec: JobRecord) -> None:
        if not self.enabled:
            return
        if self._p is not None:
            kw: dict[str, Any] = {"description": f"{self.drive}: {rec.step or rec.state}",
                                  "sim": f"{rec.sim_s:.1f} s simulated"}
            if rec.fraction is not None:
                kw["completed"] = 100.0 * rec.fraction
            if rec.final:
                kw["completed"] = 100.0
            self._p.update(self._task, **kw)
        elif rec.step != self._last_step or rec.final:
            frac = "" if rec.fraction is None else f" {100 * rec.fraction:3.0f} %"
            print(f"[{self.drive}] {rec.state}{frac} {rec.step}: {rec.message}".rstrip(),
                  file=sys.stderr, flush=True)
        self._last_step = rec.step

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except Refused as err:                  # a failure at run time, not bad input
        print(f"tuner: error: {err}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    import zenoh

    parse_drive_id(args.drive)
    request = request_from_args(args)
    if not args.timeout > 0:
        raise ConfigError(f"--timeout (={args.timeout!r}) must be > 0 s")
    job = args.job or f"t{secrets.token_hex(4)}"
    jkey = job_key(args.drive, job)
    settings = settings_from_args(args, "client", (DEFAULT_CONNECT,))
    records: queue.Queue[JobRecord] = queue.Queue()

    def on_record(sample: Any) -> None:
        try:
            records.put(JobRecord.decode(sample.payload.to_bytes()))
        except SchemaError:
            pass

    try:
        session = zenoh.open(settings.to_config())
    except zenoh.ZError as err:
        raise Refused(f"cannot open a Zenoh session ({settings.mode}, connect "
                      f"{list(settings.connect)}): {err}") from err
    bar = _Bar(args.drive, not args.no_progress)
    final: JobRecord | None = None
    try:
        session.declare_subscriber(jkey, on_record)
        replies = list(session.get(f"{key(args.drive, Topic.TUNE)}?job={job}",
                                   payload=json.dumps(request.to_dict()).encode(),
                                   timeout=30.0))
        if not replies:
            raise Refused(f"no reply from {key(args.drive, Topic.TUNE)} within 30 s: is "
                          "the drive alive, remote tuning enabled, and may this Zenoh user "
                          "query tune?")
        r = replies[0]
        if r.ok is None:
            body = _error_body(r)
            msg = f"the service refused the request: {body.get('error')}"
            if body.get("field"):
                raise ConfigError(msg)             # a bad field: exit 2
            raise Refused(msg)
        first = JobRecord.decode(r.ok.payload.to_bytes())
        bar.update(first)
        final = first if first.final else None
        deadline = time.monotonic() + args.timeout
        last_poll = time.monotonic()
        while final is None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise Refused(f"job {job} on {args.drive} not finished after "
                              f"{args.timeout:g} s (follow it on {jkey})")
            try:
                rec = records.get(timeout=min(1.0, left))
            except queue.Empty:
                rec = None
                if time.monotonic() - last_poll >= 5.0:    # a record may have been lost
                    last_poll = time.monotonic()
                    for rr in session.get(jkey, timeout=5.0):
                        if rr.ok is not None:
                            rec = JobRecord.decode(rr.ok.payload.to_bytes())
            if rec is None or rec.job != job:
                continue
            bar.update(rec)
            if rec.final:
                final = rec
    finally:
        bar.close()
        session.close()
    emit(final.to_dict(), args.json, lambda _: render_table(final))
    return 0 if final.state == "accepted" else 1
