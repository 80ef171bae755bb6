"""``TunerService``: the CANopen master of one bus and the Zenoh face of its drives.

One Zenoh session per process, opened in :meth:`TunerService.__enter__` and closed in
``__exit__``. Per drive seen on the bus (``<drive>`` = ``<bus>-<node>``), declared once:

* publishers ``telemetry`` (CBOR or JSON :class:`~protocol.schemas.TelemetryBatch`,
  fed through a bounded queue by its own thread, congestion control BLOCK), ``state``
  (JSON, on change), ``events`` (JSON);
* the liveliness token ``alive`` while its heartbeat is seen (undeclared on loss);
* queryables ``params`` (active set + declared model, read by SDO) and ``tune`` (a
  :class:`~protocol.schemas.TuneRequest` as JSON; the reply is the commissioning
  result; progress under ``jobs/<id>``, the id given by the selector parameter
  ``?job=<id>`` or made up by the service; one job per drive, a second request is
  refused while one runs; malformed requests get an error reply naming the field;
  off unless enabled).

The bus side is :class:`~tuner.service.link.BusLoop` (one reader thread, SYNC producer)
feeding the pure :class:`~tuner.service.decode.BusMonitor`.
"""
from __future__ import annotations

import json
import logging
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from protocol.bus import BusConfig
from protocol.errors import ConfigError, ServotwinError
from protocol.keys import Topic, job_key, key
from protocol.schemas import (
    DriveEvent, DriveState, SchemaError, TelemetryBatch, TuneRequest, error_reply, jsonable,
)
from tuner.service.decode import (
    BusMonitor, DriveSample, HeartbeatConsumer, Liveliness, Output,
)
from tuner.service.jobs import RESULT_SCHEMA, Busy, JobBook, JobProgress, TuneBackend
from tuner.service.link import BusLoop, SyncSettings
from tuner.service.telemetry import TelemetryBatcher
from tuner.service.zconfig import ZenohSettings

log = logging.getLogger("tuner.service")
ENCODINGS = ("cbor", "json")


@dataclass(frozen=True)
class ServiceConfig:
    """Everything ``tuner serve`` needs, built once at the CLI edge.

    Parameters
    ----------
    bus : BusConfig
    sync : SyncSettings
    zenoh : ZenohSettings
    batch_size : int
        Telemetry samples per published batch (50 at 1 kHz: 20 batches/s per drive).
    encoding : str
        Telemetry payload: ``cbor`` (default, the high-rate stream) or ``json``.
    queue_size : int
        Bound of the telemetry queue [batches]; when full the oldest batch is dropped
        (the subscriber sees the gap in the sequence numbers).
    max_batch_age : float
        A partial batch is published when its first sample is this old [s wall].
    enable_remote_tuning : bool
        Answer ``tune`` requests (moves motors); off by default.
    heartbeat_default : float
        Heartbeat period assumed before the drive's 0x1017 is read [s].
    heartbeat_factor : float
        Consumer timeout in heartbeat periods (< 3).
    bus_name : str or None
        ``<bus>`` of the drive ids (default: ``BusConfig.name``).
    """

    bus: BusConfig = field(default_factory=BusConfig)
    sync: SyncSettings = field(default_factory=SyncSettings)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    batch_size: int = 50
    encoding: str = "cbor"
    queue_size: int = 256
    enable_remote_tuning: bool = False
    max_batch_age: float = 0.25
    heartbeat_default: float = 1.0
    heartbeat_factor: float = 2.0
    bus_name: str | None = None

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ConfigError(f"telemetry encoding (={self.encoding!r}) must be one of "
                              f"{list(ENCODINGS)}")
        if not isinstance(self.batch_size, int) or not 1 <= self.batch_size <= 10_000:
            raise ConfigError(f"batch size (={self.batch_size!r}) must be in [1, 10000]")
        if not isinstance(self.queue_size, int) or not 1 <= self.queue_size <= 100_000:
            raise ConfigError(f"queue size (={self.queue_size!r}) must be in [1, 100000]")
        if not (isinstance(self.max_batch_age, (int, float)) and 0 < self.max_batch_age
                <= 60):
            raise ConfigError(f"max batch age (={self.max_batch_age!r}) must be in (0, 60] s")
        HeartbeatConsumer(self.heartbeat_default, self.heartbeat_factor)   # validates

    @property
    def name(self) -> str:
        return self.bus_name or self.bus.name


