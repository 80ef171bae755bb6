"""One browser user's Zenoh session and what it has seen (the console's I/O edge).

A :class:`Hub` owns one Zenoh session, opened with the user's own credentials (or none
where the router asks none), so that the router's access control decides what the user
sees and may do; the console adds no rights of its own. It subscribes the whole tree
(``servo/@v1/**`` by topic, liveliness with history), feeds the pure models of
:mod:`tuner.console.model` under one lock, and hands each update to the asyncio loop of
the HTTP server (``loop.call_soon_threadsafe``), which sends it to the user's WebSockets.

Queries (``params``, ``ident``, ``tune``) block: the server runs them in
its executor. What the user may do is probed, not assumed: a ``tune`` query with a
request the service refuses on sight (``method: "probe"``) gets the service's error reply
when the router lets the user's queries through, and no reply when its ACL does not
(:func:`capability_of`). The router refuses a forged request the same way.
"""
from __future__ import annotations

import asyncio
import json
import logging
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from protocol.errors import ConfigError, ServotwinError
from protocol.keys import Topic, any_drive, job_key, key, split_key
from protocol.schemas import (
    DriveEvent, DriveState, JobRecord, SchemaError, TuneRequest,
)
from tuner.console.model import DriveTable, EventLog, ScopeBuffer, ScopeFeed
from tuner.service.zconfig import ZenohSettings

log = logging.getLogger("tuner.console")

#: the capability probe: a tune request every service refuses before anything happens
PROBE = json.dumps({"schema": "servotwin.tune-request/1", "method": "probe"}).encode()
QUERY_TIMEOUT = 10.0
PROBE_TIMEOUT = 3.0


class Refused(ServotwinError):
    """No reply or an error reply: the router's ACL or the service refused a query."""


def capability_of(replies: list[tuple[bool, dict[str, Any]]]) -> str:
    """What the probe's replies say (pure): ``tune`` (the service answered the probe: the
    user's queries reach it), ``disabled`` (they reach it, remote tuning is off),
    ``denied`` (no reply: the router's access control drops the user's tune queries)."""
    if not replies:
        return "denied"
    ok, body = replies[0]
    if not ok and "remote tuning is disabled" in str(body.get("error", "")):
        return "disabled"
    return "tune"


def _body(payload: Any) -> dict[str, Any]:
    try:
        d = json.loads(payload.to_bytes())
    except (ValueError, AttributeError):
        return {"error": "a reply that is not JSON"}
    return d if isinstance(d, dict) else {"value": d}


@dataclass(eq=False)
class Client:
    """One WebSocket of the user: a queue the hub fills, the drive its scope shows."""

    queue: asyncio.Queue[dict[str, Any]]
    scope: str | None = None
    dropped: int = 0


