"""Argument helpers shared by the ``tuner design lpp|pzc|pid|tustin`` commands.

No ``register`` here: this module adds no command of its own. It is the CLI edge: it
reads plant files and parses the few list-valued options; the design math is called
with plain values.
"""
from __future__ import annotations

import argparse
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from protocol.catalog import get_model
from protocol.errors import ConfigError
from protocol.plant import PlantModel
from tuner.design.cdm import DEFAULT_GAMMA

# "-2.76,101.18" looks like an option to argparse; let such values through.
_NEG_VALUE = re.compile(r"^-\d*\.?\d+([eE][-+]?\d+)?(,[-+]?\d*\.?\d+([eE][-+]?\d+)?)*$")


def allow_negative_lists(parser: argparse.ArgumentParser) -> None:
    """Let ``--zeros -2.76,101.18`` (a negative number list) be parsed as a value."""
    parser._negative_number_matcher = _NEG_VALUE  # type: ignore[attr-defined]


def add_plant_arguments(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--plant", default=default,
                   help=f"catalog plant name (default {default})")
    p.add_argument("--variant", default=None, help="catalog variant (e.g. arm: exact)")
    p.add_argument("--plant-file", type=Path, default=None,
                   help="plant model JSON (schema servotwin.plant/1) instead of --plant")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="write a PNG plot")


def load_plant(args: argparse.Namespace) -> PlantModel:
    """The plant named by ``--plant``/``--variant`` or read from ``--plant-file``.

    Raises
    ------
    ConfigError
        Unreadable file; ModelError (a ConfigError) for a malformed one;
        UnknownNameError for an unknown name.
    """
    if args.plant_file is not None:
        path: Path = args.plant_file
        try:
            text = path.read_text()
        except OSError as err:
            raise ConfigError(f"plant file {str(path)!r} cannot be read: "
                              f"{err.strerror or err}") from err
        return PlantModel.from_json(text)
    return get_model(args.plant, args.variant)


def parse_gamma(text: str | None) -> tuple[float, ...]:
    """``"2.5,2,2"`` -> (2.5, 2.0, 2.0); None -> the default."""
    if text is None:
        return DEFAULT_GAMMA
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError as err:
        raise ConfigError(f"--gamma (={text!r}) must be comma-separated numbers, e.g. "
                          "2.5,2,2") from err


def parse_pair(name: str, text: str | None) -> complex | None:
    """``"RE,IM"`` (or ``"RE"``) -> complex; the conjugate is implied."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError as err:
        raise ConfigError(f"{name} (={text!r}) must be RE,IM (e.g. -2.76,101.18)") from err
    if len(vals) not in (1, 2) or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{name} (={text!r}) must be RE,IM with finite numbers")
    return complex(vals[0], vals[1] if len(vals) == 2 else 0.0)


def plant_info(model: PlantModel) -> dict[str, Any]:
    return {"name": model.name, "variant": model.variant, "Ts": model.Ts,
            "delay_samples": model.delay_samples}


def metrics_dict(m: Any) -> dict[str, float]:
    return {"overshoot_pct": m.overshoot_pct, "settling_time": m.settling_time,
            "rise_time": m.rise_time, "peak": m.peak, "peak_time": m.peak_time}


def fmt_c(z: complex, digits: int = 4) -> str:
    z = complex(z)
    if z.imag == 0:
        return f"{z.real:.{digits}f}"
    return f"{z.real:.{digits}f}{'+' if z.imag >= 0 else '-'}{abs(z.imag):.{digits}f}j"


def fmt_list(zs: Any, digits: int = 4) -> str:
    return ", ".join(fmt_c(z, digits) for z in np.asarray(zs).ravel())


def design_params(result: dict[str, Any], structure: str, method: str, model: PlantModel,
                  tau: float | None = None, names: Any = None) -> dict[str, Any]:
    """The ``params`` object of a design result: the designed set as a
    ``servotwin.params/1`` document (what ``tuner write`` and ``drive-emulator
    --params`` take), values picked from ``result`` by the structure's names (or from
    ``names``, a mapping name -> value), with its provenance: method, plant, tau, the
    result's margins, the time it was made.
    """
    from protocol.paramset import ParamSet, Structure
    from tuner.commands._common import utc_now

    st = Structure.from_name(structure)
    values = names if names is not None else {n: result[n] for n in st.param_names}
    return ParamSet.from_mapping(st, values, {
        "method": method, "plant": plant_info(model), "tau": tau,
        "margins": result.get("margins"), "created": utc_now()}).to_dict()
