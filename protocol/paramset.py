"""The controller parameter set: one contract for every place a set travels.

A set is a controller *structure* (:class:`Structure`: one enum member, one name, one
code on the wire in 0x2010:3), its values in the structure's fixed parameter order
(:attr:`Structure.param_names`, with :attr:`Structure.units`), and where it came from
(provenance). The same object is

* packed for the drive's staged set 0x2106 (:meth:`ParamSet.pack`: n little-endian
  REAL64, the order of 0x2101), identified by the CRC-32 of exactly these bytes
  (:meth:`ParamSet.crc32`, read back in 0x2103:2);
* a JSON document ``servotwin.params/1`` (:meth:`ParamSet.to_dict`)::

      {"schema": "servotwin.params/1", "structure": "lpp",
       "values": {"Kpz": 3.7, "az": -0.79, "bz": -1.96, "cz": 0.96,
                  "dz": 0.82, "ez": -0.80},
       "crc32": "0x1A2B3C4D",
       "provenance": {"method": "pzc", "plant": {"name": "lens", ...}, "tau": 0.006,
                      "margins": {...}, "created": "2025-01-01T12:00:00Z"}}

  written by ``tuner design ... --json`` (under ``params``), ``tuner read``, read by
  ``tuner write``, ``drive-emulator --params`` and the drive configuration file.

The CRC-32 has one text form in every JSON payload: ``"0x"`` and 8 upper-case hex digits
(:func:`crc_text`, :func:`parse_crc`). In a params document ``crc32`` is optional; when
present it must match the values (a hand-edited value with a stale CRC is refused).

Units are written in terms of the plant: ``u`` the plant input unit (A, N m, cmd),
``y`` the feedback output unit (um, rad), ``1`` dimensionless.
"""
from __future__ import annotations

import enum
import json
import math
import re
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from protocol.errors import ConfigError, ProtocolError, UnknownNameError
from protocol.od import CONTROLLER_OBJECTS, ControllerObjects, Loop

SCHEMA = "servotwin.params/1"

_REAL64 = struct.Struct("<d")
_CRC_RE = re.compile(r"0x[0-9A-Fa-f]{8}")


class Structure(enum.IntEnum):
    """The controller structures of the drive; the value is the code in 0x2010:3 (the
    position loop's) or 0x2010:9 (the velocity loop's) and :attr:`label` the name
    (0x2010:8 / 0x2010:10, the JSON ``structure``)."""

    LPP = 1      # Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)) + PZC feedforward
    PID = 2      # digital 2DOF PID (trapezoidal I, backward-difference D)
    SAC = 3      # simple adaptive control with a parallel feedforward compensator
    VELOCITY_PI = 4   # PI on the backward-difference velocity (the velocity loop)

    @property
    def label(self) -> str:
        """The one name of the structure (``lpp``, ``pid``, ``sac``, ``velocity-pi``)."""
        return self.name.lower().replace("_", "-")

    @property
    def loop(self) -> Loop:
        """The loop a set of this structure runs (and the objects it is written to)."""
        return Loop.VELOCITY if self is Structure.VELOCITY_PI else Loop.POSITION

    @property
    def objects(self) -> ControllerObjects:
        """Staged, names, commit, active objects of :attr:`loop` (0x2100 / 0x2110)."""
        return CONTROLLER_OBJECTS[self.loop]

    @property
    def param_names(self) -> tuple[str, ...]:
        """The complete, ordered parameter set (the order of 0x2100 / 0x2104 / 0x2106)."""
        return tuple(n for n, _ in _LAYOUT[self])

    @property
    def units(self) -> tuple[str, ...]:
        """Unit of each parameter, in :attr:`param_names` order."""
        return tuple(u for _, u in _LAYOUT[self])

    @property
    def description(self) -> str:
        return _DESCRIPTION[self]

    @classmethod
    def from_name(cls, name: Any) -> "Structure":
        """The structure called ``name``.

        Raises
        ------
        UnknownNameError
            No structure has this name (the message lists the names).
        """
        for s in cls:
            if s.label == name:
                return s
        raise UnknownNameError(f"unknown controller structure {name!r}; allowed: "
                               f"{names()}")

    @classmethod
    def from_code(cls, code: Any) -> "Structure":
        """The structure with wire code ``code`` (0x2010:3).

        Raises
        ------
        ProtocolError
            No structure has this code.
        """
        try:
            return cls(int(code))
        except (ValueError, TypeError) as err:
            raise ProtocolError(f"controller structure code {code!r} is not one of "
                                f"{[f'{int(s)} {s.label}' for s in cls]}") from err


def names() -> list[str]:
    """The structure names."""
    return [s.label for s in Structure]