@dataclass
class Hub:
    """A user's session (see the module docstring)."""

    session: Any
    user: str | None
    loop: asyncio.AbstractEventLoop
    wall: Callable[[], float] = time.time
    lock: threading.Lock = field(default_factory=threading.Lock)
    table: DriveTable = field(default_factory=DriveTable)
    events: EventLog = field(default_factory=EventLog)
    feeds: dict[str, ScopeFeed] = field(default_factory=dict)
    buffers: dict[str, ScopeBuffer] = field(default_factory=dict)
    jobs: dict[str, dict[str, Any]] = field(default_factory=dict)       # drive -> last
    caps: dict[str, str] = field(default_factory=dict)
    clients: set[Any] = field(default_factory=set)
    schema_errors: int = 0
    _decl: list[Any] = field(default_factory=list)

    # ------------------------------------------------------------ lifecycle
    @classmethod
    def open(cls, settings: ZenohSettings, loop: asyncio.AbstractEventLoop) -> "Hub":
        """Open the session (blocking: run it in an executor) and subscribe.

        Raises
        ------
        Refused
            The router refused the session (credentials) or cannot be reached.
        """
        import zenoh

        try:
            session = zenoh.open(settings.to_config())
        except zenoh.ZError as err:
            raise Refused(f"the Zenoh router {list(settings.connect)} refused or did not "
                          f"answer a session for "
                          f"{settings.user or 'a user without credentials'}: {err}") from err
        hub = cls(session, settings.user, loop)
        hub._subscribe()
        return hub

    def _subscribe(self) -> None:
        import zenoh

        s = self.session
        self._decl = [
            s.declare_subscriber(any_drive(Topic.TELEMETRY), self._guard(self._on_telemetry)),
            s.declare_subscriber(any_drive(Topic.STATE), self._guard(self._on_state)),
            s.declare_subscriber(any_drive(Topic.EVENTS), self._guard(self._on_event)),
            s.declare_subscriber(any_drive(Topic.JOBS), self._guard(self._on_job)),
            s.liveliness().declare_subscriber(
                any_drive(Topic.ALIVE),
                self._guard(lambda smp: self._on_alive(
                    smp, smp.kind == zenoh.SampleKind.PUT)), history=True),
        ]

    def close(self) -> None:
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------ callbacks
    def _guard(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            try:
                fn(sample)
            except (SchemaError, ConfigError, ValueError) as err:
                with self.lock:
                    self.schema_errors += 1
                log.warning("%s: record skipped: %s", sample.key_expr, err)
        return cb

    def _send(self, msg: dict[str, Any]) -> None:
        """From any thread: to every WebSocket of the user (telemetry only to the
        sockets whose scope shows that drive)."""
        try:
            self.loop.call_soon_threadsafe(self._fanout, msg)
        except RuntimeError:                # the loop is closed: the console stops
            pass

    def _fanout(self, msg: dict[str, Any]) -> None:
        drive = msg.get("drive")
        for c in list(self.clients):
            if msg["type"] == "scope" and c.scope != drive:
                continue
            try:
                c.queue.put_nowait(msg)
            except asyncio.QueueFull:
                c.dropped += 1

    def _on_alive(self, sample: Any, alive: bool) -> None:
        drive = split_key(str(sample.key_expr))[0]
        with self.lock:
            changed = self.table.set_alive(drive, alive, self.wall())
        if changed:
            self._send_drives()
        if alive:
            threading.Thread(target=self._discover, args=(drive,), daemon=True,
                             name=f"console-discover-{drive}").start()

    def _discover(self, drive: str) -> None:
        """A drive appeared: its params (plant, heartbeat, state) and what the user may
        do with it."""
        try:
            rec = self.query_json(key(drive, Topic.PARAMS), timeout=QUERY_TIMEOUT)
            with self.lock:
                self.table.add_params(drive, rec)
        except Refused as err:
            log.info("%s: params not read: %s", drive, err)
        self.probe(drive)
        self._send_drives()

    def probe(self, drive: str) -> str:
        cap = capability_of(self._replies(key(drive, Topic.TUNE), PROBE, PROBE_TIMEOUT))
        with self.lock:
            self.caps[drive] = cap
        self._send({"type": "caps", "caps": dict(self.caps)})
        return cap

    def _on_state(self, sample: Any) -> None:
        s = DriveState.from_dict(json.loads(sample.payload.to_bytes()))
        with self.lock:
            self.table.add_state(s, self.wall())
        self._send_drives()

    def _on_event(self, sample: Any) -> None:
        e = DriveEvent.from_dict(json.loads(sample.payload.to_bytes()))
        with self.lock:
            self.table.add_event(e, self.wall())
            row = self.events.add(e)
        self._send({"type": "event", "drive": e.drive, "event": row})
        self._send_drives()

    def _on_job(self, sample: Any) -> None:
        rec = JobRecord.decode(sample.payload.to_bytes())
        d = rec.to_dict()
        with self.lock:
            self.jobs[rec.drive] = d
        self._send({"type": "job", "drive": rec.drive, "job": d})

    def _on_telemetry(self, sample: Any) -> None:
        from tuner.service.service import decode_telemetry

        rec = decode_telemetry(sample)
        with self.lock:
            feed = self.feeds.get(rec.drive)
            if feed is None:
                feed = self.feeds[rec.drive] = ScopeFeed(rec.drive)
                self.buffers[rec.drive] = ScopeBuffer()
            frame = feed.add(rec)
            self.buffers[rec.drive].add(frame)
            stats = feed.stats.to_dict()
        self._send({"type": "scope", "drive": rec.drive, "frame": frame, "stats": stats})

    def _send_drives(self) -> None:
        self._send({"type": "drives", "rows": self.drive_rows()})

    # -------------------------------------------------------------- views
    def drive_rows(self) -> list[dict[str, Any]]:
        with self.lock:
            rows = self.table.rows(self.wall())
            for r in rows:
                r["may_tune"] = self.caps.get(r["drive"])
            return rows

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            return {"type": "snapshot", "user": self.user, "events": self.events.rows(),
                    "caps": dict(self.caps), "jobs": dict(self.jobs)}

    # ------------------------------------------------------------ queries
    def _replies(self, selector: str, payload: bytes | None, timeout: float
                 ) -> list[tuple[bool, dict[str, Any]]]:
        import zenoh

        try:
            got = list(self.session.get(selector, payload=payload, timeout=timeout))
        except zenoh.ZError as err:
            raise Refused(f"query {selector} failed: {err}") from err
        return [(r.ok is not None, _body(r.ok.payload if r.ok is not None
                                         else r.err.payload)) for r in got]

    def query_json(self, selector: str, payload: bytes | None = None,
                   timeout: float = QUERY_TIMEOUT) -> dict[str, Any]:
        """The first reply of a query; :class:`Refused` for none or an error reply."""
        replies = self._replies(selector, payload, timeout)
        if not replies:
            raise Refused(f"no reply from {selector} within {timeout:g} s for "
                          f"{self.user or 'this console'}: the router's access control "
                          "refused the query, or the drive or service is gone")
        ok, body = replies[0]
        if not ok:
            err = Refused(f"{selector}: {body.get('error', body)}")
            err.field = body.get("field")            # type: ignore[attr-defined]
            raise err
        return body

    def start_tune(self, drive: str, request: dict[str, Any]) -> dict[str, Any]:
        """Send a tune request through the user's session (the router's ACL decides);
        the ``started`` record. Raises SchemaError (bad request, checked here first)
        or Refused."""
        req = TuneRequest.from_dict({"schema": "servotwin.tune-request/1", **request})
        job = "c" + secrets.token_hex(6)
        job_key(drive, job)
        return self.query_json(f"{key(drive, Topic.TUNE)}?job={job}",
                               json.dumps(req.to_dict()).encode(), timeout=QUERY_TIMEOUT)

    def params(self, drive: str) -> dict[str, Any]:
        rec = self.query_json(key(drive, Topic.PARAMS))
        with self.lock:
            self.table.add_params(drive, rec)
        return rec

    def identification(self, drive: str) -> dict[str, Any]:
        """The service's ``ident`` reply (``servotwin.ident/1``): the drive's last
        identification and last verification moves of this service run."""
        return self.query_json(key(drive, Topic.IDENT))

    def scope_columns(self, drive: str) -> dict[str, list[Any]]:
        with self.lock:
            buf = self.buffers.get(drive)
            if buf is None:
                raise ConfigError(f"no telemetry of {drive} seen by this console yet")
            return buf.columns()
