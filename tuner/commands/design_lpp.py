"""``tuner design lpp``: LPP design of the lens controller Kpz(z^2+bz z+cz)/((z-1)(z+az)).

``--tau`` gives one design (Table 1); ``--stability-bound`` the smallest stable tau
(Fig. 7); ``--plot`` the determined-pole locus over tau with the unit circle.
"""
from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from protocol.errors import ConfigError, DesignError
from tuner.commands._common import emit
from tuner.commands.design_common import (add_plant_arguments, design_params, fmt_list,
                                          load_plant, parse_gamma, plant_info)


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("lpp", help="limited pole placement of the lens controller "
                                          "(Urakawa Eqs. 6-14)")
    add_plant_arguments(p, "lens")
    p.add_argument("--tau", type=float, default=None,
                   help="CDM equivalent time constant [s] (default 0.006 unless "
                        "--stability-bound alone)")
    p.add_argument("--gamma", default=None, help="CDM stability indices (default 2.5,2,2)")
    p.add_argument("--stability-bound", action="store_true",
                   help="find the smallest tau with all determined poles inside --radius")
    p.add_argument("--radius", type=float, default=1.0,
                   help="radius for the stability bound, in (0, 1] (default 1)")
    p.set_defaults(func=run)


def lens_dict(d: Any) -> dict[str, Any]:
    """JSON view of a :class:`tuner.design.lpp.LensDesign`."""
    return {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz,
            "assigned_poles": d.assigned_poles, "determined_poles": d.determined_poles,
            "tau": d.tau, "s_poles": d.s_poles, "gamma": list(d.gamma), "Ts": d.Ts,
            "delay_samples": d.delay, "max_determined_radius": d.max_determined_radius,
            "stable": bool(d.max_determined_radius < 1.0)}


def bound_dict(b: Any) -> dict[str, Any]:
    return {"tau_bound": b.tau_bound, "radius": b.radius,
            "determined_poles_at_bound": b.determined_poles, "bracket": list(b.bracket),
            "iterations": b.iterations}


def compute(model: Any, tau: float | None, gamma: tuple[float, ...], bound: bool,
            radius: float) -> dict[str, Any]:
    """Pure: the design at ``tau`` and/or the stability bound."""
    from tuner.design.lpp import design_lens, lens_structure, stability_bound

    out: dict[str, Any] = {"plant": plant_info(model)}
    if bound:
        out.update(bound_dict(stability_bound(lens_structure(model, gamma), radius)))
    if tau is not None:
        out.update(lens_dict(design_lens(model, tau, gamma)))
    return out


def human(r: dict[str, Any]) -> str:
    lines = [f"LPP lens controller on {r['plant']['name']} (Ts = {r['plant']['Ts']:g} s, "
             f"delay {r['plant']['delay_samples']} samples)"]
    if "tau_bound" in r:
        lines.append(f"  stability bound tau* = {r['tau_bound'] * 1e3:.4f} ms (determined "
                     f"poles inside radius {r['radius']:g}; at the bound: "
                     f"{fmt_list(r['determined_poles_at_bound'])})")
    if "Kpz" in r:
        lines += [f"  tau = {r['tau'] * 1e3:g} ms, gamma = {r['gamma']}",
                  f"  Kpz = {r['Kpz']:.4f}  az = {r['az']:.4f}  bz = {r['bz']:.4f}  "
                  f"cz = {r['cz']:.4f}",
                  f"  continuous poles  {fmt_list(r['s_poles'], 1)} rad/s",
                  f"  assigned poles    {fmt_list(r['assigned_poles'])}",
                  f"  determined poles  {fmt_list(r['determined_poles'])}  (max |q| = "
                  f"{r['max_determined_radius']:.4f}, "
                  f"{'stable' if r['stable'] else 'UNSTABLE'})"]
    return "\n".join(lines)


def locus(model: Any, gamma: tuple[float, ...], tau_lo: float, tau_hi: float,
          n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Pure: determined poles over a log-spaced tau sweep, shape (n, n_q)."""
    from tuner.design.lpp import lens_structure

    st = lens_structure(model, gamma)
    taus = np.geomspace(tau_lo, tau_hi, n)
    return taus, np.array([st.design(t).determined_poles for t in taus])


def plot_locus(path: Any, model: Any, gamma: tuple[float, ...], tau: float | None,
               radius: float = 1.0) -> Any:
    from tuner.design.lpp import lens_structure, stability_bound
    from tuner.report.design_plots import plot_pole_locus

    st = lens_structure(model, gamma)
    try:
        tb: float | None = stability_bound(st, radius).tau_bound
    except DesignError:                      # no bound: sweep around tau instead
        tb = None
    ref = tb if tb is not None else (tau or 100.0 * model.Ts)
    hi = max(2.0 * (tau or ref), 2.5 * ref)
    taus, q = locus(model, gamma, 0.97 * ref if tb is not None else ref / 3.0, hi)
    marks = sorted({round(x, 9) for x in ([tau] if tau else []) + ([tb] if tb else [])
                    + [hi]})
    mq = np.array([st.design(t).determined_poles for t in marks])
    return plot_pole_locus(path, taus, q, marked_taus=marks, marked=mq, tau_bound=tb,
                           radius=radius,
                           title=f"Determined poles over tau, {model.name} (Fig. 7)")


def run(args: argparse.Namespace) -> int:
    if args.radius != 1.0 and not args.stability_bound:
        raise ConfigError(f"--radius (={args.radius!r}) applies to --stability-bound; add it")
    model = load_plant(args)
    gamma = parse_gamma(args.gamma)
    tau = args.tau if (args.tau is not None or args.stability_bound) else 0.006
    r = compute(model, tau, gamma, args.stability_bound, args.radius)
    if "Kpz" in r:                       # the loop without feedforward: dz = ez = 0
        r["params"] = design_params(r, "lpp", "lpp", model, tau, names={
            **{n: r[n] for n in ("Kpz", "az", "bz", "cz")}, "dz": 0.0, "ez": 0.0})
    if args.plot is not None:
        r["plot"] = str(plot_locus(args.plot, model, gamma, tau, args.radius))
    emit(r, args.json, human)
    return 0
