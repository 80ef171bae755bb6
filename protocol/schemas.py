"""Payload schemas of the Zenoh face: records, encoders and validating decoders.

Every payload is a JSON object with an explicit ``schema`` string ``servotwin.<kind>/<v>``;
a change a consumer could misread bumps ``<v>``. A CRC-32 (the identity of a controller
set, 0x2103:2) is written the same way in every payload: a string ``"0x"`` + 8 upper-case
hex digits (:func:`protocol.paramset.crc_text`), e.g. ``active_set_crc`` of a state,
``crc32`` of a params document, of a tune result's ``committed`` / ``active`` /
``previous`` set, of the ``params`` reply. High-rate telemetry can also travel as CBOR
(same structure). Decoders check every field and raise :class:`SchemaError` naming the
field by its full path (``verify.max_overshoot_pct``), so that a service can answer a
malformed request with an error reply that says what to fix.

Requests are bounded before they are parsed (:func:`load_request`): at most
:data:`MAX_REQUEST_BYTES` bytes and :data:`MAX_DEPTH` levels of nesting; an inline plant
model at most order :data:`MAX_MODEL_ORDER` and :data:`MAX_MODEL_NUMBERS` numbers.

Records of the per-drive keys (``servo/@v1/<drive>/...``):

=================  =============================  ============================================
key                schema                         record
=================  =============================  ============================================
``telemetry``      ``servotwin.telemetry/2``      :class:`TelemetryBatch` (CBOR or JSON)
``telemetry``      ``servotwin.telemetry-gap/1``  :class:`TelemetryGap`: cycles not published
``state``          ``servotwin.state/2``          :class:`DriveState`
``events``         ``servotwin.event/1``          :class:`DriveEvent`
``tune`` (query)   ``servotwin.tune-request/1``   :class:`TuneRequest`; the reply is a
                                                  :class:`JobRecord` (or an error)
``jobs/<id>``      ``servotwin.job/2``            :class:`JobRecord`: progress, final record
(error replies)    ``servotwin.error/1``          :func:`error_reply`
=================  =============================  ============================================
"""
from __future__ import annotations

import itertools
import json
import math
import re
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Any, Mapping, Union

import cbor2
import numpy as np

from protocol.errors import ConfigError

TELEMETRY = "servotwin.telemetry/2"
TELEMETRY_GAP = "servotwin.telemetry-gap/1"
STATE = "servotwin.state/2"
EVENT = "servotwin.event/1"
TUNE_REQUEST = "servotwin.tune-request/1"
JOB = "servotwin.job/2"
ERROR = "servotwin.error/1"
#: the ``ident`` query's reply: the last identification (FRF lines, coherence, the fitted
#: model's response, its sampled poles and zeros) and the last verification moves
IDENT_SCHEMA = "servotwin.ident/1"

#: request bounds, checked before a request is parsed
MAX_REQUEST_BYTES = 65536
MAX_DEPTH = 8
MAX_MODEL_ORDER = 20
MAX_MODEL_NUMBERS = 1024

TELEMETRY_FIELDS = ("position", "following_error", "torque", "statusword")
METHODS = ("lpp-pzc", "pid-pzc", "pfc-sac")
MODEL_SOURCES = ("declared", "identify")
EVENT_KINDS = ("emcy", "bootup", "heartbeat_lost", "heartbeat_back", "commit", "rollback",
               "store", "nmt", "fault", "job", "unverified", "interrupted")
#: why cycles are missing from the telemetry (:class:`TelemetryGap`)
GAP_REASONS = ("no_tpdo", "queue_full")
#: where a batch's cycle numbers come from
TIME_BASES = ("drive", "sync")
#: a job's outcomes (its one final record and event) and its states before that
JOB_OUTCOMES = ("accepted", "rejected", "failed", "interrupted")
JOB_STATES = ("started", "running") + JOB_OUTCOMES