_SAC_M, _SAC_F = 2, 3      # orders of the SAC reference model Gm and of the PFC
_LAYOUT: Mapping[Structure, tuple[tuple[str, str], ...]] = {
    Structure.LPP: (("Kpz", "u/y"), ("az", "1"), ("bz", "1"), ("cz", "1"), ("dz", "1"),
                    ("ez", "1")),
    Structure.PID: (("Kp", "u/y"), ("Ki", "1/s"), ("Kd", "s"), ("alpha", "1"),
                    ("beta", "1")),
    # Gm(s) = (b1 s + b0) / (s^2 + a1 s + a0); Gf(s) = (b2 s^2 + b1 s + b0) / (s^3 + ...)
    Structure.SAC: (
        tuple((f"Gm_b{i}", f"1/s^{_SAC_M - i}") for i in range(_SAC_M))
        + tuple((f"Gm_a{i}", f"1/s^{_SAC_M - i}") for i in range(_SAC_M))
        + tuple((f"Gamma_P_{i}", "1") for i in range(_SAC_M + 2))
        + tuple((f"Gamma_I_{i}", "1/s") for i in range(_SAC_M + 2))
        + tuple((f"k_I0_{i}", "1") for i in range(_SAC_M + 2))
        + (("sigma_1", "1/s"), ("sigma_2", "1"))
        + tuple((f"Gf_b{i}", f"y/u/s^{_SAC_F - i}") for i in range(_SAC_F))
        + tuple((f"Gf_a{i}", f"1/s^{_SAC_F - i}") for i in range(_SAC_F))
        + (("ref_scale", "1"),)),
    # u = Kp (e + Ki I), e = r_v - (y[k] - y[k-1]) / T, I[k] = I[k-1] + T e[k]
    Structure.VELOCITY_PI: (("Kp", "u/(y/s)"), ("Ki", "1/s")),
}
_DESCRIPTION: Mapping[Structure, str] = {
    Structure.LPP: "Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)), PZC feedforward "
                   "Kpz (dz z + ez) / (z + az) (dz, ez normalised)",
    Structure.PID: "digital 2DOF PID, trapezoidal integrator, backward-difference "
                   "derivative, reference weights alpha, beta",
    Structure.SAC: "simple adaptive control with a parallel feedforward compensator",
    Structure.VELOCITY_PI: "velocity PI Kp (1 + Ki T z / (z - 1)) on the velocity "
                           "reference minus the backward-difference velocity",
}


# -------------------------------------------------------------------- wire form
def pack(values: Sequence[float]) -> bytes:
    """The staged-set DOMAIN 0x2106: little-endian REAL64, 8 bytes per value."""
    return b"".join(_REAL64.pack(float(v)) for v in values)


def unpack(data: bytes) -> tuple[float, ...]:
    """Inverse of :func:`pack`.

    Raises
    ------
    ProtocolError
        The length is not a multiple of 8 bytes.
    """
    if len(data) % 8:
        raise ProtocolError(f"a REAL64 set needs a multiple of 8 bytes, got {len(data)}")
    return tuple(v for (v,) in _REAL64.iter_unpack(bytes(data)))


def crc32(values: Sequence[float]) -> int:
    """CRC-32 (zlib / IEEE 802.3) of :func:`pack` of ``values``: 0x2103:2."""
    return zlib.crc32(pack(values)) & 0xFFFFFFFF


def crc_text(crc: int) -> str:
    """The one JSON form of a CRC-32: ``"0x"`` + 8 upper-case hex digits."""
    crc = int(crc)
    if not 0 <= crc <= 0xFFFFFFFF:
        raise ConfigError(f"CRC-32 (={crc!r}) must be in [0, 0xFFFFFFFF]")
    return f"0x{crc:08X}"


def parse_crc(text: Any, field_name: str = "crc32") -> int:
    """Inverse of :func:`crc_text`.

    Raises
    ------
    ConfigError
        Not a string of the form 0x + 8 hex digits (names ``field_name``).
    """
    if not isinstance(text, str) or not _CRC_RE.fullmatch(text):
        raise ConfigError(f"{field_name} (={text!r}) must be a CRC-32 written as 0x and 8 "
                          "hex digits, e.g. '0x1A2B3C4D'")
    return int(text, 16)


def check_finite(names_: Sequence[str], values: Sequence[float]) -> None:
    """Raise :class:`ConfigError` naming the first non-finite value."""
    for n, v in zip(names_, values):
        if not math.isfinite(v):
            raise ConfigError(f"controller parameter {n} (={v!r}) must be finite")


