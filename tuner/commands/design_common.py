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
    parser._negative_number_matcher = _NEG_VALUE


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


_CONSTRAINT_FLAGS = (("min_gm_db", "--min-gm", "min_gm"), ("min_pm_deg", "--min-pm", "min_pm"),
                     ("max_ms", "--max-ms", "max_ms"),
                     ("min_delay_margin", "--min-delay-margin", "min_delay_margin"))


def add_constraint_arguments(p: argparse.ArgumentParser) -> None:
    """``--min-gm``, ``--min-pm``, ``--max-ms``, ``--min-delay-margin``: the margins the
    automatic choice must meet (and every design is checked against)."""
    from tuner.design.constrained import DEFAULT_CONSTRAINTS as D

    g = p.add_argument_group("margin constraints (the automatic choice is the fastest "
                             "design meeting them, stable over the model uncertainty)")
    g.add_argument("--min-gm", type=float, default=D.min_gm_db, metavar="DB",
                   help=f"minimum gain margin [dB] (default {D.min_gm_db:g})")
    g.add_argument("--min-pm", type=float, default=D.min_pm_deg, metavar="DEG",
                   help=f"minimum phase margin [deg] (default {D.min_pm_deg:g})")
    g.add_argument("--max-ms", type=float, default=D.max_ms, metavar="MS",
                   help=f"maximum peak sensitivity max|1/(1+L)| (default {D.max_ms:g})")
    g.add_argument("--min-delay-margin", type=float, default=D.min_delay_margin,
                   metavar="SAMPLES",
                   help=f"minimum delay margin [samples] (default {D.min_delay_margin:g})")


def constraints_from_args(args: argparse.Namespace) -> Any:
    """The :class:`tuner.design.constrained.MarginConstraints` of the flags.

    Raises
    ------
    ConfigError
        A flag out of its range (the message names the flag).
    """
    from tuner.design.constrained import MarginConstraints

    kw = {field: getattr(args, attr) for field, _, attr in _CONSTRAINT_FLAGS}
    try:
        return MarginConstraints(**kw)
    except ConfigError as err:
        msg = str(err)
        for field, flag, _ in _CONSTRAINT_FLAGS:
            msg = msg.replace(field, flag)
        raise ConfigError(msg) from err


def check_tau_arg(tau: float | None) -> float | None:
    """``--tau``: None or a finite value > 0 (one line naming it otherwise)."""
    if tau is None:
        return None
    if not math.isfinite(tau) or tau <= 0:
        raise ConfigError(f"--tau (={tau!r}) must be a finite equivalent time constant "
                          "> 0 s")
    return tau


def robustness_lines(r: dict[str, Any]) -> list[str]:
    """Human lines for the ``margins``, ``constraints``/``violations``, ``automatic``
    and ``warnings`` entries of a design result."""
    from tuner.design.robustness import format_margins

    lines = []
    m = r.get("margins")
    if isinstance(m, dict) and "ms" in m:
        unit = m.get("noise_gain_unit", "/").split("/", 1)
        lines.append(f"  margins: {format_margins(m, *unit)}")
    if "violations" in r:
        lines.append("  meets " + r["constraints_text"] if not r["violations"] else
                     "  misses the constraints: " + "; ".join(r["violations"]))
    a = r.get("automatic")
    if a:
        lines.append(f"  automatic choice: the fastest design meeting the constraints and "
                     f"stable over the uncertainty set ({a['evaluations']} candidates; "
                     f"worst member {a['worst_case']})")
    for w in r.get("warnings", []):
        lines.append(f"  WARNING: {w}")
    return lines


def robustness_entries(model: PlantModel, rob: Any, constraints: Any,
                       warnings: Any) -> dict[str, Any]:
    """The JSON entries every design result carries: ``margins`` (the full robustness
    figures), ``constraints``, ``violations`` and ``warnings``."""
    viol = list(constraints.violations(rob)) + list(warnings)
    m = rob.as_dict()
    m["noise_gain_unit"] = f"{model.input_unit}/{model.output_units[0]}"
    return {"margins": m, "constraints": constraints.as_dict(),
            "constraints_text": constraints.describe(), "violations": viol,
            "warnings": list(warnings)}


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
    from protocol.schemas import jsonable
    from tuner.commands._common import utc_now

    st = Structure.from_name(structure)
    values = names if names is not None else {n: result[n] for n in st.param_names}
    return ParamSet.from_mapping(st, values, {
        "method": method, "plant": plant_info(model), "tau": tau,
        "margins": jsonable(result.get("margins")), "created": utc_now()}).to_dict()