class SchemaError(ConfigError):
    """A payload does not match its schema; ``field`` names the offending field."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


def _obj(d: Any, schema: str) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise SchemaError("<payload>", f"must be a JSON object, got {type(d).__name__}")
    got = d.get("schema")
    if got != schema:
        raise SchemaError("schema", f"(={got!r}) must be {schema!r}")
    return d


def range_text(lo: float | None, hi: float | None) -> str:
    """``in [lo, hi]``, ``>= lo`` or ``<= hi`` (never a bound that is not there)."""
    if lo is not None and hi is not None:
        return f"in [{lo:g}, {hi:g}]"
    if lo is not None:
        return f">= {lo:g}"
    if hi is not None:
        return f"<= {hi:g}"
    return "a number"


def _num(d: Mapping[str, Any], name: str, *, lo: float | None = None, hi: float | None = None,
         required: bool = True, default: float | None = None, integer: bool = False,
         path: str = "") -> Any:
    where = path + name
    if name not in d or d[name] is None:
        if required:
            raise SchemaError(where, "is required")
        return default
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SchemaError(where, f"(={_short(v)}) must be a number")
    if integer and not float(v).is_integer():
        raise SchemaError(where, f"(={v!r}) must be an integer")
    if not math.isfinite(v):
        raise SchemaError(where, f"(={v!r}) must be finite")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise SchemaError(where, f"(={v!r}) must be {range_text(lo, hi)}")
    return int(v) if integer else float(v)


def _short(v: Any, n: int = 40) -> str:
    """``repr`` cut to ``n`` characters (an error message never echoes a huge value)."""
    r = repr(v)
    return r if len(r) <= n else r[:n - 3] + "..."


def _str(d: Mapping[str, Any], name: str, choices: tuple[str, ...] | None = None,
         required: bool = True, default: str | None = None, path: str = "",
         max_len: int = 256) -> Any:
    where = path + name
    if name not in d or d[name] is None:
        if required:
            raise SchemaError(where, "is required")
        return default
    v = d[name]
    if not isinstance(v, str):
        raise SchemaError(where, f"(={_short(v)}) must be a string")
    if choices is not None and v not in choices:
        raise SchemaError(where, f"(={_short(v)}) must be one of {list(choices)}")
    if len(v) > max_len:
        raise SchemaError(where, f"has {len(v)} characters, at most {max_len}")
    return v


def _crc(d: Mapping[str, Any], name: str, required: bool = True) -> str | None:
    from protocol.paramset import crc_text, parse_crc

    if not required and d.get(name) is None:
        return None
    try:
        return crc_text(parse_crc(d.get(name), name))
    except ConfigError as err:
        raise SchemaError(name, str(err).split(") ", 1)[-1]) from err


def _no_extra(d: Mapping[str, Any], allowed: set[str], path: str = "") -> None:
    extra = sorted(str(k) for k in set(d) - allowed - {"schema"})
    if extra:
        name = extra[0] if extra[0].isidentifier() and len(extra[0]) <= 40 \
            else _short(extra[0])
        raise SchemaError(path + name,
                          f"is not a field of this {'object' if path else 'payload'}; "
                          f"allowed: {sorted(allowed)}")


def to_json(record: Any) -> bytes:
    return json.dumps(record.to_dict(), separators=(",", ":")).encode()


def _loads(payload: bytes | str) -> Any:
    try:
        return json.loads(payload)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SchemaError("<payload>", f"is not valid JSON: {err}") from err


_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"')


def nesting_depth(payload: bytes) -> int:
    """Deepest nesting of ``[`` / ``{`` in a JSON text, string contents ignored (pure, no
    recursion: a ``[[[...]]]`` bomb is measured, not parsed)."""
    bare = _STRINGS.sub(b"", payload)
    steps = [1 if c in b"[{" else -1 for c in bare if c in b"[]{}"]
    return max(itertools.accumulate(steps), default=0)


def load_request(payload: bytes | str | None, what: str = "request") -> Any:
    """The JSON value of a request payload, within the bounds.

    Raises
    ------
    SchemaError
        (field ``<payload>``) when the payload is missing, larger than
        :data:`MAX_REQUEST_BYTES`, nested deeper than :data:`MAX_DEPTH` or not JSON.
    """
    if payload is None:
        raise SchemaError("<payload>", f"a {what} needs a JSON payload")
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > MAX_REQUEST_BYTES:
        raise SchemaError("<payload>", f"has {len(raw)} bytes, at most {MAX_REQUEST_BYTES} "
                                       f"(the limit of a {what})")
    depth = nesting_depth(raw)
    if depth > MAX_DEPTH:
        raise SchemaError("<payload>", f"is nested {depth} levels deep, at most {MAX_DEPTH} "
                                       f"(the limit of a {what})")
    return _loads(raw)


# --------------------------------------------------------------------- telemetry
@dataclass(frozen=True)
class TelemetryBatch:
    """``count`` TPDO samples of one drive, one per communication cycle, consecutive.

    The batch states its own time: ``cycle`` is the communication cycle of its first
    sample and the samples are cycles ``cycle .. cycle + count - 1`` with no hole (a
    missing cycle ends the batch; the service publishes a :class:`TelemetryGap` for it).
    So a consumer checks, per drive and ``epoch``, that each record starts where the last
    one ended.

    drive : ``<bus>-<node>``
    epoch : the service run that published it (:class:`ServiceEpoch` id); sequence
        numbers and cycles are only compared within one epoch
    seq : record sequence number on the drive's ``telemetry`` key (batches and gap
        records share it; a jump means records lost in transit)
    cycle : the first sample's cycle on ``time_base``: ``drive`` = the drive's own cycle
        counter 0x2400:1 (reported in a synchronous TPDO: the lockstep handshake),
        ``sync`` = the number of the SYNC it answered, counted by the service from 1
    count : number of samples
    boot : boot-ups of the drive seen in this epoch (a drive counter restarts at 0)
    t0 : drive time of the first sample [s] = ``cycle * dt``; dt : cycle [s]
    position, following_error : [increments]; torque : torque demand 0x6074 [per mille of
    the motor rated torque 0x6076] (NaN when the drive maps no torque object);
    statusword : 0x6041
    """

    drive: str
    epoch: str
    seq: int
    cycle: int
    count: int
    t0: float
    dt: float
    position: tuple[float, ...]
    following_error: tuple[float, ...]
    torque: tuple[float, ...]
    statusword: tuple[int, ...]
    time_base: str = "drive"
    boot: int = 0

    def __post_init__(self) -> None:
        n = len(self.position)
        for f in TELEMETRY_FIELDS:
            if len(getattr(self, f)) != n:
                raise SchemaError(f, f"has {len(getattr(self, f))} samples, position has {n}")
        if self.count != n:
            raise SchemaError("count", f"(={self.count!r}) must equal the {n} samples")
        if self.time_base not in TIME_BASES:
            raise SchemaError("time_base", f"(={self.time_base!r}) must be one of "
                                           f"{list(TIME_BASES)}")

    def __len__(self) -> int:
        return len(self.position)

    @property
    def end(self) -> int:
        """The cycle after the last sample."""
        return self.cycle + self.count

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["schema"] = TELEMETRY
        for f in TELEMETRY_FIELDS:
            d[f] = list(d[f])
        return d

    def to_cbor(self) -> bytes:
        return cbor2.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: Any) -> "TelemetryBatch":
        d = _obj(d, TELEMETRY)
        _no_extra(d, {"drive", "epoch", "seq", "cycle", "count", "t0", "dt", "time_base",
                      "boot", *TELEMETRY_FIELDS})
        lists: dict[str, Any] = {}
        for f in TELEMETRY_FIELDS:
            v = d.get(f)
            if not isinstance(v, list):
                raise SchemaError(f, "must be a list of numbers")
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                raise SchemaError(f, "must contain numbers only")
            lists[f] = tuple(int(x) for x in v) if f == "statusword" else tuple(float(x) for x in v)
        return cls(drive=_str(d, "drive"), epoch=_str(d, "epoch"),
                   seq=_num(d, "seq", lo=0, integer=True),
                   cycle=_num(d, "cycle", lo=0, integer=True),
                   count=_num(d, "count", lo=0, integer=True),
                   t0=_num(d, "t0", lo=0), dt=_num(d, "dt", lo=0),
                   time_base=_str(d, "time_base", TIME_BASES),
                   boot=_num(d, "boot", lo=0, integer=True), **lists)

    @classmethod
    def decode(cls, payload: bytes, encoding: str = "json") -> "TelemetryBatch":
        rec = decode_telemetry_record(payload, encoding)
        if not isinstance(rec, cls):
            raise SchemaError("schema", f"(={TELEMETRY_GAP!r}) must be {TELEMETRY!r}")
        return rec


@dataclass(frozen=True)
class TelemetryGap:
    """Cycles ``first_cycle .. first_cycle + count - 1`` of a drive that the service did
    not publish, and why (:data:`GAP_REASONS`): ``no_tpdo`` = the drive's TPDOs of those
    cycles did not reach the service; ``queue_full`` = the service had them but its
    telemetry queue overflowed. Same ``epoch``, ``seq``, ``time_base`` and ``boot`` as the
    batches it sits between."""

    drive: str
    epoch: str
    seq: int
    first_cycle: int
    count: int
    reason: str
    dt: float
    time_base: str = "drive"
    boot: int = 0

    def __post_init__(self) -> None:
        if self.reason not in GAP_REASONS:
            raise SchemaError("reason", f"(={self.reason!r}) must be one of {list(GAP_REASONS)}")
        if self.count < 1:
            raise SchemaError("count", f"(={self.count!r}) must be >= 1")

    @property
    def cycle(self) -> int:
        return self.first_cycle

    @property
    def end(self) -> int:
        return self.first_cycle + self.count

    def to_dict(self) -> dict[str, Any]:
        return {"schema": TELEMETRY_GAP, **asdict(self)}

    def to_cbor(self) -> bytes:
        return cbor2.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: Any) -> "TelemetryGap":
        d = _obj(d, TELEMETRY_GAP)
        _no_extra(d, {"drive", "epoch", "seq", "first_cycle", "count", "reason", "dt",
                      "time_base", "boot"})
        return cls(drive=_str(d, "drive"), epoch=_str(d, "epoch"),
                   seq=_num(d, "seq", lo=0, integer=True),
                   first_cycle=_num(d, "first_cycle", lo=0, integer=True),
                   count=_num(d, "count", lo=1, integer=True),
                   reason=_str(d, "reason", GAP_REASONS), dt=_num(d, "dt", lo=0),
                   time_base=_str(d, "time_base", TIME_BASES),
                   boot=_num(d, "boot", lo=0, integer=True))


TelemetryRecord = Union[TelemetryBatch, TelemetryGap]


def decode_telemetry_record(payload: bytes, encoding: str = "json") -> TelemetryRecord:
    """A ``telemetry`` payload (CBOR or JSON) to a batch or a gap record."""
    if encoding == "cbor":
        try:
            d = cbor2.loads(payload)
        except Exception as err:  # noqa: BLE001 - cbor2 raises several types
            raise SchemaError("<payload>", f"is not valid CBOR: {err}") from err
    else:
        d = _loads(payload)
    if isinstance(d, Mapping) and d.get("schema") == TELEMETRY_GAP:
        return TelemetryGap.from_dict(d)
    return TelemetryBatch.from_dict(d)


@dataclass(frozen=True)
class ServiceEpoch:
    """One run of a service: a random id and its start (wall time [s since 1970]).
    Everything a service numbers (telemetry ``seq``, SYNC counts, job ids) restarts
    with a new epoch."""

    id: str
    started: float

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "started": self.started}


# ------------------------------------------------------------------------- state
@dataclass(frozen=True)
class DriveState:
    """What the service knows of a drive now (published on change).

    ``nmt`` and ``cia402`` are ``UNKNOWN`` while the drive's heartbeat is lost and after
    a boot-up until its first TPDO: the service never shows a state it has not seen.
    ``set_verified``: the active set is one a commissioning verified (True), one a job
    committed but did not verify (False: see the job policy in docs/service.md), or not known to
    this service (None).
    """

    drive: str
    nmt: str                     # INITIALISING, PRE-OPERATIONAL, OPERATIONAL, STOPPED, UNKNOWN
    cia402: str                  # e.g. OPERATION ENABLED, FAULT, UNKNOWN
    mode: int                    # 0x6061 modes of operation display
    active_set_id: int | None    # None: not read since the drive booted
    active_set_crc: str | None   # CRC-32 text form "0x1A2B3C4D" (protocol.paramset)
    time: float                  # drive time [s]
    set_verified: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"schema": STATE, **asdict(self)}

    @classmethod
    def from_dict(cls, d: Any) -> "DriveState":
        d = _obj(d, STATE)
        _no_extra(d, {"drive", "nmt", "cia402", "mode", "active_set_id", "active_set_crc",
                      "time", "set_verified"})
        ver = d.get("set_verified")
        if ver is not None and not isinstance(ver, bool):
            raise SchemaError("set_verified", f"(={_short(ver)}) must be true, false or null")
        return cls(drive=_str(d, "drive"), nmt=_str(d, "nmt"), cia402=_str(d, "cia402"),
                   mode=_num(d, "mode", lo=-128, hi=127, integer=True),
                   active_set_id=_num(d, "active_set_id", lo=0, integer=True,
                                      required=False),
                   active_set_crc=_crc(d, "active_set_crc", required=False),
                   time=_num(d, "time", lo=0), set_verified=ver)


# ------------------------------------------------------------------------ events
@dataclass(frozen=True)
class DriveEvent:
    drive: str
    kind: str
    time: float                  # service wall time [s since epoch] or drive time
    message: str = ""
    detail: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"schema": EVENT, "drive": self.drive, "kind": self.kind, "time": self.time,
                "message": self.message, "detail": dict(self.detail)}

    @classmethod
    def from_dict(cls, d: Any) -> "DriveEvent":
        d = _obj(d, EVENT)
        _no_extra(d, {"drive", "kind", "time", "message", "detail"})
        detail = d.get("detail", {})
        if not isinstance(detail, Mapping):
            raise SchemaError("detail", "must be an object")
        return cls(drive=_str(d, "drive"), kind=_str(d, "kind", EVENT_KINDS),
                   time=_num(d, "time"), message=_str(d, "message", required=False,
                                                      default=""), detail=dict(detail))


# ------------------------------------------------------------------ tune request
@dataclass(frozen=True)
class VerifyThresholds:
    """Pass/fail limits of the verification move on the drive."""

    max_overshoot_pct: float = 1.0
    max_settling_s: float | None = None
    min_vibration_ratio: float | None = None     # old / new residual vibration
    max_prediction_error: float = 0.2            # relative RMS, measured vs predicted

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SquareWave:
    """The SAC verification reference (pfc-sac): +-amplitude, half_periods halves of
    half_period_s each (Tanemura-Chida Sec. 5.4 uses 1 rad and 25 s)."""

    amplitude: float = 1.0          # [plant output unit]
    half_period_s: float = 25.0     # [s]
    half_periods: int = 2

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, v: Any) -> "SquareWave":
        p = "square."
        if not isinstance(v, Mapping):
            raise SchemaError("square", "must be an object")
        _no_extra(v, set(cls.__dataclass_fields__), p)
        amp = _num(v, "amplitude", lo=0, required=False, default=cls.amplitude, path=p)
        half = _num(v, "half_period_s", lo=0, hi=3600, required=False,
                    default=cls.half_period_s, path=p)
        if amp <= 0 or half <= 0:
            bad = "amplitude" if amp <= 0 else "half_period_s"
            raise SchemaError(p + bad, "must be > 0")
        n = _num(v, "half_periods", lo=1, hi=100, required=False,
                 default=cls.half_periods, integer=True, path=p)
        return cls(amp, half, n)


#: the margin constraints a tune request may set, with their ranges (the design's
#: MarginConstraints checks them again; max_ms > 1, min_pm_deg < 90)
CONSTRAINT_RANGES = {"min_gm_db": (0.0, 60.0), "min_pm_deg": (0.0, 90.0),
                     "max_ms": (1.0, 100.0), "min_delay_margin": (0.0, 1000.0)}


def check_model_size(model: Mapping[str, Any], path: str = "model") -> None:
    """Bound an inline plant model before it is built: order <= :data:`MAX_MODEL_ORDER`,
    at most :data:`MAX_MODEL_NUMBERS` numbers in all (pure, no allocation).

    Raises
    ------
    SchemaError
        Naming the field (``model.den``, ``model.A``) and the limit.
    """
    total = 0
    for name in ("num", "den"):
        v = model.get(name)
        if v is None:
            continue
        if not isinstance(v, list):
            raise SchemaError(f"{path}.{name}", "must be a list of numbers")
        if len(v) > MAX_MODEL_ORDER + 1:
            raise SchemaError(f"{path}.{name}", f"has {len(v)} coefficients: order "
                              f"{len(v) - 1} exceeds the limit {MAX_MODEL_ORDER}")
        total += len(v)
    for name in ("A", "B", "C", "D"):
        v = model.get(name)
        if v is None:
            continue
        if not isinstance(v, list):
            raise SchemaError(f"{path}.{name}", "must be a list (matrix rows)")
        limit = MAX_MODEL_ORDER if name in ("A", "B") else 16
        if len(v) > limit:
            raise SchemaError(f"{path}.{name}", f"has {len(v)} rows, at most {limit} "
                              f"(order limit {MAX_MODEL_ORDER})")
        for row in v:
            n = len(row) if isinstance(row, list) else 1
            if n > MAX_MODEL_ORDER:
                raise SchemaError(f"{path}.{name}", f"has a row of {n} entries, at most "
                                  f"{MAX_MODEL_ORDER} (order limit)")
            total += n
    params = model.get("params")
    if isinstance(params, Mapping):
        total += len(params)
    if total > MAX_MODEL_NUMBERS:
        raise SchemaError(path, f"has {total} numbers, at most {MAX_MODEL_NUMBERS}")


@dataclass(frozen=True)
class TuneRequest:
    """A commissioning request (``tune`` queryable)."""

    method: str = "lpp-pzc"
    model: str | Mapping[str, Any] = "declared"   # or an inline PlantModel dict
    tau: float | None = None                      # [s]; None: automatic (margins)
    radius: float | None = None                   # override: determined poles inside it
    verify: VerifyThresholds = field(default_factory=VerifyThresholds)
    store: bool = True                            # 0x1010 save when accepted
    square: SquareWave | None = None              # pfc-sac verification reference
    # margin constraints of the automatic design, any of CONSTRAINT_RANGES (None:
    # the defaults, GM >= 10 dB, PM >= 40 deg, Ms <= 1.7, delay margin >= 3 samples)
    constraints: Mapping[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {"schema": TUNE_REQUEST, "method": self.method,
             "model": self.model if isinstance(self.model, str) else dict(self.model),
             "tau": self.tau, "radius": self.radius, "verify": self.verify.to_dict(),
             "store": self.store}
        if self.square is not None:
            d["square"] = self.square.to_dict()
        if self.constraints is not None:
            d["constraints"] = dict(self.constraints)
        return d

    @classmethod
    def from_dict(cls, d: Any) -> "TuneRequest":
        d = _obj(d, TUNE_REQUEST)
        _no_extra(d, {"method", "model", "tau", "radius", "verify", "store", "square",
                      "constraints"})
        model = d.get("model", "declared")
        if isinstance(model, str):
            if model not in MODEL_SOURCES:
                raise SchemaError("model", f"(={_short(model)}) must be one of "
                                           f"{list(MODEL_SOURCES)} or a plant model object")
        elif isinstance(model, Mapping):
            from protocol.plant import PlantModel

            check_model_size(model)
            try:
                PlantModel.from_dict(model)
            except ConfigError as err:
                raise SchemaError("model", str(err)) from err
            except (TypeError, ValueError, OverflowError) as err:
                raise SchemaError("model", f"is not a valid plant model: {err}") from err
        else:
            raise SchemaError("model", "must be a string or a plant model object")
        v = d.get("verify", {})
        if v is None:
            v = {}
        if not isinstance(v, Mapping):
            raise SchemaError("verify", "must be an object")
        p = "verify."
        _no_extra(v, set(VerifyThresholds.__dataclass_fields__), p)
        verify = VerifyThresholds(
            max_overshoot_pct=_num(v, "max_overshoot_pct", lo=0, hi=100, required=False,
                                   default=VerifyThresholds.max_overshoot_pct, path=p),
            max_settling_s=_num(v, "max_settling_s", lo=0, required=False, path=p),
            min_vibration_ratio=_num(v, "min_vibration_ratio", lo=0, required=False, path=p),
            max_prediction_error=_num(v, "max_prediction_error", lo=0, required=False,
                                      default=VerifyThresholds.max_prediction_error, path=p))
        tau = _num(d, "tau", required=False)
        if tau is not None and not 0 < tau <= 10:
            raise SchemaError("tau", f"(={tau!r}) must be in (0, 10] s")
        store = d.get("store", True)
        if not isinstance(store, bool):
            raise SchemaError("store", f"(={_short(store)}) must be true or false")
        radius = _num(d, "radius", required=False)
        if radius is not None and not 0 < radius <= 1:
            raise SchemaError("radius", f"(={radius!r}) must be in (0, 1]")
        if tau is not None and radius is not None:
            raise SchemaError("radius", "and tau both choose tau: give one of them")
        square = SquareWave.from_dict(d["square"]) if d.get("square") is not None else None
        constraints = None
        c = d.get("constraints")
        if c is not None:
            if not isinstance(c, Mapping):
                raise SchemaError("constraints", "must be an object")
            _no_extra({f"constraints.{k}": x for k, x in c.items()},
                      {f"constraints.{k}" for k in CONSTRAINT_RANGES})
            constraints = {}
            for k, (lo, hi) in CONSTRAINT_RANGES.items():
                v = _num(c, k, lo=lo, hi=hi, required=False)
                if v is not None:
                    if k == "max_ms" and v <= 1.0:
                        raise SchemaError("constraints.max_ms", f"(={v!r}) must be > 1")
                    if k == "min_pm_deg" and v >= 90.0:
                        raise SchemaError("constraints.min_pm_deg",
                                          f"(={v!r}) must be < 90")
                    constraints[k] = v
        return cls(method=_str(d, "method", METHODS, required=False, default="lpp-pzc"),
                   model=model, tau=tau, radius=radius, verify=verify, store=store,
                   square=square, constraints=constraints)

    @classmethod
    def decode(cls, payload: bytes | str | None) -> "TuneRequest":
        """Bounded (:func:`load_request`) and validated."""
        return cls.from_dict(load_request(payload, "tune request"))


# ------------------------------------------------------------------------ jobs
@dataclass(frozen=True)
class JobRecord:
    """One record of a commissioning job on ``servo/@v1/<drive>/jobs/<id>``.

    ``state``: ``started`` (the immediate answer to ``tune``: the job id), ``running``
    (progress: ``step``, ``fraction`` of the job done in [0, 1], ``sim_s`` simulated and
    ``wall_s`` wall seconds since the start), then exactly one final record whose state is
    the outcome (:data:`JOB_OUTCOMES`): ``accepted`` (verified, stored if asked),
    ``rejected`` (verification failed or the drive refused the set), ``failed`` (an
    error) or ``interrupted`` (the service stopped while it ran); ``reason`` says why and
    ``result`` holds the commissioning result record.
    """

    drive: str
    job: str
    epoch: str
    state: str
    time: float = 0.0            # service wall time [s since 1970]
    step: str = ""
    message: str = ""
    fraction: float | None = None
    sim_s: float = 0.0
    wall_s: float = 0.0
    reason: str = ""
    request: Mapping[str, Any] | None = None
    result: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.state not in JOB_STATES:
            raise SchemaError("state", f"(={self.state!r}) must be one of {list(JOB_STATES)}")

    @property
    def final(self) -> bool:
        return self.state in JOB_OUTCOMES

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["schema"] = JOB
        d["final"] = self.final
        return d

    def to_json(self) -> bytes:
        return json.dumps(jsonable(self.to_dict()), separators=(",", ":")).encode()

    @classmethod
    def from_dict(cls, d: Any) -> "JobRecord":
        d = _obj(d, JOB)
        _no_extra(d, {"drive", "job", "epoch", "state", "time", "step", "message",
                      "fraction", "sim_s", "wall_s", "reason", "request", "result", "final"})
        for k in ("request", "result"):
            if d.get(k) is not None and not isinstance(d[k], Mapping):
                raise SchemaError(k, "must be an object or null")
        return cls(drive=_str(d, "drive"), job=_str(d, "job"), epoch=_str(d, "epoch"),
                   state=_str(d, "state", JOB_STATES), time=_num(d, "time", lo=0),
                   step=_str(d, "step", required=False, default=""),
                   message=_str(d, "message", required=False, default="", max_len=4096),
                   fraction=_num(d, "fraction", lo=0, hi=1, required=False),
                   sim_s=_num(d, "sim_s", lo=0, required=False, default=0.0),
                   wall_s=_num(d, "wall_s", lo=0, required=False, default=0.0),
                   reason=_str(d, "reason", required=False, default="", max_len=4096),
                   request=d.get("request"), result=d.get("result"))

    @classmethod
    def decode(cls, payload: bytes | str) -> "JobRecord":
        return cls.from_dict(_loads(payload))


def error_reply(message: str, field_name: str | None = None) -> bytes:
    """The JSON body of a Zenoh error reply."""
    return json.dumps({"schema": ERROR, "error": message, "field": field_name}).encode()


# ------------------------------------------------------------ JSON of results
def jsonable(obj: Any) -> Any:
    """Convert numpy values, complex numbers ([re, im]) and dataclasses for JSON."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return jsonable(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (complex, np.complexfloating)):
        return [_json_number(float(obj.real)), _json_number(float(obj.imag))]
    if isinstance(obj, (np.floating, float)):
        return _json_number(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _json_number(x: float) -> float | None | str:
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x
