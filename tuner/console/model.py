"""Pure parts of the web console: what the pages show, computed from the service's records.

No HTTP, no Zenoh, no clock (times are passed in), so that each piece is unit tested
without a browser (``tests/test_console_model.py``):

* :class:`DriveTable` -- the drives page: one row per drive whose liveliness token is up,
  from liveliness, ``state``, ``events`` and the ``params`` reply;
* :class:`ScopeFeed` -- telemetry records of one drive to plot columns: batches become
  points (time, position, position demand, following error, torque demand), a gap record
  or records lost in transit become one ``null`` point (a break in the line), a new epoch
  or boot-up says "start again";
* :class:`ScopeBuffer` and :func:`csv_window` -- the last seconds of a drive's columns
  and the CSV of a time window;
* :class:`EventLog` -- the events page (bounded, newest last);
* :func:`frf_plot`, :func:`pole_zero`, :func:`response_plot` -- plot data of an
  identification and of a predicted / measured step response.
"""
from __future__ import annotations

import collections
import io
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from protocol.keys import parse_drive_id
from protocol.schemas import DriveEvent, DriveState, TelemetryBatch, TelemetryGap

#: the scope's series, in column order after the time
SCOPE_SERIES = ("position", "position_demand", "following_error", "torque")
CSV_HEADER = ("t_s", "position_inc", "position_demand_inc", "following_error_inc",
              "torque_demand_permille")


def _drive_key(drive: str) -> tuple[str, int]:
    return parse_drive_id(drive)


# ------------------------------------------------------------------ drives page
@dataclass
class _Row:
    drive: str
    alive: bool = False
    state: dict[str, Any] | None = None
    plant: str | None = None
    variant: str | None = None
    heartbeat_ms: int | None = None
    last_event: dict[str, Any] | None = None
    last_seen: float | None = None       # wall time of the last record of the drive
    params_crc: str | None = None


class DriveTable:
    """The drives page's rows (not thread safe: the caller holds its lock)."""

    def __init__(self) -> None:
        self._rows: dict[str, _Row] = {}

    def _row(self, drive: str) -> _Row:
        _drive_key(drive)
        r = self._rows.get(drive)
        if r is None:
            r = self._rows[drive] = _Row(drive)
        return r

    def set_alive(self, drive: str, alive: bool, wall: float | None = None) -> bool:
        """Liveliness put (True) or delete (False); True when the row set changed."""
        r = self._row(drive)
        changed = r.alive != alive
        r.alive = alive
        if wall is not None:
            r.last_seen = wall
        return changed

    def add_state(self, s: DriveState, wall: float | None = None) -> None:
        r = self._row(s.drive)
        r.state = s.to_dict()
        r.last_seen = wall if wall is not None else r.last_seen

    def add_event(self, e: DriveEvent, wall: float | None = None) -> None:
        r = self._row(e.drive)
        r.last_event = {"kind": e.kind, "message": e.message, "time": e.time}
        r.last_seen = wall if wall is not None else r.last_seen

    def add_params(self, drive: str, rec: Mapping[str, Any]) -> None:
        """The ``params`` reply (``servotwin.drive-params/1`` + the service's state)."""
        r = self._row(drive)
        loop = rec.get("loop") or {}
        r.plant = loop.get("plant") or None
        r.variant = loop.get("variant") or None
        hb = loop.get("heartbeat_ms")
        r.heartbeat_ms = int(hb) if isinstance(hb, (int, float)) else None
        a = rec.get("active_set") or {}
        r.params_crc = a.get("crc32")
        st = rec.get("state")
        if isinstance(st, Mapping) and r.state is None:
            r.state = dict(st)

    def seen(self, drive: str, wall: float) -> None:
        if drive in self._rows:
            self._rows[drive].last_seen = wall

    def needs_params(self, drive: str) -> bool:
        r = self._rows.get(drive)
        return r is not None and r.alive and r.plant is None

    def drives(self) -> list[str]:
        """Drives alive now, by bus then node id."""
        return sorted((d for d, r in self._rows.items() if r.alive), key=_drive_key)

    def row(self, drive: str, now: float | None = None) -> dict[str, Any] | None:
        r = self._rows.get(drive)
        if r is None or not r.alive:
            return None
        bus, node = _drive_key(drive)
        st = r.state or {}
        crc = st.get("active_set_crc")
        lost = st.get("nmt") == "UNKNOWN"
        return {"drive": drive, "bus": bus, "node": node,
                "plant": r.plant + (f" ({r.variant})" if r.variant else "")
                if r.plant else None,
                "nmt": st.get("nmt"), "cia402": st.get("cia402"), "mode": st.get("mode"),
                "set_id": st.get("active_set_id"), "set_crc": crc,
                "set_verified": st.get("set_verified"),
                "heartbeat": "lost" if lost else "ok",
                "heartbeat_ms": r.heartbeat_ms,
                "age_s": None if now is None or r.last_seen is None
                else max(0.0, now - r.last_seen),
                "last_event": r.last_event}

    def rows(self, now: float | None = None) -> list[dict[str, Any]]:
        return [row for d in self.drives() if (row := self.row(d, now)) is not None]


