"""``TunerService``: the CANopen master of one bus and the Zenoh face of its drives.

One Zenoh session per process, opened in :meth:`TunerService.__enter__` and closed in
``__exit__``. Per drive seen on the bus (``<drive>`` = ``<bus>-<node>``), declared once:

* publishers ``telemetry`` (CBOR or JSON :class:`~protocol.schemas.TelemetryBatch`,
  fed through a bounded queue by its own thread, congestion control BLOCK), ``state``
  (JSON, on change), ``events`` (JSON);
* the liveliness token ``alive`` while its heartbeat is seen (undeclared on loss);
* queryables ``params`` (active set + declared model, read by SDO; the service epoch and
  its statistics), ``tune`` (a :class:`~protocol.schemas.TuneRequest` as JSON, off
  unless enabled) and ``jobs/*`` (the last record of a job).

Telemetry states its time: batches of consecutive cycles, a gap record for every cycle
not published (:mod:`tuner.service.telemetry`), the service epoch on every record.

Jobs: ``tune`` answers at once with the job's ``started`` record (or an error reply
naming the field or the running job); ``?job=<id>`` names the job, ``?wait=1`` defers
the reply to the final record. The job runs in its own thread and publishes its records
on ``jobs/<id>`` (progress, then exactly one final record: accepted, rejected, failed or
interrupted) and exactly one final ``job`` event. Every query gets exactly one reply.
The :class:`~tuner.service.journal.JobJournal` lets a restarted service report the jobs
it lost ``interrupted`` and apply the restart policy to their drives.

The bus side is :class:`~tuner.service.link.BusLoop` (one reader thread and the bus
clock, the one SYNC producer of the bus) feeding the pure
:class:`~tuner.service.decode.BusMonitor`. In lockstep every drive's TPDO4 carries its
cycle counter while the service runs (the clock tracks it from its discovery on), so
that each cycle of its telemetry is closed by the drive's own count; jobs lease their
cycles from the same clock, so that jobs on different drives run at once.
"""
from __future__ import annotations

import collections
import json
import logging
import secrets
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from protocol.bus import BusConfig
from protocol.errors import ConfigError, ServotwinError
from protocol.keys import Topic, job_key, key, split_key
from protocol.schemas import (
    IDENT_SCHEMA, JOB_OUTCOMES, DriveEvent, DriveState, JobRecord, SchemaError, ServiceEpoch,
    TelemetryBatch, TelemetryGap, TuneRequest, decode_telemetry_record, error_reply,
    jsonable,
)
from tuner.service.decode import (
    BusMonitor, DriveSample, HeartbeatConsumer, Liveliness, Output,
)
from tuner.service.jobs import Busy, JobBook, TuneBackend, fraction
from tuner.service.journal import JobJournal, JournalEntry, SetRef, restart_action
from tuner.service.link import BusLoop, SyncSettings
from tuner.service.telemetry import Record, Sequencer, TelemetryBatcher, dropped
from tuner.service.zconfig import ZenohSettings

log = logging.getLogger("tuner.service")
#: SDO reads of a drive's layout and set before the EDS defaults are assumed
DISCOVERY_ATTEMPTS = 5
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
    journal : str or None
        The job journal file (None: in memory only, a restart forgets the jobs).
    stop_grace : float
        On close, how long running jobs get to put their drive back [s].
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
    journal: str | None = None
    stop_grace: float = 20.0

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


def decode_telemetry(sample: Any) -> TelemetryBatch | TelemetryGap:
    """A telemetry :class:`zenoh.Sample` back to its record: a batch or a gap record
    (CBOR or JSON by its encoding)."""
    enc = str(sample.encoding)
    return decode_telemetry_record(sample.payload.to_bytes(),
                                   "cbor" if "cbor" in enc else "json")