@dataclass
class _DriveFace:
    """The Zenoh declarations of one drive (declared once)."""

    node: int
    telemetry: Any
    state: Any
    events: Any
    queryables: list[Any]
    token: Any = None
    last_state: bytes | None = None


def _encoding(name: str) -> Any:
    import zenoh

    return zenoh.Encoding.APPLICATION_CBOR if name == "cbor" else \
        zenoh.Encoding.APPLICATION_JSON


def decode_telemetry(sample: Any) -> TelemetryBatch:
    """A telemetry :class:`zenoh.Sample` back to a batch (CBOR or JSON by its encoding)."""
    enc = str(sample.encoding)
    return TelemetryBatch.decode(sample.payload.to_bytes(),
                                 "cbor" if "cbor" in enc else "json")


class TunerService:
    """The service (context manager).

    Parameters
    ----------
    config : ServiceConfig
    backend : TuneBackend, optional
        Runs commissioning jobs (default :func:`tuner.service.backend.master_backend`:
        the master's workflow on this service's bus).
    session : zenoh.Session, optional
        Use this session instead of opening one (not closed on exit).
    loop : BusLoop, optional
        Use this bus loop (tests with an in-process bus); closed on exit.
    """

    def __init__(self, config: ServiceConfig, backend: TuneBackend | None = None,
                 session: Any = None, loop: BusLoop | None = None,
                 wall: Callable[[], float] = time.time) -> None:
        self.config = config
        self.wall = wall
        self._backend = backend
        self._own_session = session is None
        self.session = session
        self.monitor = BusMonitor(config.name, config.sync.cycle,
                                  HeartbeatConsumer(config.heartbeat_default,
                                                    config.heartbeat_factor))
        self._given_loop = loop
        self.loop: BusLoop | None = None
        self.jobs = JobBook()
        self._faces: dict[str, _DriveFace] = {}
        self._batchers: dict[str, TelemetryBatcher] = {}
        self._batch_t0: dict[str, float] = {}      # wall time of a batch's first sample
        self._q: queue.Queue[TelemetryBatch | None] = queue.Queue(config.queue_size)
        self._pub_thread: threading.Thread | None = None
        self._workers = ThreadPoolExecutor(max_workers=4, thread_name_prefix="tuner-query")
        self._lock = threading.RLock()
        self._sdo_locks: dict[int, threading.Lock] = {}
        self._clients: dict[int, Any] = {}
        self._watches: dict[int, Any] = {}         # node -> MasterWatch (0x1016 entry)
        self.dropped_batches = 0
        self.published_batches = 0
        self.published_samples = 0
        self._closed = False

    # ============================================================ lifecycle
    def __enter__(self) -> "TunerService":
        import zenoh

        if self.session is None:
            z = self.config.zenoh
            try:
                self.session = zenoh.open(z.to_config())
            except zenoh.ZError as err:
                raise ConfigError(f"cannot open the Zenoh session (mode {z.mode}, connect "
                                  f"{list(z.connect)}, listen {list(z.listen)}): {err}") \
                    from err
        if self._given_loop is not None:
            self.loop = self._given_loop
            self.loop.monitor = self.monitor
            self.loop.sink = self._sink
        else:
            try:
                self.loop = BusLoop.open(self.config.bus, self.monitor, self._sink,
                                         self.config.sync)
            except BaseException:
                if self._own_session:
                    self.session.close()
                raise
        self.loop.on_tick = self._tick
        self._pub_thread = threading.Thread(target=self._publish_loop,
                                            name="tuner-telemetry", daemon=True)
        self._pub_thread.start()
        self.loop.start()
        from tuner.master.supervision import MasterHeartbeat

        MasterHeartbeat.of(self.loop.network).acquire()     # the drives watch it (0x1016)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.loop is not None:
            self._release_drives()
            self.loop.stop()
        with self._lock:
            for drive, b in self._batchers.items():
                batch = b.flush()
                if batch is not None:
                    self._enqueue(batch)
        self._q.put(None)
        if self._pub_thread is not None:
            self._pub_thread.join(5.0)
        self._workers.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            for face in self._faces.values():
                for obj in (face.token, face.telemetry, face.state, face.events,
                            *face.queryables):
                    if obj is not None:
                        try:
                            obj.undeclare()
                        except Exception:  # noqa: BLE001 - session may be closing
                            pass
            self._faces.clear()
        if self.loop is not None:
            self.loop.close()
        if self._own_session and self.session is not None:
            self.session.close()

    def run_forever(self, stop: threading.Event) -> None:
        """Block until ``stop`` is set or the bus loop fails (then raise its error)."""
        while not stop.wait(0.2):
            if self.loop is not None and self.loop.error is not None:
                raise self.loop.error

    # ================================================================ sink
    def _sink(self, outputs: Sequence[Output]) -> None:
        """Monitor outputs (bus loop thread) -> Zenoh."""
        for o in outputs:
            if isinstance(o, DriveSample):
                b = self._batchers.get(o.drive)
                if b is None:
                    self._face(o.drive, o.node)
                    b = self._batchers[o.drive]
                if o.drive not in self._batch_t0:
                    self._batch_t0[o.drive] = self.wall()
                batch = b.add(o.sample)
                if batch is not None:
                    del self._batch_t0[o.drive]
                    self._enqueue(batch)
            elif isinstance(o, DriveState):
                self._publish_state(o)
            elif isinstance(o, DriveEvent):
                self._publish_event(o)
            elif isinstance(o, Liveliness):
                self._liveliness(o)

    def _tick(self, wall: float) -> None:
        """Bus loop, every 50 ms: a partial batch older than ``max_batch_age`` goes out
        (a slow or stopped SYNC does not hold samples back)."""
        for drive, t0 in list(self._batch_t0.items()):
            if wall - t0 >= self.config.max_batch_age:
                del self._batch_t0[drive]
                batch = self._batchers[drive].flush()
                if batch is not None:
                    self._enqueue(batch)

    def _enqueue(self, batch: TelemetryBatch) -> None:
        while True:
            try:
                self._q.put_nowait(batch)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped_batches += 1
                except queue.Empty:
                    pass

    def _publish_loop(self) -> None:
        enc = self.config.encoding
        while True:
            batch = self._q.get()
            if batch is None:
                return
            face = self._faces.get(batch.drive)
            if face is None:
                continue
            payload = batch.to_cbor() if enc == "cbor" else \
                json.dumps(batch.to_dict(), separators=(",", ":")).encode()
            try:
                face.telemetry.put(payload)
            except Exception as err:  # noqa: BLE001 - session closing
                log.warning("telemetry put failed: %s", err)
                continue
            self.published_batches += 1
            self.published_samples += len(batch)

    def _publish_state(self, s: DriveState) -> None:
        face = self._face(s.drive, self._node_of(s.drive))
        payload = json.dumps(s.to_dict(), separators=(",", ":")).encode()
        face.last_state = payload
        face.state.put(payload)

    def _publish_event(self, e: DriveEvent) -> None:
        face = self._face(e.drive, self._node_of(e.drive))
        face.events.put(json.dumps(e.to_dict(), separators=(",", ":"),
                                   default=str).encode())

    def publish_event(self, drive: str, kind: str, message: str,
                      detail: Mapping[str, Any] | None = None) -> None:
        """Publish a service event (commit, rollback, store, job) for ``drive``."""
        self._publish_event(DriveEvent(drive, kind, self.wall(), message, dict(detail or {})))

    def _liveliness(self, o: Liveliness) -> None:
        face = self._face(o.drive, o.node)
        with self._lock:
            if o.alive and face.token is None:
                face.token = self.session.liveliness().declare_token(key(o.drive, Topic.ALIVE))
                self._workers.submit(self._discover, o.node)
            elif not o.alive and face.token is not None:
                face.token.undeclare()
                face.token = None

    @staticmethod
    def _node_of(drive: str) -> int:
        return int(drive.rpartition("-")[2])

    def _face(self, drive: str, node: int) -> _DriveFace:
        face = self._faces.get(drive)
        if face is not None:
            return face
        import zenoh

        with self._lock:
            face = self._faces.get(drive)
            if face is not None:
                return face
            s = self.session
            face = _DriveFace(
                node=node,
                telemetry=s.declare_publisher(
                    key(drive, Topic.TELEMETRY), encoding=_encoding(self.config.encoding),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE),
                state=s.declare_publisher(key(drive, Topic.STATE),
                                          encoding=zenoh.Encoding.APPLICATION_JSON),
                events=s.declare_publisher(key(drive, Topic.EVENTS),
                                           encoding=zenoh.Encoding.APPLICATION_JSON,
                                           congestion_control=zenoh.CongestionControl.BLOCK),
                queryables=[])
            face.queryables.append(s.declare_queryable(
                key(drive, Topic.PARAMS), lambda q, d=drive, n=node: self._on_params(q, d, n)))
            face.queryables.append(s.declare_queryable(
                key(drive, Topic.TUNE), lambda q, d=drive, n=node: self._on_tune(q, d, n)))
            self._batchers[drive] = TelemetryBatcher(drive, self.config.batch_size,
                                                     self.config.sync.cycle)
            self._faces[drive] = face
            return face

    # ============================================================== SDO side
    def sdo_lock(self, node: int) -> threading.Lock:
        with self._lock:
            return self._sdo_locks.setdefault(node, threading.Lock())

    def drive_client(self, node: int) -> Any:
        """The master's DriveClient of ``node`` on this service's network, cached (each
        client parses the EDS); a new one when another client of the same node (e.g. a
        commissioning job's) replaced it in ``network.nodes`` (canopen detaches the old)."""
        from tuner.master.client import DriveClient

        assert self.loop is not None, "the service is entered"
        net = self.loop.network
        with self._lock:
            c = self._clients.get(node)
            if c is None or net.nodes.get(node) is not c.node:
                c = self._clients[node] = DriveClient(net, node)
            return c

    def _upload(self, node: int) -> Any:
        client = self.drive_client(node)

        class _Up:
            def upload(self, index: int, sub: int) -> bytes:
                return client.read_raw(index, sub)

        return _Up()

    def _discover(self, node: int) -> None:
        """After a drive appears (and after a job): its heartbeat period, TPDO layout and
        active set, by SDO; and the drive is told to watch this master's heartbeat
        (0x1016, :mod:`tuner.master.supervision`)."""
        from tuner.master.supervision import MasterWatch
        from tuner.service.params import read_active_set, read_tpdo_layout

        drive = self.monitor.drive_name(node)
        if self.jobs.running(drive):
            return
        try:
            with self.sdo_lock(node):
                up = self._upload(node)
                hb_ms = int.from_bytes(up.upload(0x1017, 0)[:2], "little")
                layout = read_tpdo_layout(up, node)
                active = read_active_set(up)
                watch = self._watches.setdefault(node, MasterWatch(None))
                watch.client = self.drive_client(node)     # a job may have replaced it
                watch.arm()
        except Exception as err:  # noqa: BLE001 - logged; the EDS defaults stay in use
            log.warning("%s: discovery by SDO failed: %s", drive, err)
            return
        assert self.loop is not None, "the service is entered"
        self.loop.call_soon(lambda: self._apply_discovery(node, hb_ms, layout, active))

    def _release_drives(self) -> None:
        """A clean stop: the drives stop watching this master (their 0x1016 entries put
        back, SDO through the running loop), then its heartbeat stops."""
        from tuner.master.supervision import MasterHeartbeat

        assert self.loop is not None
        for node, watch in list(self._watches.items()):
            lock = self.sdo_lock(node)
            if not lock.acquire(timeout=1.0):      # a job or a query holds the drive
                continue
            try:
                watch.client = self.drive_client(node)
                watch.release()
            except Exception:  # noqa: BLE001 - the drive may be gone
                pass
            finally:
                lock.release()
        self._watches.clear()
        MasterHeartbeat.of(self.loop.network).release()

    def _apply_discovery(self, node: int, hb_ms: int, layout: Any, active: Any
                         ) -> list[Output]:
        if hb_ms:
            self.monitor.heartbeat.set_period(node, hb_ms / 1000.0)
        self.monitor.set_layout(node, layout)
        return self.monitor.set_active_set(node, active.set_id, active.crc32, self.wall())

    # ============================================================ queryables
    def _on_params(self, query: Any, drive: str, node: int) -> None:
        self._workers.submit(self._answer_params, query, drive, node)

    def _answer_params(self, query: Any, drive: str, node: int) -> None:
        from tuner.service.params import read_params

        try:
            job = self.jobs.running(drive)
            if job is not None:
                raise Busy(drive, job)
            with self.sdo_lock(node):
                rec = read_params(self._upload(node), drive)
            assert self.loop is not None, "the service is entered"
            with self.loop._mon_lock:           # the state as the service sees it now,
                rec["state"] = self.monitor.state(node).to_dict()   # for late joiners
            query.reply(key(drive, Topic.PARAMS), json.dumps(rec).encode(),
                        encoding=_encoding("json"))
        except ServotwinError as err:
            query.reply_err(error_reply(str(err)), encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - a reply, never a dead service
            query.reply_err(error_reply(f"{type(err).__name__}: {err}"),
                            encoding=_encoding("json"))
        finally:
            query.drop()

    def _on_tune(self, query: Any, drive: str, node: int) -> None:
        """Validate in the Zenoh callback; run the job in a worker thread."""
        try:
            if not self.config.enable_remote_tuning:
                raise ConfigError("remote tuning is disabled on this service (it moves "
                                  "motors): start it with --enable-remote-tuning")
            payload = query.payload
            if payload is None:
                raise SchemaError("<payload>", "a tune query needs a TuneRequest JSON "
                                  "payload (schema servotwin.tune-request/1)")
            request = TuneRequest.decode(payload.to_bytes())
            job_param = None
            try:
                job_param = query.parameters.get("job")
            except Exception:  # noqa: BLE001 - no parameters
                job_param = None
            job_id = self.jobs.begin(drive, job_param or None)
        except SchemaError as err:
            query.reply_err(error_reply(str(err), err.field), encoding=_encoding("json"))
            query.drop()
            return
        except ServotwinError as err:
            query.reply_err(error_reply(str(err)), encoding=_encoding("json"))
            query.drop()
            return
        # one thread per job (at most one job per drive): queries keep the worker pool
        threading.Thread(target=self._run_job, args=(query, drive, node, request, job_id),
                         name=f"tuner-job-{drive}-{job_id}", daemon=True).start()

    def _progress(self, drive: str, job_id: str, state: str, step: str = "",
                  message: str = "", detail: Mapping[str, Any] | None = None) -> None:
        rec = JobProgress(drive, job_id, state, step, message, dict(detail or {}))
        self.session.put(job_key(drive, job_id), rec.to_json(),
                         encoding=_encoding("json"))

    def _run_job(self, query: Any, drive: str, node: int, request: TuneRequest,
                 job_id: str) -> None:
        try:
            self._progress(drive, job_id, "accepted", message="commissioning accepted",
                           detail={"request": request.to_dict()})
            backend = self._backend or self._default_backend()
            self._progress(drive, job_id, "running", "start")
            with self.sdo_lock(node):
                def progress(step: str, msg: str = "",
                             detail: Mapping[str, Any] | None = None) -> None:
                    self._progress(drive, job_id, "running", step, msg, detail)

                result = backend(node, request, progress)
            body = {"schema": RESULT_SCHEMA, "drive": drive, "job": job_id,
                    "request": request.to_dict(), "result": jsonable(result)}
            self._after_job(drive, node, job_id, body["result"])
            r = body["result"] if isinstance(body["result"], dict) else {}
            self._progress(drive, job_id, "done", "report", "commissioning finished",
                           {"verified": r.get("verified"), "status": r.get("status"),
                            "reason": r.get("reason")})
            query.reply(key(drive, Topic.TUNE), json.dumps(body).encode(),
                        encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - the job fails, the service keeps on
            msg = str(err) if isinstance(err, ServotwinError) else \
                f"{type(err).__name__}: {err}"
            log.warning("%s: job %s failed: %s", drive, job_id, msg)
            try:
                self._progress(drive, job_id, "failed", message=msg)
                self.publish_event(drive, "job", f"job {job_id} failed: {msg}",
                                   {"job": job_id})
                query.reply_err(error_reply(msg), encoding=_encoding("json"))
            except Exception:  # noqa: BLE001 - session closing
                pass
        finally:
            self.jobs.end(drive, job_id)
            self._workers.submit(self._discover, node)     # active set id/CRC -> state
            try:
                query.drop()
            except Exception:  # noqa: BLE001
                pass

    def _after_job(self, drive: str, node: int, job_id: str, result: Any) -> None:
        """Publish the events the job reports (commit, rollback, store)."""
        if isinstance(result, dict):
            for ev in result.get("events") or ():
                if isinstance(ev, dict) and ev.get("kind") in ("commit", "rollback",
                                                               "store"):
                    self.publish_event(drive, ev["kind"],
                                       f"job {job_id}: {ev.get('message', '')}",
                                       {"job": job_id, **dict(ev.get("detail") or {})})

    def _default_backend(self) -> TuneBackend:
        from tuner.service.backend import master_backend

        assert self.loop is not None
        return master_backend(self.loop, self.config.sync.mode == "lockstep")