# ---------------------------------------------------------------------- events
class EventLog:
    """The last ``size`` events of every drive (oldest first)."""

    KINDS_SHOWN = ("emcy", "bootup", "heartbeat_lost", "heartbeat_back", "commit",
                   "rollback", "store", "job", "fault", "unverified", "interrupted", "nmt")

    def __init__(self, size: int = 500) -> None:
        self._ev: collections.deque[dict[str, Any]] = collections.deque(maxlen=size)

    def add(self, e: DriveEvent) -> dict[str, Any]:
        d = event_row(e)
        self._ev.append(d)
        return d

    def rows(self, drive: str | None = None, kinds: Iterable[str] | None = None
             ) -> list[dict[str, Any]]:
        ks = None if kinds is None else set(kinds)
        return [e for e in self._ev if (drive is None or e["drive"] == drive)
                and (ks is None or e["kind"] in ks)]


def event_row(e: DriveEvent) -> dict[str, Any]:
    """An event as the events page shows it (``outcome`` of a job's final event)."""
    detail = dict(e.detail)
    return {"drive": e.drive, "kind": e.kind, "time": e.time, "message": e.message,
            "outcome": detail.get("outcome") if e.kind == "job" else None,
            "job": detail.get("job")}


# ----------------------------------------------------------------------- scope
@dataclass
class ScopeStats:
    """What one drive's telemetry brought: samples received, cycles missing by reason
    (the service's gap records), records lost in transit (sequence jumps)."""

    samples: int = 0
    records: int = 0
    missing: dict[str, int] = field(default_factory=lambda: {"no_tpdo": 0, "queue_full": 0})
    lost_records: int = 0
    epochs: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"samples": self.samples, "records": self.records,
                "missing": dict(self.missing), "lost_records": self.lost_records,
                "epochs": self.epochs}


class ScopeFeed:
    """Telemetry records of ONE drive to scope frames (columns ready for the plot).

    A frame is ``{"reset": bool, "t": [...], "position": [...], "position_demand": [...],
    "following_error": [...], "torque": [...], "end": t}``; a ``None`` value is a break
    in the line; ``end`` is the time of the cycle after the record (where the next one
    starts unless a record is lost). ``reset`` is true on the first record of a new
    epoch or boot (time restarts: the plot starts again). Position demand is position
    actual + following error (CiA 402: following error 0x60F4 = position demand -
    position actual). A non-finite torque (the drive maps none) is a ``None``.
    """

    def __init__(self, drive: str) -> None:
        self.drive = drive
        self.stats = ScopeStats()
        self._epoch: tuple[str, int] | None = None
        self._seq: int | None = None
        self._end: int | None = None           # the cycle after the last record

    def add(self, rec: TelemetryBatch | TelemetryGap) -> dict[str, Any]:
        if rec.drive != self.drive:
            raise ValueError(f"record of {rec.drive} fed to the scope of {self.drive}")
        ident = (rec.epoch, rec.boot)
        reset = ident != self._epoch
        if reset:
            self._epoch, self._seq, self._end = ident, None, None
            self.stats.epochs += 1
        frame: dict[str, Any] = {"reset": reset, "t": []}
        for s in SCOPE_SERIES:
            frame[s] = []
        # a record missing in between (sequence jump) or cycles not stated: a break
        lost = 0 if self._seq is None else max(0, rec.seq - self._seq - 1)
        self.stats.lost_records += lost
        hole = self._end is not None and rec.cycle != self._end
        if (lost or hole) and self._end is not None:
            _null(frame, self._end * rec.dt)
        self._seq = rec.seq
        self.stats.records += 1
        if isinstance(rec, TelemetryGap):
            self.stats.missing[rec.reason] = self.stats.missing.get(rec.reason, 0) + rec.count
            if not frame["t"]:
                _null(frame, rec.first_cycle * rec.dt)
            self._end = rec.end
            frame["end"] = rec.end * rec.dt
            return frame
        n = rec.count
        dt = rec.dt
        frame["t"].extend((rec.cycle + i) * dt for i in range(n))
        frame["position"].extend(rec.position)
        frame["position_demand"].extend(p + e for p, e in zip(rec.position,
                                                              rec.following_error))
        frame["following_error"].extend(rec.following_error)
        frame["torque"].extend(v if math.isfinite(v) else None for v in rec.torque)
        self.stats.samples += n
        self._end = rec.end
        frame["end"] = rec.end * dt
        return frame


def _null(frame: dict[str, Any], t: float) -> None:
    frame["t"].append(t)
    for s in SCOPE_SERIES:
        frame[s].append(None)