class _RecordQueue:
    """The bounded telemetry queue between the bus loop and the publisher thread.

    When it is full the oldest *batch* in it becomes a gap record in its place (reason
    ``queue_full``): the order of the records and the statement of every cycle are kept,
    only samples are lost."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._q: collections.deque[Record | None] = collections.deque()
        self._cond = threading.Condition()
        self.dropped_batches = 0
        self.dropped_samples = 0

    def put(self, rec: Record | None) -> None:
        with self._cond:
            if rec is not None and len(self._q) >= self.size:
                for i, old in enumerate(self._q):
                    if isinstance(old, TelemetryBatch):
                        self._q[i] = dropped(old)
                        self.dropped_batches += 1
                        self.dropped_samples += old.count
                        break
            self._q.append(rec)
            self._cond.notify()

    def get(self) -> Record | None:
        with self._cond:
            while not self._q:
                self._cond.wait()
            return self._q.popleft()


@dataclass
class _DriveStats:
    produced: int = 0                # samples made from complete cycles
    published: int = 0               # samples put on Zenoh
    missed: dict[str, int] = field(default_factory=lambda: {"no_tpdo": 0, "queue_full": 0})
    batches: int = 0
    gap_records: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"produced": self.produced, "published": self.published,
                "missed": sum(self.missed.values()), "missed_by_reason": dict(self.missed),
                "batches": self.batches, "gap_records": self.gap_records}


@dataclass
class _Job:
    drive: str
    node: int
    job: str
    request: TuneRequest
    query: Any                       # the tune query when ?wait=1 (replied at the end)
    started: float
    thread: threading.Thread | None = None
    step: str = ""
    sim_s: float = 0.0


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
        self.epoch = ServiceEpoch(secrets.token_hex(8), wall())
        self._backend = backend
        self._own_session = session is None
        self.session = session
        self.monitor = BusMonitor(config.name, config.sync.cycle,
                                  HeartbeatConsumer(config.heartbeat_default,
                                                    config.heartbeat_factor),
                                  drive_clock=config.sync.mode == "lockstep")
        self._given_loop = loop
        self.loop: BusLoop | None = None
        self.jobs = JobBook(self.epoch.id[:6])
        self.journal = JobJournal(config.journal)
        self._faces: dict[str, _DriveFace] = {}
        self._batchers: dict[str, TelemetryBatcher] = {}
        self._batch_t0: dict[str, float] = {}      # wall time of a batch's first sample
        self._q = _RecordQueue(config.queue_size)
        self._seq = Sequencer()
        self.stats: dict[str, _DriveStats] = {}
        self._pub_thread: threading.Thread | None = None
        self._workers = ThreadPoolExecutor(max_workers=4, thread_name_prefix="tuner-query")
        self._lock = threading.RLock()
        self._sdo_locks: dict[int, threading.Lock] = {}
        self._clients: dict[int, Any] = {}
        self._watches: dict[int, Any] = {}         # node -> MasterWatch (0x1016 entry)
        self._running: dict[str, _Job] = {}
        self._records: dict[str, collections.OrderedDict[str, JobRecord]] = {}
        # drive -> the last identification and the last verify moves (``ident`` query)
        self._lines: dict[str, dict[str, Any]] = {}
        self._closed = False
        self._closing = threading.Event()

    # ------------------------------------------------------------ statistics
    @property
    def published_samples(self) -> int:
        return sum(s.published for s in self.stats.values())

    @property
    def published_batches(self) -> int:
        return sum(s.batches for s in self.stats.values())

    @property
    def dropped_batches(self) -> int:
        return self._q.dropped_batches

    def statistics(self) -> dict[str, Any]:
        """The service's own figures (``params`` reply, the exit summary)."""
        with self._lock:
            per = {d: st.to_dict() for d, st in self.stats.items()}
        total = {k: sum(v[k] for v in per.values())
                 for k in ("produced", "published", "missed", "batches", "gap_records")}
        loop = self.loop
        return {"sync_sent": loop.sync_sent if loop else 0,
                "late_cycles": loop.late_cycles if loop else 0,
                "clock": loop.clock.stats.to_dict() if loop else {},
                "incomplete_cycles": self.monitor.incomplete_cycles,
                "dropped_batches": self._q.dropped_batches, **{f"samples_{k}": v for k, v
                                                               in total.items()
                                                               if k in ("produced",
                                                                        "published",
                                                                        "missed")},
                "batches": total["batches"], "gap_records": total["gap_records"],
                "drives": per}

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
        self._report_interrupted()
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
        self._closing.set()
        self._stop_jobs()
        self._untrack_drives()
        if self.loop is not None:
            self._release_drives()
            self.loop.stop()
        with self._lock:
            for drive, b in self._batchers.items():
                batch = b.flush()
                if batch is not None:
                    self._q.put(batch)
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

    def _untrack_drives(self) -> None:
        """Each live drive's TPDO4 back as the service found it (its counter was mapped
        there for the telemetry); drives whose heartbeat is lost are left alone."""
        loop = self.loop
        if loop is None or loop.error is not None or self.config.sync.mode != "lockstep":
            return
        with loop.locked():
            live = [n for n, d in self.monitor.drives.items() if not d.lost]
        for node in live:
            if loop.clock.tracked(node):
                try:
                    with self.sdo_lock(node):
                        loop.clock.untrack(self.drive_client(node), keep=True)
                except Exception as err:  # noqa: BLE001 - best effort at shutdown
                    log.warning("node %d: TPDO4 not restored: %s", node, err)

    def run_forever(self, stop: threading.Event) -> None:
        """Block until ``stop`` is set or the bus loop fails (then raise its error)."""
        while not stop.wait(0.2):
            if self.loop is not None and self.loop.error is not None:
                raise self.loop.error

    # ================================================================ sink
    def _stats(self, drive: str) -> _DriveStats:
        st = self.stats.get(drive)
        if st is None:
            st = self.stats[drive] = _DriveStats()
        return st

    def _sink(self, outputs: Sequence[Output]) -> None:
        """Monitor outputs (bus loop thread) -> Zenoh."""
        for o in outputs:
            if isinstance(o, DriveSample):
                b = self._batchers.get(o.drive)
                if b is None:
                    self._face(o.drive, o.node)
                    b = self._batchers[o.drive]
                if b.pending == 0:
                    self._batch_t0[o.drive] = self.wall()
                with self._lock:
                    self._stats(o.drive).produced += 1
                for rec in b.add(o.sample):
                    self._q.put(rec)
                if b.pending == 0:
                    self._batch_t0.pop(o.drive, None)
            elif isinstance(o, DriveState):
                self._publish_state(o)
            elif isinstance(o, DriveEvent):
                self._publish_event(o)
                if o.kind == "bootup" and not self._closing.is_set():
                    # a rebooted drive: its TPDO4 is its stored one again (the clock
                    # maps it anew); heartbeat, layout, active set are read again
                    if self.loop is not None:
                        self.loop.clock.forget(self._node_of(o.drive))
                    self._workers.submit(self._discover, self._node_of(o.drive))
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
                    self._q.put(batch)

    def _publish_loop(self) -> None:
        enc = self.config.encoding
        while True:
            rec = self._q.get()
            if rec is None:
                return
            face = self._faces.get(rec.drive)
            if face is None:
                continue
            rec = self._seq.stamp(rec)
            payload = rec.to_cbor() if enc == "cbor" else \
                json.dumps(rec.to_dict(), separators=(",", ":")).encode()
            try:
                face.telemetry.put(payload)
            except Exception as err:  # noqa: BLE001 - session closing
                log.warning("telemetry put failed: %s", err)
                continue
            with self._lock:
                st = self._stats(rec.drive)
                if isinstance(rec, TelemetryGap):
                    st.gap_records += 1
                    st.missed[rec.reason] = st.missed.get(rec.reason, 0) + rec.count
                else:
                    st.batches += 1
                    st.published += rec.count

    def _publish_state(self, s: DriveState) -> None:
        face = self._face(s.drive, self._node_of(s.drive))
        payload = json.dumps(s.to_dict(), separators=(",", ":")).encode()
        face.last_state = payload
        face.state.put(payload)

    def _publish_event(self, e: DriveEvent) -> None:
        face = self._face(e.drive, self._node_of(e.drive))
        face.events.put(json.dumps(jsonable(e.to_dict()), separators=(",", ":"),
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
                if not self._closing.is_set():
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
            face.queryables.append(s.declare_queryable(
                key(drive, Topic.IDENT), lambda q, d=drive: self._on_ident(q, d)))
            face.queryables.append(s.declare_queryable(
                f"servo/@v1/{drive}/{Topic.JOBS.value}/*",
                lambda q, d=drive: self._on_job_query(q, d)))
            self._batchers[drive] = TelemetryBatcher(drive, self.config.batch_size,
                                                     self.config.sync.cycle, self.epoch.id)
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

    def _verified(self, drive: str, set_id: int, crc: int) -> bool | None:
        """Whether the active set is one a job of this service verified (journal)."""
        ref = self.journal.verified(drive)
        if ref is not None and (ref.set_id, ref.crc32) == (set_id, crc):
            return True
        if self.journal.get_unverified(drive) == (set_id, crc):
            return False
        return None

    def _discover(self, node: int, attempt: int = 1) -> None:
        """After a drive appears or boots (and after a job): its heartbeat period, TPDO
        layout and active set, by SDO; the restart policy of an interrupted job; and the
        drive is told to watch this master's heartbeat (0x1016,
        :mod:`tuner.master.supervision`). A failed read is tried again, up to
        :data:`DISCOVERY_ATTEMPTS` times, before the EDS defaults are assumed: a drive
        whose TPDOs are mapped otherwise gives no samples under the defaults."""
        from tuner.master.supervision import MasterWatch
        from tuner.service.params import read_active_set, read_tpdo_layout

        drive = self.monitor.drive_name(node)
        if self.jobs.running(drive) or self._closing.is_set():
            return
        assert self.loop is not None, "the service is entered"
        try:
            with self.sdo_lock(node):
                if self.config.sync.mode == "lockstep":
                    # the drive's own counter closes each cycle of its telemetry
                    self.loop.clock.track(self.drive_client(node), keep=True)
                up = self._upload(node)
                hb_ms = int.from_bytes(up.upload(0x1017, 0)[:2], "little")
                layout = read_tpdo_layout(up, node)
                active = read_active_set(up)
                watch = self._watches.setdefault(node, MasterWatch(None))
                watch.client = self.drive_client(node)     # a job may have replaced it
                watch.arm()
                for entry in self.journal.pending(drive):
                    active = self._apply_restart_policy(node, entry, active)
        except Exception as err:  # noqa: BLE001 - logged; tried again, then the defaults
            if attempt < DISCOVERY_ATTEMPTS and not self._closing.is_set():
                log.warning("%s: discovery by SDO failed (attempt %d of %d, trying again): "
                            "%s", drive, attempt, DISCOVERY_ATTEMPTS, err)
                self._workers.submit(self._discover, node, attempt + 1)
                return
            log.warning("%s: discovery by SDO failed %d times, the EDS default TPDO "
                        "layout is assumed: %s", drive, attempt, err)
            self.loop.call_soon(lambda: self.monitor.discovered(node))   # free run on
            return
        verified = self._verified(drive, active.set_id, active.crc32)
        self.loop.call_soon(lambda: self._apply_discovery(node, hb_ms, layout, active,
                                                          verified))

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

    def _apply_discovery(self, node: int, hb_ms: int, layout: Any, active: Any,
                         verified: bool | None) -> list[Output]:
        if hb_ms:
            self.monitor.heartbeat.set_period(node, hb_ms / 1000.0)
        self.monitor.set_layout(node, layout)
        self.monitor.discovered(node)
        return self.monitor.set_active_set(node, active.set_id, active.crc32, self.wall(),
                                           verified)

    def _apply_restart_policy(self, node: int, entry: JournalEntry, active: Any) -> Any:
        """An interrupted job's drive seen again: roll back, disable or keep (docs/service.md,
        "Jobs"); returns the active set after it."""
        from tuner.service.params import read_active_set

        drive = entry.drive
        act = restart_action(entry, active.crc32, active.set_id)
        client = self.drive_client(node)
        if act.kind == "rollback":
            assert act.previous is not None
            p = client.apply_set(act.previous.set_id, act.previous.values)
            self.publish_event(drive, "rollback", act.message,
                               {"job": entry.job, "active": {"set_id": p.set_id,
                                                             "crc32": f"0x{p.crc32:08X}"}})
        elif act.kind == "disable":
            client.disable()
            self.journal.mark_unverified(drive, active.set_id, active.crc32)
            self.publish_event(drive, "unverified", act.message,
                               {"job": entry.job, "set_id": active.set_id,
                                "crc32": f"0x{active.crc32:08X}"})
        self.journal.policy_applied(drive, entry.job, act.message)
        log.warning("%s: %s", drive, act.message)
        return read_active_set(self._upload(node)) if act.kind == "rollback" else active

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
            rec["service"] = {"epoch": self.epoch.to_dict(), "bus": self.config.name,
                              "sync": self.config.sync.mode, "cycle": self.config.sync.cycle,
                              "statistics": self.statistics()}
            query.reply(key(drive, Topic.PARAMS), json.dumps(jsonable(rec)).encode(),
                        encoding=_encoding("json"))
        except ServotwinError as err:
            query.reply_err(error_reply(str(err)), encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - a reply, never a dead service
            query.reply_err(error_reply(f"{type(err).__name__}: {err}"),
                            encoding=_encoding("json"))
        finally:
            query.drop()

    def _on_job_query(self, query: Any, drive: str) -> None:
        """``get jobs/<id>``: the last record of the job (this epoch's, else the
        journal's final record of an earlier one)."""
        try:
            _, _, job = split_key(str(query.key_expr))
            rec = self._record(drive, job or "")
            if rec is None:
                raise ConfigError(f"no job {job!r} on {drive} (this service run or its "
                                  "journal)")
            query.reply(job_key(drive, rec.job), rec.to_json(), encoding=_encoding("json"))
        except ServotwinError as err:
            query.reply_err(error_reply(str(err)), encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - every query is answered
            query.reply_err(error_reply(f"{type(err).__name__}: {err}"),
                            encoding=_encoding("json"))
        finally:
            query.drop()

    def _on_ident(self, query: Any, drive: str) -> None:
        """``get ident``: the last identification and the last verification moves of the
        drive in this service run (``servotwin.ident/1``; ``null`` parts when no job of
        this run identified or moved). Read only: it touches no drive."""
        try:
            with self._lock:
                rec = dict(self._lines.get(drive) or {})
            body = {"schema": IDENT_SCHEMA, "drive": drive,
                    "identification": rec.get("identification"), "moves": rec.get("moves")}
            query.reply(key(drive, Topic.IDENT), json.dumps(jsonable(body)).encode(),
                        encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - every query is answered
            query.reply_err(error_reply(f"{type(err).__name__}: {err}"),
                            encoding=_encoding("json"))
        finally:
            query.drop()

    def _keep_lines(self, job: _Job, result: dict[str, Any]) -> None:
        """Take a finished job's ``lines`` out of its result (the job record stays
        small) and keep them for the ``ident`` query."""
        lines = result.pop("lines", None)
        if not isinstance(lines, dict):
            return
        head = {"job": job.job, "time": self.wall(), "status": result.get("status")}
        with self._lock:
            rec = self._lines.setdefault(job.drive, {})
            ident = lines.get("identification")
            if ident:
                rec["identification"] = {
                    **head, **ident, "fit": result.get("identification"),
                    "model": result.get("model"), "quality": result.get("quality")}
            if lines.get("after") or lines.get("before"):
                rec["moves"] = {**head, "before": lines.get("before"),
                                "after": lines.get("after"),
                                "predicted_after": result.get("predicted_after"),
                                "checks": result.get("checks")}

    def _record(self, drive: str, job: str) -> JobRecord | None:
        with self._lock:
            recs = self._records.get(drive)
            rec = recs.get(job) if recs is not None else None
        if rec is not None:
            return rec
        e = self.journal.get(drive, job)
        if e is None:
            return None
        state = e.outcome if e.outcome in JOB_OUTCOMES else "interrupted"
        return JobRecord(drive, job, e.epoch, state, time=e.ended or e.started,
                         step=e.step, reason=e.reason or "the service stopped while it ran",
                         request=dict(e.request))

    def _on_tune(self, query: Any, drive: str, node: int) -> None:
        """Validate in the Zenoh callback; run the job in its own thread. Exactly one
        reply per query, whatever the payload."""
        try:
            self._admit(query, drive, node)
        except SchemaError as err:
            self._reply_err(query, str(err), err.field)
        except ServotwinError as err:
            self._reply_err(query, str(err))
        except BaseException as err:  # noqa: BLE001 - RecursionError, MemoryError, ...
            self._reply_err(query, f"request not accepted: {type(err).__name__}: {err}")

    def _reply_err(self, query: Any, message: str, field_name: str | None = None) -> None:
        try:
            query.reply_err(error_reply(message[:2000], field_name),
                            encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - the querier may be gone
            log.warning("error reply failed: %s", err)
        finally:
            try:
                query.drop()
            except Exception:  # noqa: BLE001
                pass

    def _admit(self, query: Any, drive: str, node: int) -> None:
        if not self.config.enable_remote_tuning:
            raise ConfigError("remote tuning is disabled on this service (it moves "
                              "motors): start it with --enable-remote-tuning")
        if self._closing.is_set():
            raise ConfigError("the service is stopping: no new jobs")
        payload = query.payload
        request = TuneRequest.decode(None if payload is None else payload.to_bytes())
        try:
            params = query.parameters
            job_param = params.get("job")
            wait = params.get("wait") in ("1", "true", "yes")
        except Exception:  # noqa: BLE001 - no parameters
            job_param, wait = None, False
        if job_param is not None:
            job_key(drive, job_param)                   # a bad id: ConfigError
            if self._record(drive, job_param) is not None:
                raise ConfigError(f"job id (={job_param!r}) was already used on {drive}: "
                                  "name a new one")
        job_id = self.jobs.begin(drive, job_param or None)
        job = _Job(drive, node, job_id, request, query if wait else None, self.wall())
        started = self._job_record(job, "started", message="commissioning started",
                                   request=request.to_dict())
        with self._lock:
            self._running[drive] = job
        self._publish_job(started)
        job.thread = threading.Thread(target=self._run_job, args=(job,),
                                      name=f"tuner-job-{drive}-{job_id}", daemon=True)
        job.thread.start()
        if not wait:
            query.reply(key(drive, Topic.TUNE), started.to_json(), encoding=_encoding("json"))
            query.drop()

    # ================================================================= jobs
    def _job_record(self, job: _Job, state: str, **kw: Any) -> JobRecord:
        return JobRecord(job.drive, job.job, self.epoch.id, state, time=self.wall(),
                         wall_s=max(0.0, self.wall() - job.started), sim_s=job.sim_s, **kw)

    def _publish_job(self, rec: JobRecord) -> None:
        with self._lock:
            recs = self._records.setdefault(rec.drive, collections.OrderedDict())
            recs[rec.job] = rec
            recs.move_to_end(rec.job)
            while len(recs) > 64:
                recs.popitem(last=False)
        try:
            self.session.put(job_key(rec.drive, rec.job), rec.to_json(),
                             encoding=_encoding("json"))
        except Exception as err:  # noqa: BLE001 - session closing
            log.warning("job record put failed: %s", err)

    def _progress(self, job: _Job, step: str, message: str = "",
                  detail: Mapping[str, Any] | None = None) -> None:
        d = dict(detail or {})
        if "sim_s" in d:
            job.sim_s = float(d["sim_s"])
        done = message.startswith("done")
        frac = d.get("fraction", fraction(step, done))
        if message == "start" or step != job.step:
            self.journal.step(job.drive, job.job, step)
        job.step = step
        self._publish_job(self._job_record(job, "running", step=step, message=message,
                                           fraction=frac))

    def _previous_set(self, node: int) -> SetRef | None:
        from tuner.service.params import read_active_set

        try:
            a = read_active_set(self._upload(node))
        except Exception as err:  # noqa: BLE001 - the job reads it again and says why
            log.warning("node %d: active set not read before the job: %s", node, err)
            return None
        return SetRef(a.set_id, a.crc32, tuple(a.values))

    def _run_job(self, job: _Job) -> None:
        drive, node = job.drive, job.node
        outcome, reason, result = "failed", "", None
        verified_set: SetRef | None = None
        try:
            backend = self._backend or self._default_backend()
            with self.sdo_lock(node):
                prev = self._previous_set(node)
                self.journal.begin(JournalEntry(drive, job.job, self.epoch.id, job.started,
                                                job.request.to_dict(), prev))
                def progress(step: str, msg: str = "",
                             detail: Mapping[str, Any] | None = None) -> None:
                    self._progress(job, step, msg, detail)

                result = jsonable(backend(node, job.request, progress))
            r = result if isinstance(result, dict) else {}
            self._keep_lines(job, r)
            status = r.get("status")
            outcome = status if isinstance(status, str) and status in JOB_OUTCOMES \
                else "failed"
            reason = str(r.get("reason", ""))
            if self._closing.is_set() and outcome == "failed":
                outcome = "interrupted"
            self._after_job(job, r)
            if outcome == "accepted" and isinstance(r.get("active"), dict):
                a = r["active"]
                verified_set = SetRef(int(a["set_id"]), int(str(a["crc32"]), 16))
        except Exception as err:  # noqa: BLE001 - the job fails, the service keeps on
            reason = str(err) if isinstance(err, ServotwinError) else \
                f"{type(err).__name__}: {err}"
            outcome = "interrupted" if self._closing.is_set() else "failed"
            log.warning("%s: job %s failed: %s", drive, job.job, reason)
        finally:
            self._finish_job(job, outcome, reason, result, verified_set)

    def _finish_job(self, job: _Job, outcome: str, reason: str, result: Any,
                    verified_set: SetRef | None) -> None:
        """Exactly one final record, one final event, the journal; the reply of a
        ``?wait=1`` query; the drive freed."""
        drive = job.drive
        final = self._job_record(job, outcome, step=job.step, reason=reason,
                                 message=f"job {outcome}",
                                 fraction=1.0, request=job.request.to_dict(),
                                 result=result if isinstance(result, dict) else None)
        try:
            self.journal.end(drive, job.job, outcome, reason, self.wall(), verified_set)
        except Exception as err:  # noqa: BLE001 - the job's end is still published
            log.warning("%s: journal not written: %s", drive, err)
        self._publish_job(final)
        try:
            self.publish_event(drive, "job", f"job {job.job} {outcome}: {reason}",
                               {"job": job.job, "outcome": outcome, "reason": reason,
                                "final": True})
        except Exception:  # noqa: BLE001 - session closing
            pass
        if job.query is not None:
            try:
                job.query.reply(key(drive, Topic.TUNE), final.to_json(),
                                encoding=_encoding("json"))
            except Exception:  # noqa: BLE001 - the querier may be gone
                pass
            finally:
                try:
                    job.query.drop()
                except Exception:  # noqa: BLE001
                    pass
        with self._lock:
            self._running.pop(drive, None)
        self.jobs.end(drive, job.job)
        if not self._closing.is_set():
            self._workers.submit(self._discover, job.node)   # active set id/CRC -> state

    def _after_job(self, job: _Job, result: Mapping[str, Any]) -> None:
        """Publish the events the job reports (commit, rollback, store, unverified)."""
        for ev in result.get("events") or ():
            if isinstance(ev, dict) and ev.get("kind") in ("commit", "rollback", "store",
                                                           "unverified"):
                self.publish_event(job.drive, ev["kind"],
                                   f"job {job.job}: {ev.get('message', '')}",
                                   {"job": job.job, **dict(ev.get("detail") or {})})
                if ev["kind"] == "unverified":
                    a = result.get("active") or {}
                    try:
                        self.journal.mark_unverified(job.drive, int(a["set_id"]),
                                                     int(str(a["crc32"]), 16))
                    except (KeyError, TypeError, ValueError):
                        pass

    def _report_interrupted(self) -> None:
        """At start: the jobs the journal shows running were lost with the last run."""
        for e in self.journal.interrupted():
            reason = (f"the service stopped while the job ran (step {e.step or 'start'}); "
                      "the restart policy is applied when the drive is seen")
            self.journal.end(e.drive, e.job, "interrupted", reason, self.wall(),
                             policy_pending=True)
            rec = JobRecord(e.drive, e.job, e.epoch, "interrupted", time=self.wall(),
                            step=e.step, reason=reason, request=dict(e.request))
            with self._lock:
                self._records.setdefault(e.drive, collections.OrderedDict())[e.job] = rec
            try:
                self.session.put(job_key(e.drive, e.job), rec.to_json(),
                                 encoding=_encoding("json"))
                self._face(e.drive, self._node_of(e.drive))
                self.publish_event(e.drive, "job", f"job {e.job} interrupted: {reason}",
                                   {"job": e.job, "outcome": "interrupted",
                                    "reason": reason, "final": True})
            except Exception as err:  # noqa: BLE001 - logged
                log.warning("%s: interrupted job %s not published: %s", e.drive, e.job, err)

    def _stop_jobs(self) -> None:
        """Close: running jobs are asked to stop (their advance raises) and get
        ``stop_grace`` seconds to put their drive back; what still runs then stays
        open in the journal for the next start."""
        with self._lock:
            running = list(self._running.values())
        if not running:
            return
        if self.loop is not None:
            self.loop.clock.abort("the service is stopping")
        deadline = time.monotonic() + self.config.stop_grace
        for job in running:
            if job.thread is not None:
                job.thread.join(max(0.0, deadline - time.monotonic()))

    def _default_backend(self) -> TuneBackend:
        from tuner.service.backend import master_backend

        assert self.loop is not None
        return master_backend(self.loop)
