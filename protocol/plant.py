"""`PlantModel`: a continuous-time plant as a transfer function or a state space.

A model carries what a design needs besides the dynamics: the sample period of the loop
that will run it, the computation delay of that loop in samples, and units. It
round-trips through JSON (``to_json`` / ``from_json``), which is also the format of a
user's ``--plant-file``::

    {"schema": "servotwin.plant/1", "name": "lens", "num": [380000.0],
     "den": [1.0, 188.5, 142122.3], "Ts": 1e-4, "delay_samples": 3,
     "input_unit": "A", "output_units": ["um"]}

A state-space model gives ``"A", "B", "C", "D"`` (nested lists) instead of num/den;
``C`` may have several rows (several outputs, the first is the feedback).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from protocol.errors import ModelError

SCHEMA = "servotwin.plant/1"

Matrix = tuple[tuple[float, ...], ...]


def _vector(name: str, value: Any) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ModelError(f"{name} (={value!r}) must be a list of numbers") from err
    if arr.ndim != 1 or arr.size == 0:
        raise ModelError(f"{name} (={value!r}) must be a non-empty list of numbers")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} (={value!r}) must contain finite numbers only")
    return tuple(float(x) for x in arr)


def _matrix(name: str, value: Any) -> Matrix:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ModelError(f"{name} (={value!r}) must be a matrix (list of rows)") from err
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.size == 0:
        raise ModelError(f"{name} must be a non-empty matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} must contain finite numbers only")
    return tuple(tuple(float(x) for x in row) for row in arr)


def _clean(c: np.ndarray, rel: float = 1e-11) -> np.ndarray:
    """Zero the round-off residue that ss2tf leaves (e.g. an integrator's s^0 term)."""
    c = np.asarray(c, dtype=float).copy()
    scale = np.max(np.abs(c)) if c.size else 0.0
    c[np.abs(c) < rel * scale] = 0.0
    return c


def _trim_leading_zeros(v: tuple[float, ...]) -> tuple[float, ...]:
    i = 0
    while i < len(v) - 1 and v[i] == 0.0:
        i += 1
    return v[i:]


@dataclass(frozen=True)
class PlantModel:
    """A continuous-time SISO plant (possibly with several measured outputs).

    Parameters
    ----------
    name : str
        Catalog name or a user's label.
    Ts : float
        Sample period of the digital loop that runs this plant [s].
    delay_samples : int
        Computation delay between controller output and plant input [samples].
    num, den : sequence of float, optional
        Transfer function coefficients, descending powers of s.
    A, B, C, D : matrices, optional
        State space (instead of num/den). ``B`` one column, ``C`` one row per output.
    input_unit : str
        Unit of the plant input (the torque/current command).
    output_units, output_names : sequence of str
        Per output; the first output is the feedback.
    variant : str
        Catalog variant ("" when none).
    params : mapping str -> float
        Physical parameters the model was built from (informational).
    description : str
        One line for humans.
    """

    name: str
    Ts: float
    delay_samples: int = 0
    num: tuple[float, ...] | None = None
    den: tuple[float, ...] | None = None
    A: Matrix | None = None
    B: Matrix | None = None
    C: Matrix | None = None
    D: Matrix | None = None
    input_unit: str = ""
    output_units: tuple[str, ...] = ("",)
    output_names: tuple[str, ...] = ("y",)
    variant: str = ""
    params: Mapping[str, float] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"name (={self.name!r}) must be a non-empty string")
        try:
            Ts = float(self.Ts)
        except (TypeError, ValueError) as err:
            raise ModelError(f"Ts (={self.Ts!r}) must be a number of seconds") from err
        if not math.isfinite(Ts) or Ts <= 0.0:
            raise ModelError(f"Ts (={self.Ts!r}) must be a finite sample period > 0 s")
        set_(self, "Ts", Ts)
        d: object = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)):
            if isinstance(d, float) and d.is_integer():
                set_(self, "delay_samples", int(self.delay_samples))
            else:
                raise ModelError(
                    f"delay_samples (={self.delay_samples!r}) must be an integer >= 0")
        if self.delay_samples < 0 or self.delay_samples > 1000:
            raise ModelError(f"delay_samples (={self.delay_samples!r}) must be in [0, 1000]")
        set_(self, "delay_samples", int(self.delay_samples))

        has_tf = self.num is not None or self.den is not None
        has_ss = any(m is not None for m in (self.A, self.B, self.C, self.D))
        if has_tf == has_ss:
            raise ModelError("a plant model needs either num/den or A/B/C/D, not both or neither")
        if has_tf:
            if self.num is None or self.den is None:
                raise ModelError("a transfer function needs both num and den")
            num = _trim_leading_zeros(_vector("num", self.num))
            den = _trim_leading_zeros(_vector("den", self.den))
            if den[0] == 0.0:
                raise ModelError(f"den (={list(self.den)!r}) must not be all zeros")
            if len(num) > len(den):
                raise ModelError(
                    f"num degree {len(num) - 1} exceeds den degree {len(den) - 1}: "
                    "the plant must be proper")
            set_(self, "num", num)
            set_(self, "den", den)
            n_out = 1
        else:
            if any(m is None for m in (self.A, self.B, self.C)):
                raise ModelError("a state space needs A, B and C (D defaults to 0)")
            A = _matrix("A", self.A)
            n = len(A)
            if any(len(r) != n for r in A):
                raise ModelError(f"A must be square, got {n}x{len(A[0])}")
            B = _matrix("B", np.asarray(self.B, dtype=float).reshape(-1, 1)
                        if np.asarray(self.B).ndim == 1 else self.B)
            if len(B) != n or len(B[0]) != 1:
                raise ModelError(f"B must be {n}x1 (one input), got {len(B)}x{len(B[0])}")
            C = _matrix("C", self.C)
            if len(C[0]) != n:
                raise ModelError(f"C must have {n} columns, got {len(C[0])}")
            n_out = len(C)
            D = _matrix("D", self.D if self.D is not None else np.zeros((n_out, 1)))
            if len(D) != n_out or len(D[0]) != 1:
                raise ModelError(f"D must be {n_out}x1, got {len(D)}x{len(D[0])}")
            for key, val in (("A", A), ("B", B), ("C", C), ("D", D)):
                set_(self, key, val)
        if not isinstance(self.input_unit, str):
            raise ModelError(f"input_unit (={self.input_unit!r}) must be a string")
        out_units = tuple(self.output_units) if not isinstance(self.output_units, str) \
            else (self.output_units,)
        for key, seq in (("output_units", out_units), ("output_names", self.output_names)):
            if not isinstance(seq, str) and not all(isinstance(x, str) for x in seq):
                raise ModelError(f"{key} (={list(seq)!r}) must be a list of strings")
        out_names = tuple(self.output_names) if not isinstance(self.output_names, str) \
            else (self.output_names,)
        if len(out_units) == 1 and n_out > 1:
            out_units = out_units * n_out
        if len(out_names) != n_out:
            if n_out == 1:
                out_names = out_names[:1] or ("y",)
            else:
                raise ModelError(f"output_names needs {n_out} names, got {list(out_names)}")
        if len(out_units) != n_out:
            raise ModelError(f"output_units needs {n_out} entries, got {list(out_units)}")
        set_(self, "output_units", out_units)
        set_(self, "output_names", out_names)
        params = {}
        for k, v in dict(self.params).items():
            try:
                fv = float(v)
            except (TypeError, ValueError) as err:
                raise ModelError(f"params[{k!r}] (={v!r}) must be a number") from err
            params[str(k)] = fv
        set_(self, "params", params)

    # ------------------------------------------------------------------ views
    @property
    def is_tf(self) -> bool:
        return self.num is not None

    @property
    def n_outputs(self) -> int:
        return len(self.output_names)

    def tf(self, output: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Continuous transfer function (num, den) of ``output``, den monic."""
        if not 0 <= output < self.n_outputs:
            raise ModelError(f"output (={output}) must be in [0, {self.n_outputs - 1}]")
        if self.is_tf:
            num = np.asarray(self.num, dtype=float)
            den = np.asarray(self.den, dtype=float)
        else:
            from scipy import signal

            A, B, C, D = self.ss()
            num2, den = signal.ss2tf(A, B, C[output:output + 1], D[output:output + 1])
            num = np.trim_zeros(_clean(num2[0]), "f")
            den = _clean(den)
        lead = den[0]
        return num / lead, den / lead

    def ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous state space (A, B, C, D); a TF is realised in controllable form."""
        if not self.is_tf:
            return (np.array(self.A), np.array(self.B), np.array(self.C), np.array(self.D))
        from scipy import signal

        A, B, C, D = signal.tf2ss(np.asarray(self.num), np.asarray(self.den))
        return A, B, C, D

    @property
    def integrating(self) -> bool:
        """The feedback output integrates the input: its transfer function has a pole
        at s = 0 that no zero cancels (an arm's motor angle; not the position of a
        spring-held lens). A velocity loop is closed only on such a plant."""
        num, den = self.tf(0)
        return bool(den[-1] == 0.0 and num.size and num[-1] != 0.0)

    @property
    def acceleration_per_input(self) -> float:
        """d^2 y / dt^2 per unit input at rest: the first Markov parameter C A B of the
        feedback when C B = 0 (a relative degree of at least two; 1 / inertia for a
        torque-driven axis), else NaN."""
        A, B, C, _ = self.ss()
        cb = float((C[:1] @ B)[0, 0])
        scale = float(np.max(np.abs(C[:1] @ A @ B))) if A.size else 0.0
        if abs(cb) > 1e-12 * max(1.0, scale):
            return math.nan
        return float((C[:1] @ A @ B)[0, 0])

    @property
    def order(self) -> int:
        if self.is_tf:
            assert self.den is not None
            return len(self.den) - 1
        assert self.A is not None
        return len(self.A)

    def with_timing(self, Ts: float | None = None, delay_samples: int | None = None
                    ) -> "PlantModel":
        """A copy with another sample period and/or delay."""
        d = self.to_dict()
        if Ts is not None:
            d["Ts"] = Ts
        if delay_samples is not None:
            d["delay_samples"] = delay_samples
        return PlantModel.from_dict(d)

    # ------------------------------------------------------------------- JSON
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": SCHEMA, "name": self.name, "variant": self.variant,
                             "Ts": self.Ts, "delay_samples": self.delay_samples}
        if self.is_tf:
            d["num"] = list(self.num)  # type: ignore[arg-type]
            d["den"] = list(self.den)  # type: ignore[arg-type]
        else:
            for key in ("A", "B", "C", "D"):
                d[key] = [list(r) for r in getattr(self, key)]
        d.update(input_unit=self.input_unit, output_units=list(self.output_units),
                 output_names=list(self.output_names), params=dict(self.params),
                 description=self.description)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlantModel":
        if not isinstance(d, Mapping):
            raise ModelError(f"a plant model must be a JSON object, got {type(d).__name__}")
        schema = d.get("schema", SCHEMA)
        if schema != SCHEMA:
            raise ModelError(f"schema (={schema!r}) must be {SCHEMA!r}")
        known = {"schema", "name", "variant", "Ts", "delay_samples", "num", "den", "A", "B",
                 "C", "D", "input_unit", "output_units", "output_names", "params",
                 "description"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ModelError(f"unknown plant model field(s) {unknown}; allowed: {sorted(known)}")
        for req in ("name", "Ts"):
            if req not in d:
                raise ModelError(f"plant model lacks the required field {req!r}")
        kwargs = {k: v for k, v in d.items() if k != "schema"}
        for key in ("output_units", "output_names"):
            if key in kwargs and not isinstance(kwargs[key], (list, tuple, str)):
                raise ModelError(f"{key} (={kwargs[key]!r}) must be a list of strings")
        if "params" in kwargs and not isinstance(kwargs["params"], Mapping):
            raise ModelError(f"params (={kwargs['params']!r}) must be an object")
        try:
            return cls(**kwargs)
        except TypeError as err:
            raise ModelError(f"malformed plant model: {err}") from err

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_json(cls, text: str | bytes) -> "PlantModel":
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ModelError(f"plant model is not valid JSON: {err}") from err
        return cls.from_dict(d)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PlantModel) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(self.to_json())

