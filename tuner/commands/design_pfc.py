"""``tuner design pfc``: LMI design of a parallel feedforward compensator for SAC.

Plant: a catalog model (default ``paddle`` variant ``P2``, first output theta_1) or
``--plant-file``; desired model Gr of Eq. 44, initial PFC of Eq. 45 (``--b-lead`` sets
its b_{n-1}; the conventional method keeps it fixed), weight d = df0, the nine
frequencies of Step (0e).
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from protocol.catalog import get_model
from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from tuner.commands._common import emit
from tuner.commands.design_common import design_params


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("pfc", help="PFC for SAC by LMI frequency-response fitting "
                                          "(Tanemura-Chida)")
    p.add_argument("--plant", default="paddle", help="catalog plant (default paddle)")
    p.add_argument("--variant", default="P2", help="catalog variant (default P2)")
    p.add_argument("--plant-file", type=Path, help="plant model JSON instead of --plant")
    p.add_argument("--method", choices=("descriptor", "conventional"), default="descriptor")
    p.add_argument("--b-lead", type=float, default=None,
                   help="b_{n-1} of the initial PFC of Eq. 45 (default 20; the "
                        "conventional method keeps it fixed)")
    p.add_argument("--min-fit", type=float, default=None, metavar="PERCENT",
                   help="refuse a PFC whose fitting rate is below this [%%] (default 80)")
    p.add_argument("--iterations", type=int, default=200,
                   help="maximum Step-4 iterations (default 200)")
    p.add_argument("--shortcut", action="store_true",
                   help="return the closed-form least-squares point when it is feasible")
    p.add_argument("--compensate-offset", action="store_true",
                   help="scale the SAC reference by Ga(0)/Gp(0) so that y_p settles on the "
                        "command (the set's ref_scale)")
    p.add_argument("--plot", type=Path, help="write Bode plots and the J trajectory (PNG)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def result_dict(res: Any) -> dict[str, Any]:
    """The JSON view of a :class:`tuner.design.pfc.PFCResult`."""
    c = res.certificate
    return {
        "method": res.method, "num": list(res.num), "den": list(res.den),
        "fit_percent": res.fit_percent, "J": res.J, "J_history": list(res.J_history),
        "iterations": res.iterations, "seconds": res.seconds,
        "aspr": {"holds": c.holds, "relative_degree": c.relative_degree,
                 "leading_coefficient": c.leading_coefficient,
                 "max_zero_real": c.max_zero_real, "max_pole_real": c.max_pole_real,
                 "lmi_min_phase_max_eig": c.lmi_min_phase_max_eig,
                 "lmi_pfc_max_eig": c.lmi_pfc_max_eig, "p_min_eig": c.p_min_eig,
                 "ga_zeros": list(c.ga_zeros), "gf_poles": list(c.gf_poles)},
        "status": res.status, "message": res.message, "offset_ratio": res.offset_ratio,
        "solver": {"name": res.stats.solver, "solves": res.stats.n_solves,
                   "solve_seconds": res.stats.solve_seconds,
                   "setup_seconds": res.stats.setup_seconds,
                   "solver_iterations": res.stats.solver_iterations,
                   "newton_iterations": res.stats.newton_iterations},
    }


def _human(d: dict[str, Any]) -> str:
    num = " ".join(f"{v:.6g}" for v in d["num"])
    den = " ".join(f"{v:.6g}" for v in d["den"])
    return (f"PFC ({d['method']}, {d['status']}, {d['iterations']} iterations, "
            f"{d['seconds']:.3f} s)\n  num: {num}\n  den: {den}\n"
            f"  J = {d['J']:.6g}, fitting rate {d['fit_percent']:.2f} %\n"
            f"  ASPR certificate holds: {d['aspr']['holds']} (max Re zero "
            f"{d['aspr']['max_zero_real']:.4g}, max Re PFC pole "
            f"{d['aspr']['max_pole_real']:.4g})\n"
            f"  y_p settles at {d['offset_ratio']:.4f} y_m (Gp(0)/Ga(0)); SAC ref_scale "
            f"{d['sac']['ref_scale']:.4f}\n"
            "  margins: not applicable (the SAC law adapts its gains; the ASPR "
            "certificate makes every output-feedback gain stabilising)")


def run(args: argparse.Namespace) -> int:
    from tuner.design.pfc import (DEFAULT_MIN_FIT_PERCENT, PAPER_FREQS_HZ, PFCDesigner,
                                  fit_failure, paper_desired_model, paper_initial_pfc)

    if args.plant_file is not None:
        try:
            text = args.plant_file.read_text()
        except OSError as err:
            raise ConfigError(f"--plant-file {str(args.plant_file)!r}: {err}") from err
        model = PlantModel.from_json(text)
    else:
        model = get_model(args.plant, args.variant)
    gp = model.tf(0)
    gr = paper_desired_model()
    gf0 = paper_initial_pfc(20.0 if args.b_lead is None else args.b_lead)
    designer = PFCDesigner(args.method, max_iterations=args.iterations,
                           shortcut=args.shortcut)
    res = designer.design(gp[0], gp[1], gr[0], gr[1], gf0[0], gf0[1], d=gf0[1],
                          freqs_hz=PAPER_FREQS_HZ)
    failure = fit_failure(res, DEFAULT_MIN_FIT_PERCENT if args.min_fit is None
                          else args.min_fit, lead_given=args.b_lead is not None)
    if failure is not None:
        raise DesignError(failure)
    out = result_dict(res)
    # the SAC law is adaptive: no fixed loop gain, so no gain/phase/modulus margins; the
    # ASPR certificate is what makes every output-feedback gain stabilising
    out["margins"] = None
    from tuner.design.sac_design import offset_ref_scale, sac_parameter_set

    scale = offset_ref_scale(gp[0], gp[1], res.num, res.den) if args.compensate_offset else 1.0
    # the SAC set of Eqs. 49-52 around this PFC, as a drive stages it
    out["sac"] = sac_parameter_set(res.num, res.den, ref_scale=scale)
    out["params"] = design_params(out, "sac", "pfc-sac", model, names=out["sac"])
    if args.plot is not None:
        from tuner.report.pfc_plots import plot_pfc

        out["plot"] = str(plot_pfc(args.plot, gp, gr, [res], [res.method]))
    emit(out, args.json, _human)
    return 0