# -------------------------------------------------------------------- the set
@dataclass(frozen=True)
class ParamSet:
    """A whole controller parameter set.

    Parameters
    ----------
    structure : Structure
    values : sequence of float
        In ``structure.param_names`` order, finite.
    provenance : mapping
        Where the set came from (JSON values): ``method``, ``plant``, ``tau``,
        ``margins``, ``created`` for a design; ``drive``, ``set_id`` for a read-back.

    Raises
    ------
    ConfigError
        Wrong number of values or a non-finite one (named).
    """

    structure: Structure
    values: tuple[float, ...]
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.structure, Structure):
            object.__setattr__(self, "structure", Structure.from_name(self.structure))
        names_ = self.structure.param_names
        try:
            vals = tuple(float(v) for v in self.values)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{self.structure.label} values must be numbers: {err}") \
                from err
        if len(vals) != len(names_):
            raise ConfigError(f"a {self.structure.label} set has {len(names_)} values "
                              f"{list(names_)}, got {len(vals)}")
        check_finite(names_, vals)
        if not isinstance(self.provenance, Mapping):
            raise ConfigError(f"provenance (={self.provenance!r}) must be an object")
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "provenance", dict(self.provenance))

    # --------------------------------------------------------------- views
    @classmethod
    def from_mapping(cls, structure: Structure | str, values: Mapping[str, Any],
                     provenance: Mapping[str, Any] | None = None) -> "ParamSet":
        """A set from ``{name: value}``; every name of the structure exactly once.

        Raises
        ------
        UnknownNameError
            A name the structure does not have.
        ConfigError
            A missing name, or a value that is no finite number.
        """
        st = structure if isinstance(structure, Structure) else Structure.from_name(structure)
        if not isinstance(values, Mapping):
            raise ConfigError(f"values must be an object name -> number, got "
                              f"{type(values).__name__}")
        names_ = st.param_names
        unknown = sorted(set(values) - set(names_))
        if unknown:
            raise UnknownNameError(f"unknown parameter(s) {unknown} for structure "
                                   f"{st.label!r}; allowed: {list(names_)}")
        missing = [n for n in names_ if n not in values]
        if missing:
            raise ConfigError(f"a {st.label} set lacks {missing} (a set is applied whole: "
                              f"{list(names_)})")
        vals = []
        for n in names_:
            v = values[n]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"values.{n} (={v!r}) must be a number")
            vals.append(float(v))
        return cls(st, tuple(vals), dict(provenance or {}))

    @property
    def names(self) -> tuple[str, ...]:
        return self.structure.param_names

    def as_mapping(self) -> dict[str, float]:
        """``{name: value}`` in parameter order."""
        return dict(zip(self.names, self.values))

    def pack(self) -> bytes:
        """The 0x2106 DOMAIN bytes."""
        return pack(self.values)

    def crc32(self) -> int:
        """The identity read back in 0x2103:2."""
        return crc32(self.values)

    @property
    def crc_text(self) -> str:
        return crc_text(self.crc32())

    def with_provenance(self, **extra: Any) -> "ParamSet":
        """A copy with provenance entries added (or replaced)."""
        return ParamSet(self.structure, self.values, {**self.provenance, **extra})

    # ---------------------------------------------------------------- JSON
    def to_dict(self) -> dict[str, Any]:
        return {"schema": SCHEMA, "structure": self.structure.label,
                "values": self.as_mapping(), "crc32": self.crc_text,
                "provenance": dict(self.provenance)}

    def to_json(self, indent: int | None = 1) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: Any) -> "ParamSet":
        """Parse a ``servotwin.params/1`` document.

        Raises
        ------
        ConfigError
            Not an object, wrong schema, unknown field, unknown structure, a value
            missing, unknown or not finite, a ``crc32`` that does not match the values.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"a parameter set must be a JSON object, got "
                              f"{type(d).__name__}")
        if d.get("schema") != SCHEMA:
            raise ConfigError(f"schema (={d.get('schema')!r}) must be {SCHEMA!r}")
        extra = sorted(set(d) - {"schema", "structure", "values", "crc32", "provenance"})
        if extra:
            raise ConfigError(f"{extra[0]} is not a field of {SCHEMA}; allowed: schema, "
                              "structure, values, crc32, provenance")
        if "structure" not in d:
            raise ConfigError(f"structure is required (one of {names()})")
        if "values" not in d:
            raise ConfigError("values is required (an object name -> number)")
        prov = d.get("provenance", {})
        if prov is None:
            prov = {}
        if not isinstance(prov, Mapping):
            raise ConfigError(f"provenance (={prov!r}) must be an object")
        ps = cls.from_mapping(Structure.from_name(d["structure"]), d["values"], prov)
        if d.get("crc32") is not None:
            given = parse_crc(d["crc32"])
            if given != ps.crc32():
                raise ConfigError(f"crc32 (={d['crc32']}) does not match the values "
                                  f"({ps.crc_text}): a value was edited; drop crc32 or "
                                  "correct it")
        return ps

    @classmethod
    def from_json(cls, text: str | bytes) -> "ParamSet":
        return cls.from_dict(_loads(text))

    @classmethod
    def from_document(cls, d: Any) -> "ParamSet":
        """A params document, or a result that carries one under ``params`` (the
        output of ``tuner design ... --json``)."""
        if isinstance(d, Mapping) and d.get("schema") != SCHEMA \
                and isinstance(d.get("params"), Mapping):
            return cls.from_dict(d["params"])
        return cls.from_dict(d)


def _loads(text: str | bytes) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"parameter set is not valid JSON: {err}") from err
