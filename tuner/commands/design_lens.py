"""``tuner design lens``: the automatic lens set as commissioning makes it.

The fastest LPP design (tau) that meets the margin constraints; where no tau of the LPP
family does (a suspended two-mass axis, a long computation delay), the lens structure
Kpz (z^2+bz z+cz)/((z-1)(z+az)) optimised directly for the largest integral gain that
meets them (``tuner.design.fixed_structure``, docs/robust-design.md). ``--family``
forces one of the two. The result carries the set as a ``servotwin.params/1`` document,
its margins and which family it came from.
"""
from __future__ import annotations

import argparse
from typing import Any

from tuner.commands._common import emit
from tuner.commands.design_common import (add_constraint_arguments, add_plant_arguments,
                                          constraints_from_args, design_params, load_plant,
                                          plant_info, robustness_entries, robustness_lines)

FAMILIES = ("auto", "lpp", "fixed-structure")


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("lens", help="the automatic lens set (LPP, or the "
                                           "margin-constrained fixed-structure fallback)")
    add_plant_arguments(p, "lens")
    p.add_argument("--family", choices=FAMILIES, default="auto",
                   help="auto (default): LPP when a tau meets the constraints, else the "
                        "fixed-structure optimisation; lpp or fixed-structure: only that")
    add_constraint_arguments(p)
    p.set_defaults(func=run)


def compute(model: Any, family: str, constraints: Any) -> dict[str, Any]:
    """Pure: the design result (feedback set, no feedforward for the fixed structure)."""
    from tuner.commissioning.design import design_lpp_pzc, fixed_structure_design
    from tuner.design.analysis import lens_controller
    from tuner.design.discrete import zoh
    from tuner.design.fixed_structure import optimise_lens
    from tuner.design.robustness import loop_robustness

    if family == "fixed-structure":
        d = fixed_structure_design(model, optimise_lens(model, constraints), constraints,
                                   "forced by --family fixed-structure")
    elif family == "lpp":
        from tuner.design.constrained import choose_lens_tau

        choose_lens_tau(model, constraints)           # raises ConstraintsNotMet
        d = design_lpp_pzc(model, constraints=constraints)
    else:
        d = design_lpp_pzc(model, constraints=constraints)
    p = dict(d.params)
    rob = loop_robustness(zoh(model), lens_controller(*(p[k] for k in (
        "Kpz", "az", "bz", "cz", "dz", "ez"))))
    r: dict[str, Any] = {"structure": "lpp", "family": "lpp" if d.info["rule"] == "margins"
                         else "fixed-structure", **p, "tau": d.info.get("tau"),
                         "rule": d.info["rule"], "automatic": d.info.get("automatic"),
                         "lpp_family": d.info.get("lpp_family"), "plant": plant_info(model)}
    r.update(robustness_entries(model, rob, constraints, d.info.get("warnings", [])))
    r["params"] = design_params(r, "lpp", f"lens-{r['family']}", model, tau=r["tau"])
    return r


def run(args: argparse.Namespace) -> int:
    model = load_plant(args)
    r = compute(model, args.family, constraints_from_args(args))
    emit(r, args.json, human)
    return 0


def human(r: dict[str, Any]) -> str:
    p = r["plant"]
    head = (f"lens set on {p['name']} (Ts = {p['Ts']:g} s, delay {p['delay_samples']} "
            f"samples): ")
    if r["family"] == "lpp":
        head += f"LPP, tau = {r['tau'] * 1e3:.4g} ms"
    else:
        a = r["automatic"]
        head += (f"fixed-structure optimisation ({a['shape']}; integral gain "
                 f"{a['integral_gain']:.4g} per sample)")
    lines = [head, f"  Kpz = {r['Kpz']:.6g}  az = {r['az']:.6g}  bz = {r['bz']:.6g}  "
                   f"cz = {r['cz']:.6g}  dz = {r['dz']:.6g}  ez = {r['ez']:.6g}"]
    if r.get("lpp_family") and r["family"] != "lpp":
        lines.append(f"  LPP family: {r['lpp_family']}")
    lines += [x for x in robustness_lines({k: v for k, v in r.items() if k != "automatic"})]
    return "\n".join(lines)
