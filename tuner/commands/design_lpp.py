"""``tuner design lpp``: LPP design of the lens controller Kpz(z^2+bz z+cz)/((z-1)(z+az)).

Without ``--tau`` the design is the automatic choice: the smallest tau that meets the
margin constraints (``--min-gm``, ``--min-pm``, ``--max-ms``, ``--min-delay-margin``) on
the plant and stays stable over its uncertainty set; ``--tau`` gives one design
(Table 1), ``--radius R`` the old rule (the smallest tau from which the determined poles
stay inside R); ``--stability-bound`` every stable (and, with ``--radius``, every
radius-feasible) interval of tau (Fig. 7); ``--plot`` the determined-pole locus over tau
with the unit circle. Every design carries its robustness figures (``margins``) and its
``warnings``.
"""
from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from protocol.errors import ConfigError, DesignError
from tuner.commands._common import emit
from tuner.commands.design_common import (add_constraint_arguments, add_plant_arguments,
                                          check_tau_arg, constraints_from_args,
                                          design_params, fmt_list, load_plant, parse_gamma,
                                          plant_info, robustness_entries, robustness_lines)


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("lpp", help="limited pole placement of the lens controller "
                                          "(Urakawa Eqs. 6-14)")
    add_plant_arguments(p, "lens")
    p.add_argument("--tau", type=float, default=None,
                   help="CDM equivalent time constant [s] (default: the automatic, "
                        "margin-constrained choice; none with --stability-bound alone)")
    p.add_argument("--gamma", default=None, help="CDM stability indices (default 2.5,2,2)")
    p.add_argument("--stability-bound", action="store_true",
                   help="every interval of tau with the determined poles inside the unit "
                        "circle (and inside --radius)")
    p.add_argument("--radius", type=float, default=None,
                   help="radius in (0, 1]: with --stability-bound the radius-feasible "
                        "intervals; alone, tau = the smallest tau from which every larger "
                        "one keeps the determined poles inside it (the pre-margin rule)")
    add_constraint_arguments(p)
    p.set_defaults(func=run)


def lens_dict(d: Any) -> dict[str, Any]:
    """JSON view of a :class:`tuner.design.lpp.LensDesign`."""
    return {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz,
            "assigned_poles": d.assigned_poles, "determined_poles": d.determined_poles,
            "tau": d.tau, "s_poles": d.s_poles, "gamma": list(d.gamma), "Ts": d.Ts,
            "delay_samples": d.delay, "max_determined_radius": d.max_determined_radius,
            "stable": bool(d.max_determined_radius < 1.0)}


def intervals_dict(iv: Any, key: str) -> dict[str, Any]:
    return {key: [list(x) for x in iv.intervals], f"{key}_text": iv.describe()}


def bound_dict(model: Any, gamma: tuple[float, ...], radius: float) -> dict[str, Any]:
    """The ``--stability-bound`` entries: every stable interval (``stable_intervals``),
    the radius-feasible ones for radius < 1 (``radius_intervals``), and ``tau_bound``
    for ``radius``: the smallest tau from which every larger examined tau is inside."""
    from tuner.design.lpp import lens_structure, tau_intervals

    st = lens_structure(model, gamma)
    stable = tau_intervals(st, 1.0)
    out: dict[str, Any] = {"radius": radius, "examined_tau": list(stable.examined),
                           "determined_pole_count": stable.n_determined}
    out.update(intervals_dict(stable, "stable_intervals"))
    iv = stable
    if radius != 1.0:
        iv = tau_intervals(st, radius)
        out.update(intervals_dict(iv, "radius_intervals"))
    tb = iv.tau_bound
    out["tau_bound"] = tb
    out["iterations"] = stable.evaluations + (iv.evaluations if iv is not stable else 0)
    if tb is not None:
        out["determined_poles_at_bound"] = st.design(tb).determined_poles
        out["bracket"] = [tb * (1 - 1e-9), tb]
    return out


def design_entries(model: Any, d: Any, constraints: Any) -> dict[str, Any]:
    """``lens_dict`` + robustness figures, constraint check and warnings of a design."""
    from tuner.design.analysis import lens_controller
    from tuner.design.discrete import zoh
    from tuner.design.lpp import lens_structure
    from tuner.design.robustness import loop_robustness

    st = lens_structure(model, tuple(d.gamma))
    rob = loop_robustness(zoh(model), lens_controller(d.Kpz, d.az, d.bz, d.cz))
    out = lens_dict(d)
    out.update(robustness_entries(model, rob, constraints, st.warnings(d)))
    return out