class ScopeBuffer:
    """The last ``seconds`` of drive time of one drive's frames (for the CSV export)."""

    def __init__(self, seconds: float = 120.0) -> None:
        if not seconds > 0:
            raise ValueError(f"scope buffer (={seconds!r}) must be > 0 s")
        self.seconds = seconds
        self._cols: dict[str, collections.deque[Any]] = {
            k: collections.deque() for k in ("t", *SCOPE_SERIES)}

    def add(self, frame: Mapping[str, Any]) -> None:
        if frame.get("reset"):
            for c in self._cols.values():
                c.clear()
        for k, c in self._cols.items():
            c.extend(frame[k])
        t = self._cols["t"]
        if t:
            cut = t[-1] - self.seconds
            while t and t[0] < cut:
                for c in self._cols.values():
                    c.popleft()

    def __len__(self) -> int:
        return len(self._cols["t"])

    def columns(self) -> dict[str, list[Any]]:
        return {k: list(c) for k, c in self._cols.items()}


def csv_window(columns: Mapping[str, Sequence[Any]], t0: float | None = None,
               t1: float | None = None) -> str:
    """The CSV of the points with ``t0 <= t <= t1`` (``None``: unbounded). A break in
    the line (a gap) is a row with empty fields, so that a reader sees the hole."""
    if t0 is not None and t1 is not None and t1 < t0:
        raise ValueError(f"CSV window: t1 (={t1!r}) must be >= t0 (={t0!r})")
    out = io.StringIO()
    out.write(",".join(CSV_HEADER) + "\n")
    t = columns["t"]
    series = [columns[s] for s in SCOPE_SERIES]
    for i, ti in enumerate(t):
        if (t0 is not None and ti < t0) or (t1 is not None and ti > t1):
            continue
        vals = [s[i] for s in series]
        out.write(f"{ti:.6f}," + ",".join("" if v is None else f"{v:.10g}" for v in vals)
                  + "\n")
    return out.getvalue()


# -------------------------------------------------------- identification plots
def _complex(v: Any) -> complex:
    if isinstance(v, (list, tuple)) and len(v) == 2:
        return complex(float(v[0]), float(v[1]))
    return complex(float(v))


def frf_plot(ident: Mapping[str, Any]) -> dict[str, Any]:
    """Bode data of the ``ident`` reply's identification: measured magnitude [dB], phase
    [deg, unwrapped], coherence, and the fitted model's magnitude and phase on the same
    lines.

    Raises
    ------
    ValueError
        The record has no FRF lines.
    """
    if not ident.get("f_hz"):
        raise ValueError("the identification record carries no FRF lines")
    f = [float(x) for x in ident["f_hz"]]
    H = [complex(a, b) for a, b in zip(ident["re"], ident["im"])]
    out: dict[str, Any] = {"f_hz": f, "mag_db": _db(H), "phase_deg": _phase(H),
                           "coherence": [float(c) for c in ident["coherence"]]}
    if ident.get("model_re") is not None:
        Hm = [complex(a, b) for a, b in zip(ident["model_re"], ident["model_im"])]
        out["model_mag_db"] = _db(Hm)
        out["model_phase_deg"] = _phase(Hm)
    return out


def _db(H: Sequence[complex]) -> list[float | None]:
    return [20 * math.log10(abs(h)) if abs(h) > 0 else None for h in H]


def _phase(H: Sequence[complex]) -> list[float]:
    out: list[float] = []
    prev = None
    for h in H:
        p = math.degrees(math.atan2(h.imag, h.real))
        if prev is not None:
            while p - prev > 180:
                p -= 360
            while p - prev < -180:
                p += 360
        out.append(p)
        prev = p
    return out


def pole_zero(ident: Mapping[str, Any]) -> dict[str, Any]:
    """The sampled model's poles and zeros (z plane) as ``[re, im]`` lists, and the
    largest pole radius."""
    poles = [_complex(p) for p in ident.get("poles_z") or ()]
    zeros = [_complex(z) for z in ident.get("zeros_z") or ()]
    return {"poles": [[p.real, p.imag] for p in poles],
            "zeros": [[z.real, z.imag] for z in zeros],
            "max_pole_radius": max((abs(p) for p in poles), default=None)}


def response_plot(t: Sequence[float], series: Mapping[str, Sequence[float | None]],
                  max_points: int = 2000) -> dict[str, Any]:
    """A response for the plot: every ``k``-th point so that at most ``max_points``
    remain (the last one kept)."""
    n = len(t)
    if max_points < 2:
        raise ValueError(f"max_points (={max_points!r}) must be >= 2")
    for k, v in series.items():
        if len(v) != n:
            raise ValueError(f"series {k!r} has {len(v)} points, t has {n}")
    step = max(1, math.ceil(n / max_points))
    idx = list(range(0, n, step))
    if n and idx[-1] != n - 1:
        idx.append(n - 1)
    return {"t": [float(t[i]) for i in idx],
            **{k: [_opt_float(v[i]) for i in idx] for k, v in series.items()}}


def _opt_float(x: float | None) -> float | None:
    return None if x is None else float(x)
