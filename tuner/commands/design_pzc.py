"""``tuner design pzc``: LPP lens design plus the PZC feedforward (Eqs. 15-17).

Prints the LPP parameters, dz/ez in both conventions (normalised Eq. 16/17 and the
Kpz-scaled values the paper prints), the zeros placed, and the step metrics of the
designed discrete loop (ZOH plant, delay line, controller) with and without the
feedforward. ``--plot``: both step responses (Fig. 9).
"""
from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from tuner.commands._common import emit
from tuner.commands.design_common import (add_constraint_arguments, add_plant_arguments,
                                          allow_negative_lists, check_tau_arg,
                                          constraints_from_args, design_params, fmt_list,
                                          load_plant, metrics_dict, parse_gamma, parse_pair)
from tuner.commands.design_lpp import choose_design, design_entries
from tuner.commands.design_lpp import human as lpp_human


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("pzc", help="LPP lens design + pole zero cancellation "
                                          "feedforward (Urakawa Eqs. 15-17)")
    add_plant_arguments(p, "lens")
    allow_negative_lists(p)
    p.add_argument("--tau", type=float, default=None,
                   help="CDM equivalent time constant [s] (default: the automatic, "
                        "margin-constrained choice)")
    p.add_argument("--gamma", default=None, help="CDM stability indices (default 2.5,2,2)")
    p.add_argument("--zeros", default=None, metavar="RE,IM",
                   help="z-plane zero pair RE +/- j IM (default: cancel the oscillatory "
                        "assigned pair)")
    p.add_argument("--duration", type=float, default=0.05,
                   help="step response length [s] (default 0.05)")
    add_constraint_arguments(p)
    p.set_defaults(func=run)


def compute(model: Any, tau: float | None, gamma: tuple[float, ...], zeros: complex | None,
            duration: float, constraints: Any = None
            ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Pure: (JSON result, responses for plotting); ``tau`` None: the automatic,
    margin-constrained choice."""
    from protocol.errors import ConfigError
    from tuner.design.analysis import simulate_lens_loop, step_metrics
    from tuner.design.constrained import DEFAULT_CONSTRAINTS
    from tuner.design.pzc import digital_pzc, reference_zeros

    if not np.isfinite(duration) or not 0 < duration <= 100.0:
        raise ConfigError(f"--duration (={duration!r}) must be in (0, 100] s")
    c = constraints or DEFAULT_CONSTRAINTS
    d, how = choose_design(model, tau, gamma, None, c)
    z = digital_pzc(d, zeros)
    no_ff = simulate_lens_loop(model, d.Kpz, d.az, d.bz, d.cz, duration=duration)
    ff = simulate_lens_loop(model, d.Kpz, d.az, d.bz, d.cz, z.dz, z.ez, duration=duration)
    out: dict[str, Any] = {"plant": {"name": model.name, "variant": model.variant,
                                     "Ts": model.Ts, "delay_samples": model.delay_samples}}
    out.update(how)
    out.update(design_entries(model, d, c))
    out.update({"dz": z.dz, "ez": z.ez, "dz_scaled": z.dz_scaled, "ez_scaled": z.ez_scaled,
                "zeros": z.zeros, "zeros_without_ff": reference_zeros(d.bz, d.cz),
                "step_without_ff": metrics_dict(step_metrics(no_ff.t, no_ff.y[0], 1.0)),
                "step_with_ff": metrics_dict(step_metrics(ff.t, ff.y[0], 1.0))})
    return out, {"t": no_ff.t, "r": no_ff.r, "without_ff": no_ff.y[0], "with_ff": ff.y[0]}


def human(r: dict[str, Any]) -> str:
    a, b = r["step_without_ff"], r["step_with_ff"]
    zs = [complex(*x) if isinstance(x, (list, tuple)) else x for x in r["zeros"]]
    return "\n".join([
        lpp_human(r),
        f"  PZC zeros {fmt_list(zs)}: dz = {r['dz']:.4f}, ez = {r['ez']:.4f} (Eq. 16/17); "
        f"Kpz dz = {r['dz_scaled']:.4f}, Kpz ez = {r['ez_scaled']:.4f}",
        f"  zeros without feedforward: {fmt_list(r['zeros_without_ff'])}",
        f"  step without FF: overshoot {a['overshoot_pct']:.2f} %, settling (2 %) "
        f"{a['settling_time'] * 1e3:.2f} ms, rise {a['rise_time'] * 1e3:.2f} ms",
        f"  step with FF:    overshoot {b['overshoot_pct']:.3f} %, settling (2 %) "
        f"{b['settling_time'] * 1e3:.2f} ms, rise {b['rise_time'] * 1e3:.2f} ms"])


def plot(path: Any, resp: dict[str, Any], title: str) -> Any:
    from tuner.report.design_plots import plot_responses

    return plot_responses(path, resp["t"], {"without feedforward": resp["without_ff"],
                                            "with feedforward (PZC)": resp["with_ff"]},
                          reference=resp["r"], title=title, ylabel="lens position [um]",
                          styles={"without feedforward": "--"})


def run(args: argparse.Namespace) -> int:
    tau = check_tau_arg(args.tau)
    constraints = constraints_from_args(args)
    model = load_plant(args)
    r, resp = compute(model, tau, parse_gamma(args.gamma),
                      parse_pair("--zeros", args.zeros), args.duration, constraints)
    r["params"] = design_params(r, "lpp", "pzc", model, r["tau"])
    if args.plot is not None:
        r["plot"] = str(plot(args.plot, resp, f"Reference step, tau = {r['tau'] * 1e3:.4g} "
                                              "ms (Fig. 9)"))
    emit(r, args.json, human)
    return 0


