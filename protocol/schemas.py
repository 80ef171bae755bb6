"""Payload schemas of the Zenoh face: records, encoders and validating decoders.

Every payload is a JSON object with an explicit ``schema`` string ``servotwin.<kind>/<v>``.
A CRC-32 (the identity of a controller set, 0x2103:2) is written the same way in every
payload: a string ``"0x"`` + 8 upper-case hex digits (:func:`protocol.paramset.crc_text`),
e.g. ``active_set_crc`` of a state, ``crc32`` of a params document, of a tune result's
``committed`` / ``active`` / ``previous`` set, of the ``params`` reply.
High-rate telemetry can also travel as CBOR (same structure). Decoders check every field
and raise :class:`SchemaError` naming the field, so that a service can answer a malformed
request with an error reply that says what to fix.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Any, Mapping

import cbor2
import numpy as np

from protocol.errors import ConfigError

TELEMETRY = "servotwin.telemetry/1"
STATE = "servotwin.state/1"
EVENT = "servotwin.event/1"
TUNE_REQUEST = "servotwin.tune-request/1"
ERROR = "servotwin.error/1"

TELEMETRY_FIELDS = ("position", "following_error", "torque", "statusword")
METHODS = ("lpp-pzc", "pid-pzc", "pfc-sac")
MODEL_SOURCES = ("declared", "identify")
EVENT_KINDS = ("emcy", "bootup", "heartbeat_lost", "heartbeat_back", "commit", "rollback",
               "store", "nmt", "fault", "job")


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


def _num(d: Mapping[str, Any], name: str, *, lo: float | None = None, hi: float | None = None,
         required: bool = True, default: float | None = None, integer: bool = False
         ) -> Any:
    if name not in d or d[name] is None:
        if required:
            raise SchemaError(name, "is required")
        return default
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SchemaError(name, f"(={v!r}) must be a number")
    if integer and not float(v).is_integer():
        raise SchemaError(name, f"(={v!r}) must be an integer")
    if not math.isfinite(v):
        raise SchemaError(name, f"(={v!r}) must be finite")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise SchemaError(name, f"(={v!r}) must be in [{lo}, {hi}]")
    return int(v) if integer else float(v)


def _str(d: Mapping[str, Any], name: str, choices: tuple[str, ...] | None = None,
         required: bool = True, default: str | None = None) -> Any:
    if name not in d or d[name] is None:
        if required:
            raise SchemaError(name, "is required")
        return default
    v = d[name]
    if not isinstance(v, str):
        raise SchemaError(name, f"(={v!r}) must be a string")
    if choices is not None and v not in choices:
        raise SchemaError(name, f"(={v!r}) must be one of {list(choices)}")
    return v


def _crc(d: Mapping[str, Any], name: str) -> str:
    from protocol.paramset import crc_text, parse_crc

    try:
        return crc_text(parse_crc(d.get(name), name))
    except ConfigError as err:
        raise SchemaError(name, str(err).split(") ", 1)[-1]) from err


def _no_extra(d: Mapping[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(d) - allowed - {"schema"})
    if extra:
        raise SchemaError(extra[0], f"is not a field of this payload; allowed: {sorted(allowed)}")


def to_json(record: Any) -> bytes:
    return json.dumps(record.to_dict(), separators=(",", ":")).encode()


def _loads(payload: bytes | str) -> Any:
    try:
        return json.loads(payload)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SchemaError("<payload>", f"is not valid JSON: {err}") from err


# --------------------------------------------------------------------- telemetry
@dataclass(frozen=True)
class TelemetryBatch:
    """``n`` consecutive TPDO samples of one drive.

    seq : batch sequence number (increments by 1 per batch, no gaps when nothing is lost)
    first_sample : sequence number of the first sample (samples are numbered too)
    t0 : drive time of the first sample [s]; dt : sample spacing [s]
    position, following_error : [increments]; torque : torque demand 0x6074 [per mille of
    the motor rated torque 0x6076] (NaN when the drive maps no torque object);
    statusword : 0x6041
    """

    drive: str
    seq: int
    first_sample: int
    t0: float
    dt: float
    position: tuple[float, ...]
    following_error: tuple[float, ...]
    torque: tuple[float, ...]
    statusword: tuple[int, ...]

    def __post_init__(self) -> None:
        n = len(self.position)
        for f in TELEMETRY_FIELDS:
            if len(getattr(self, f)) != n:
                raise SchemaError(f, f"has {len(getattr(self, f))} samples, position has {n}")

    def __len__(self) -> int:
        return len(self.position)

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
        _no_extra(d, {"drive", "seq", "first_sample", "t0", "dt", *TELEMETRY_FIELDS})
        lists: dict[str, Any] = {}
        for f in TELEMETRY_FIELDS:
            v = d.get(f)
            if not isinstance(v, list):
                raise SchemaError(f, "must be a list of numbers")
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                raise SchemaError(f, "must contain numbers only")
            lists[f] = tuple(int(x) for x in v) if f == "statusword" else tuple(float(x) for x in v)
        return cls(drive=_str(d, "drive"), seq=_num(d, "seq", lo=0, integer=True),
                   first_sample=_num(d, "first_sample", lo=0, integer=True),
                   t0=_num(d, "t0", lo=0), dt=_num(d, "dt", lo=0), **lists)

    @classmethod
    def decode(cls, payload: bytes, encoding: str = "json") -> "TelemetryBatch":
        if encoding == "cbor":
            try:
                return cls.from_dict(cbor2.loads(payload))
            except cbor2.CBORDecodeError as err:
                raise SchemaError("<payload>", f"is not valid CBOR: {err}") from err
        return cls.from_dict(_loads(payload))


# ------------------------------------------------------------------------- state
@dataclass(frozen=True)
class DriveState:
    drive: str
    nmt: str                     # INITIALISING, PRE-OPERATIONAL, OPERATIONAL, STOPPED
    cia402: str                  # e.g. OPERATION ENABLED, FAULT
    mode: int                    # 0x6061 modes of operation display
    active_set_id: int
    active_set_crc: str          # CRC-32 text form "0x1A2B3C4D" (protocol.paramset)
    time: float                  # drive time [s]

    def to_dict(self) -> dict[str, Any]:
        return {"schema": STATE, **asdict(self)}

    @classmethod
    def from_dict(cls, d: Any) -> "DriveState":
        d = _obj(d, STATE)
        _no_extra(d, {"drive", "nmt", "cia402", "mode", "active_set_id", "active_set_crc",
                      "time"})
        return cls(drive=_str(d, "drive"), nmt=_str(d, "nmt"), cia402=_str(d, "cia402"),
                   mode=_num(d, "mode", lo=-128, hi=127, integer=True),
                   active_set_id=_num(d, "active_set_id", lo=0, integer=True),
                   active_set_crc=_crc(d, "active_set_crc"),
                   time=_num(d, "time", lo=0))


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
        if not isinstance(v, Mapping):
            raise SchemaError("square", "must be an object")
        _no_extra({f"square.{k}": x for k, x in v.items()},
                  {f"square.{k}" for k in cls.__dataclass_fields__})
        amp = _num(v, "amplitude", lo=0, required=False, default=cls.amplitude)
        half = _num(v, "half_period_s", lo=0, hi=3600, required=False,
                    default=cls.half_period_s)
        if amp <= 0 or half <= 0:
            bad = "amplitude" if amp <= 0 else "half_period_s"
            raise SchemaError(f"square.{bad}", "must be > 0")
        n = _num(v, "half_periods", lo=1, hi=100, required=False,
                 default=cls.half_periods, integer=True)
        return cls(amp, half, n)


#: the margin constraints a tune request may set, with their ranges (the design's
#: MarginConstraints checks them again; max_ms > 1, min_pm_deg < 90)
CONSTRAINT_RANGES = {"min_gm_db": (0.0, 60.0), "min_pm_deg": (0.0, 90.0),
                     "max_ms": (1.0, 100.0), "min_delay_margin": (0.0, 1000.0)}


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
                raise SchemaError("model", f"(={model!r}) must be one of "
                                           f"{list(MODEL_SOURCES)} or a plant model object")
        elif isinstance(model, Mapping):
            from protocol.plant import PlantModel

            try:
                PlantModel.from_dict(model)
            except ConfigError as err:
                raise SchemaError("model", str(err)) from err
        else:
            raise SchemaError("model", "must be a string or a plant model object")
        v = d.get("verify", {})
        if not isinstance(v, Mapping):
            raise SchemaError("verify", "must be an object")
        _no_extra({f"verify.{k}": x for k, x in v.items()},
                  {f"verify.{k}" for k in VerifyThresholds.__dataclass_fields__})
        verify = VerifyThresholds(
            max_overshoot_pct=_num(v, "max_overshoot_pct", lo=0, hi=100, required=False,
                                   default=VerifyThresholds.max_overshoot_pct),
            max_settling_s=_num(v, "max_settling_s", lo=0, required=False),
            min_vibration_ratio=_num(v, "min_vibration_ratio", lo=0, required=False),
            max_prediction_error=_num(v, "max_prediction_error", lo=0, required=False,
                                      default=VerifyThresholds.max_prediction_error))
        tau = _num(d, "tau", lo=0, hi=10, required=False)
        if tau is not None and tau <= 0:
            raise SchemaError("tau", f"(={tau!r}) must be > 0 s")
        store = d.get("store", True)
        if not isinstance(store, bool):
            raise SchemaError("store", f"(={store!r}) must be true or false")
        radius = _num(d, "radius", lo=0, hi=1, required=False)
        if radius is not None and radius <= 0:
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
    def decode(cls, payload: bytes | str) -> "TuneRequest":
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