def choose_design(model: Any, tau: float | None, gamma: tuple[float, ...],
                  radius: float | None, constraints: Any) -> tuple[Any, dict[str, Any]]:
    """Pure: the lens design at ``tau``, by the ``radius`` rule, or the automatic
    margin-constrained choice; with the choice's record (``automatic`` / ``rule``)."""
    from tuner.design.constrained import choose_lens_tau
    from tuner.design.lpp import lens_structure, stability_bound

    st = lens_structure(model, gamma)
    if tau is not None:
        return st.design(tau), {"rule": "tau"}
    if radius is not None:
        b = stability_bound(st, radius)
        return st.design(b.tau_bound), {"rule": "radius", "tau_bound": b.tau_bound}
    ch = choose_lens_tau(model, constraints, gamma=gamma)
    return ch.design, {"rule": "margins", "automatic": ch.as_dict()}


def compute(model: Any, tau: float | None, gamma: tuple[float, ...], bound: bool,
            radius: float | None = None, constraints: Any = None,
            design: bool | None = None) -> dict[str, Any]:
    """Pure: the stability intervals (``bound``) and/or the design (at ``tau``, by the
    ``radius`` rule or automatic; by default a design unless ``bound`` alone)."""
    from tuner.design.constrained import DEFAULT_CONSTRAINTS

    c = constraints or DEFAULT_CONSTRAINTS
    out: dict[str, Any] = {"plant": plant_info(model)}
    if bound:
        out.update(bound_dict(model, gamma, 1.0 if radius is None else radius))
    want = design if design is not None else (tau is not None or not bound)
    if want:
        d, how = choose_design(model, tau, gamma, None if bound else radius, c)
        out.update(how)
        out.update(design_entries(model, d, c))
    return out


def human(r: dict[str, Any]) -> str:
    lines = [f"LPP lens controller on {r['plant']['name']} (Ts = {r['plant']['Ts']:g} s, "
             f"delay {r['plant']['delay_samples']} samples)"]
    if "stable_intervals" in r:
        lines.append(f"  stability: {r['stable_intervals_text']}")
        if "radius_intervals" in r:
            lines.append(f"  radius {r['radius']:g}: {r['radius_intervals_text']}")
        if r.get("tau_bound") is not None:
            lines.append(f"  stability bound tau* = {r['tau_bound'] * 1e3:.4f} ms (every "
                         f"larger examined tau keeps the determined poles inside radius "
                         f"{r['radius']:g}; at the bound: "
                         f"{fmt_list(r['determined_poles_at_bound'])})")
    if "Kpz" in r:
        how = {"margins": " (automatic: margin constraints)",
               "radius": " (the radius rule)"}.get(r.get("rule", ""), "")
        lines += [f"  tau = {r['tau'] * 1e3:.4g} ms{how}, gamma = {r['gamma']}",
                  f"  Kpz = {r['Kpz']:.4f}  az = {r['az']:.4f}  bz = {r['bz']:.4f}  "
                  f"cz = {r['cz']:.4f}",
                  f"  continuous poles  {fmt_list(r['s_poles'], 1)} rad/s",
                  f"  assigned poles    {fmt_list(r['assigned_poles'])}",
                  f"  determined poles  {fmt_list(r['determined_poles'])}  (max |q| = "
                  f"{r['max_determined_radius']:.4f}, "
                  f"{'stable' if r['stable'] else 'UNSTABLE'})"]
        lines += robustness_lines(r)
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
    if st.n_determined == 0:
        raise DesignError("no determined poles: every tau is stable, there is no locus "
                          "to plot")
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
    tau = check_tau_arg(args.tau)
    if tau is not None and args.radius is not None and not args.stability_bound:
        raise ConfigError(f"--tau (={tau!r}) and --radius (={args.radius!r}) both choose "
                          "tau; give one of them (or add --stability-bound)")
    constraints = constraints_from_args(args)
    model = load_plant(args)
    gamma = parse_gamma(args.gamma)
    r = compute(model, tau, gamma, args.stability_bound, args.radius, constraints)
    if "Kpz" in r:                       # the loop without feedforward: dz = ez = 0
        r["params"] = design_params(r, "lpp", "lpp", model, r["tau"], names={
            **{n: r[n] for n in ("Kpz", "az", "bz", "cz")}, "dz": 0.0, "ez": 0.0})
    if args.plot is not None:
        r["plot"] = str(plot_locus(args.plot, model, gamma, r.get("tau"),
                                   1.0 if args.radius is None else args.radius))
    emit(r, args.json, human)
    return 0
