"""Helpers shared by the CLI commands: JSON output of results."""
from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, is_dataclass
from typing import Any, Callable, TextIO

import numpy as np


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
        return [_num(obj.real), _num(obj.imag)]
    if isinstance(obj, (np.floating, float)):
        return _num(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _num(x: float) -> float | None | str:
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def emit(result: Any, as_json: bool, human: Callable[[Any], str] | None = None,
         stream: TextIO | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or through ``human`` for a terminal."""
    out = stream or sys.stdout
    if as_json or human is None:
        out.write(json.dumps(jsonable(result), indent=None if as_json else 2) + "\n")
    else:
        out.write(human(result).rstrip("\n") + "\n")
