"""``tuner design tustin``: the sec. 3.4 baseline (continuous placement + Tustin).

Prints the continuous Fig. 12 parameters, their Tustin images (feedforward in both
conventions), the closed-loop poles the delay then produces, and step metrics of the
Tustin and the LPP set (both with feedforward). ``--plot``: Fig. 11.
"""
from __future__ import annotations

import argparse
from typing import Any

from tuner.commands._common import emit
from tuner.commands.design_common import (add_constraint_arguments, add_plant_arguments,
                                          check_tau_arg, constraints_from_args,
                                          design_params, fmt_list, load_plant, metrics_dict,
                                          parse_gamma, robustness_entries, robustness_lines)


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("tustin", help="continuous pole placement + Tustin transform "
                                             "baseline (Urakawa sec. 3.4)")
    add_plant_arguments(p, "lens")
    p.add_argument("--tau", type=float, default=0.006,
                   help="CDM equivalent time constant [s] (default 0.006)")
    p.add_argument("--gamma", default=None, help="CDM stability indices (default 2.5,2,2)")
    p.add_argument("--duration", type=float, default=0.05,
                   help="step response length [s] (default 0.05)")
    add_constraint_arguments(p)
    p.set_defaults(func=run)


def compute(model: Any, tau: float, gamma: tuple[float, ...], duration: float,
            constraints: Any = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Pure: (JSON result, responses for plotting); the margins are the Tustin loop's."""
    from tuner.design.analysis import lens_controller, simulate_lens_loop, step_metrics
    from tuner.design.constrained import DEFAULT_CONSTRAINTS
    from tuner.design.discrete import zoh
    from tuner.design.lpp import design_lens, lens_warnings
    from tuner.design.pzc import digital_pzc
    from tuner.design.robustness import loop_robustness
    from tuner.design.tustin import design_tustin

    t = design_tustin(model, tau, gamma)
    d = design_lens(model, tau, gamma)
    z = digital_pzc(d)
    rt = simulate_lens_loop(model, t.Kpz, t.az, t.bz, t.cz, t.dz, t.ez, duration=duration)
    rl = simulate_lens_loop(model, d.Kpz, d.az, d.bz, d.cz, z.dz, z.ez, duration=duration)
    out = {"plant": {"name": model.name, "variant": model.variant, "Ts": model.Ts,
                     "delay_samples": model.delay_samples},
           "Kp": t.Kp, "a": t.a, "b": t.b, "c": t.c, "d": t.d, "e": t.e,
           "s_poles": t.s_poles, "s_zeros": t.s_zeros, "Kpz": t.Kpz, "az": t.az,
           "bz": t.bz, "cz": t.cz, "dz": t.dz, "ez": t.ez, "dz_scaled": t.dz_scaled,
           "ez_scaled": t.ez_scaled, "z_zeros": t.z_zeros,
           "closed_loop_poles": t.closed_loop_poles, "assigned_poles": t.assigned_poles,
           "tau": t.tau,
           "step_tustin_with_ff": metrics_dict(step_metrics(rt.t, rt.y[0], 1.0)),
           "step_lpp_with_ff": metrics_dict(step_metrics(rl.t, rl.y[0], 1.0))}
    rob = loop_robustness(zoh(model), lens_controller(t.Kpz, t.az, t.bz, t.cz))
    out.update(robustness_entries(model, rob, constraints or DEFAULT_CONSTRAINTS,
                                  lens_warnings(t.Kpz, t.az)))
    return out, {"t": rt.t, "r": rt.r, "tustin": rt.y[0], "lpp": rl.y[0]}


def human(r: dict[str, Any]) -> str:
    a, b = r["step_tustin_with_ff"], r["step_lpp_with_ff"]
    return "\n".join([
        f"Tustin baseline on {r['plant']['name']}, tau = {r['tau'] * 1e3:g} ms",
        f"  continuous: Kp = {r['Kp']:.4f}  a = {r['a']:.1f}  b = {r['b']:.1f}  "
        f"c = {r['c']:.0f}  d = {r['d']:.4f}  e = {r['e']:.1f}",
        f"  Tustin:     Kpz = {r['Kpz']:.4f}  az = {r['az']:.4f}  bz = {r['bz']:.4f}  "
        f"cz = {r['cz']:.4f}",
        f"              dz = {r['dz']:.4f}  ez = {r['ez']:.4f} (normalised); "
        f"Kpz dz = {r['dz_scaled']:.4f}  Kpz ez = {r['ez_scaled']:.4f}",
        f"  closed-loop poles with the delay: {fmt_list(r['closed_loop_poles'])}",
        f"  (LPP would put them at {fmt_list(r['assigned_poles'])}; FF zeros "
        f"{fmt_list(r['z_zeros'])})",
        f"  step with FF: Tustin overshoot {a['overshoot_pct']:.3f} %, LPP "
        f"{b['overshoot_pct']:.3f} %"] + robustness_lines(r))


def run(args: argparse.Namespace) -> int:
    tau: float = args.tau                    # default 0.006: the paper's comparison
    check_tau_arg(tau)
    constraints = constraints_from_args(args)
    model = load_plant(args)
    r, resp = compute(model, tau, parse_gamma(args.gamma), args.duration, constraints)
    r["params"] = design_params(r, "lpp", "tustin", model, r["tau"])
    if args.plot is not None:
        from tuner.report.design_plots import plot_responses

        r["plot"] = str(plot_responses(
            args.plot, resp["t"], {"Tustin transform + FF": resp["tustin"],
                                   "LPP + FF": resp["lpp"]}, reference=resp["r"],
            title=f"Reference step: Tustin vs LPP, tau = {args.tau * 1e3:g} ms (Fig. 11)",
            ylabel="lens position [um]", styles={"Tustin transform + FF": "--"}))
    emit(r, args.json, human)
    return 0
