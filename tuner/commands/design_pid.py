"""``tuner design pid``: 2DOF PID + PZC on Gp/(s(T0 s+1)) (Urakawa sec. 2 and 4).

Continuous (direct method, Eq. 3/4) by default; ``--digital`` designs the sec. 4.2
digital PID by LPP (trapezoidal integrator, backward-difference derivative, ``--ts``,
``--delay``). ``--zeros RE,IM`` puts the reference zeros at RE +/- j IM [rad/s]
(default: a double zero on the pole). ``--cancel-on PLANT`` closes the designed loop on
another catalog plant (the two-mass ``arm``), takes its least damped pole pair and
cancels it with alpha, beta (PZC). ``--plot``: a trapezoidal move on that plant (motor
and arm angle), multiple zeros vs PZC zeros (Figs. 17, 21).
"""
from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from protocol.catalog import get_model
from protocol.errors import ConfigError
from tuner.commands._common import emit
from tuner.commands.design_common import (add_constraint_arguments, add_plant_arguments,
                                          allow_negative_lists, constraints_from_args,
                                          design_params, fmt_c, fmt_list, load_plant,
                                          parse_pair, plant_info, robustness_entries,
                                          robustness_lines)

#: the move of the plots and the residual-vibration figure: 0.5 rad, 5 rad/s, 100 rad/s^2
MOVE = (0.5, 5.0, 100.0)
#: the paper's design pole, the default of the continuous direct method [rad/s]
PAPER_POLE = -200.0


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("pid", help="2DOF PID + PZC on Gp/(s(T0 s+1)): direct method "
                                          "or digital LPP (Urakawa sec. 2, 4)")
    add_plant_arguments(p, "arm-onemass")
    allow_negative_lists(p)
    p.add_argument("--pole", type=float, default=None,
                   help="triple closed-loop pole [rad/s] (default: -200 for the continuous "
                        "direct method; with --digital the automatic, margin-constrained "
                        "choice on the loop's plant)")
    p.add_argument("--zeros", default=None, metavar="RE,IM",
                   help="reference zeros RE +/- j IM [rad/s] (default: double zero on the "
                        "pole); write --zeros=-2.76,101.18 or --zeros -2.76,101.18")
    p.add_argument("--digital", action="store_true",
                   help="digital PID by LPP (sec. 4.2) instead of the continuous design")
    p.add_argument("--ts", type=float, default=None,
                   help="sample period [s] for --digital (default the plant's)")
    p.add_argument("--delay", type=int, default=None,
                   help="computation delay [samples] for --digital (default the plant's)")
    p.add_argument("--cancel-on", default=None, metavar="PLANT[:VARIANT]",
                   help="cancel the least damped closed-loop pair of the loop on this "
                        "catalog plant (e.g. arm, arm-exact)")
    add_constraint_arguments(p)
    p.set_defaults(func=run)


def onemass_params(model: Any) -> tuple[float, float]:
    """(Gp, T0) of a model Gp/(s(T0 s+1)).

    Raises
    ------
    ConfigError
        The model is not of that form.
    """
    num, den = model.tf(0)
    ok = den.size == 3 and num.size == 1 and abs(den[2]) <= 1e-12 * abs(den[1]) \
        and den[1] > 0 and num[0] > 0
    if not ok:
        raise ConfigError(f"the direct method needs a plant Gp/(s(T0 s+1)); plant "
                          f"{model.name!r} has num {num.tolist()} and den {den.tolist()} "
                          "(use arm-onemass or sec23, or --digital)")
    T0 = 1.0 / den[1]
    return float(num[0] * T0), float(T0)


def _other_plant(spec: str) -> Any:
    name, _, variant = spec.partition(":")
    return get_model(name, variant or None)


def compute(model: Any, pole: float | None, zeros: complex | None, digital: bool,
            Ts: float | None, delay: int | None, cancel_on: str | None,
            constraints: Any = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Pure: (JSON result, data for the plot). ``pole`` None: -200 rad/s for the
    continuous design, the automatic margin-constrained choice for the digital one."""
    from tuner.design import analysis as an
    from tuner.design.constrained import DEFAULT_CONSTRAINTS, choose_pid_pole, pid_warnings
    from tuner.design.direct import pid_triple_pole, with_zeros
    from tuner.design.discrete import zoh
    from tuner.design.lpp import design_digital_pid
    from tuner.design.robustness import continuous_pid_robustness, loop_robustness

    if pole is not None and (not isinstance(pole, float) or not math.isfinite(pole)
                             or pole == 0.0):
        raise ConfigError(f"--pole (={pole!r}) must be a finite non-zero number [rad/s]")
    c = constraints or DEFAULT_CONSTRAINTS
    other = _other_plant(cancel_on) if cancel_on else None
    how: dict[str, Any] = {"rule": "pole"}
    if pole is None and digital:
        dm = zoh(model, Ts, delay)
        timing = {"Ts": dm.Ts, "delay_samples": dm.delay}
        ch = choose_pid_pole((other or model).with_timing(**timing), c,
                             design_model=model.with_timing(**timing))
        pole = ch.value
        how = {"rule": "margins", "automatic": ch.as_dict()}
    elif pole is None:
        pole = PAPER_POLE
    out: dict[str, Any] = {"plant": plant_info(model), "digital": digital,
                           "pole": -abs(pole), **how}
    if digital:
        dp = design_digital_pid(model, pole, Ts, delay, zeros)
        base = dp
        T = dp.Ts
        gains = (dp.Kp, dp.Ki, dp.Kd)
        out.update({"Ts": dp.Ts, "delay_samples": dp.delay,
                    "assigned_poles": dp.assigned_poles,
                    "determined_poles": dp.determined_poles})
        osc = None
        if other is not None:
            plant_o = zoh(other, T, dp.delay)
            cl = an.closed_loop_poles(plant_o, an.pid_controller(*gains, dp.alpha, dp.beta,
                                                                 T))
            osc = an.oscillating_pair(cl, T)
            dp = design_digital_pid(model, pole, Ts, delay, osc)
            out["closed_loop_poles_on"] = {"plant": other.name, "variant": other.variant,
                                           "poles": cl}
        alpha, beta = dp.alpha, dp.beta
        out.update({"Kp": dp.Kp, "Ki": dp.Ki, "Kd": dp.Kd, "alpha": alpha, "beta": beta,
                    "zeros": dp.zeros, "zeros_s": np.log(dp.zeros.astype(complex)) / T})
        plant_m = zoh(other or model, T, dp.delay)
        rob = loop_robustness(plant_m, an.pid_controller(*gains, alpha, beta, T))
        multiple = (base.alpha, base.beta)
    else:
        Gp, T0 = onemass_params(model)
        d = pid_triple_pole(Gp, T0, pole)
        base_d = d
        if zeros is not None:
            d = with_zeros(d, zeros)
        osc = None
        if other is not None:
            cl = an.continuous_pid_poles(other, d.Kp, d.Ki, d.Kd)
            osc = an.oscillating_pair(cl)
            d = with_zeros(d, osc)
            out["closed_loop_poles_on"] = {"plant": other.name, "variant": other.variant,
                                           "poles": cl}
        gains = (d.Kp, d.Ki, d.Kd)
        alpha, beta = d.alpha, d.beta
        out.update({"Gp": Gp, "T0": T0, "Kp": d.Kp, "Ki": d.Ki, "Kd": d.Kd, "alpha": alpha,
                    "beta": beta, "zeros": d.zeros, "closed_loop_poles": d.poles})
        multiple = (base_d.alpha, base_d.beta)
        T = None
        rob = continuous_pid_robustness(other or model, *gains)
    out.update(robustness_entries(other or model, rob, c, pid_warnings(*gains)))
    if osc is not None:
        out["oscillating_pole"] = osc
    return out, {"gains": gains, "multiple": multiple, "pzc": (alpha, beta), "Ts": T,
                 "plant": other or model, "delay": out.get("delay_samples")}


def move_responses(data: dict[str, Any]) -> dict[str, Any]:
    """Pure: trapezoidal move (``MOVE``) of the loop with the multiple-zero and the PZC
    alpha/beta, on the plant of ``data`` (motor angle and, if present, arm angle)."""
    from tuner.design import analysis as an

    Kp, Ki, Kd = data["gains"]
    model = data["plant"]
    out: dict[str, Any] = {}
    res: Any
    for key, (a, b) in (("multiple", data["multiple"]), ("pzc", data["pzc"])):
        if data["Ts"] is not None:
            T = data["Ts"]
            r, _ = an.trapezoid(*MOVE, Ts=T, t_end=0.6)
            res = an.simulate_pid_loop(model, Kp, Ki, Kd, a, b, r, T, data["delay"])
        else:
            dt = 1e-4
            r, v = an.trapezoid(*MOVE, Ts=dt, t_end=0.6)
            res = an.simulate_continuous_pid(model, Kp, Ki, Kd, a, b, r, v, dt)
        out[key] = res
    return out


def residuals(resp: dict[str, Any]) -> dict[str, float]:
    """Peak-to-peak residual vibration of the last output after the move [rad]."""
    from tuner.design.analysis import residual_vibration

    L, v, a = MOVE
    t_move = 2 * v / a + (L - v * v / a) / v
    return {k: residual_vibration(r.t, r.y[-1], L, t_move + 0.02) for k, r in resp.items()}


def human(r: dict[str, Any]) -> str:
    kind = (f"digital (LPP, Ts = {r['Ts']:g} s, delay {r['delay_samples']})"
            if r["digital"] else "continuous (direct method)")
    lines = [f"2DOF PID on {r['plant']['name']}, {kind}, triple pole {r['pole']:g} rad/s"]
    if not r["digital"]:
        lines.append(f"  plant Gp = {r['Gp']:.4g}, T0 = {r['T0']:.4g} s")
    lines.append(f"  Kp = {r['Kp']:.4f}  Ki = {r['Ki']:.4f}  Kd = {r['Kd']:.6f}  "
                 f"alpha = {r['alpha']:.4f}  beta = {r['beta']:.4f}")
    if "oscillating_pole" in r:
        lines.append(f"  least damped pair on {r['closed_loop_poles_on']['plant']}: "
                     f"{fmt_c(r['oscillating_pole'], 2)} rad/s, cancelled by alpha, beta")
    if r["digital"]:
        lines.append(f"  zeros (z) {fmt_list(r['zeros'])} = s {fmt_list(r['zeros_s'], 2)}")
        lines.append(f"  determined poles {fmt_list(r['determined_poles'])}")
    else:
        lines.append(f"  reference zeros {fmt_list(r['zeros'], 2)} rad/s")
    if "residual_vibration" in r:
        rv = r["residual_vibration"]
        lines.append(f"  residual vibration after the move: multiple zeros "
                     f"{rv['multiple']:.3g} rad, PZC {rv['pzc']:.3g} rad")
    return "\n".join(lines + robustness_lines(r))


def plot(path: Any, resp: dict[str, Any], title: str) -> Any:
    from tuner.report.design_plots import plot_two_panels

    m, p = resp["multiple"], resp["pzc"]
    top = {"reference": m.r, "motor, multiple zeros": m.y[0], "motor, PZC": p.y[0]}
    if m.y.shape[0] > 1:
        bottom = {"arm, multiple zeros": m.y[-1], "arm, PZC": p.y[-1]}
        lab = "arm angle [rad]"
    else:
        bottom = {"error, multiple zeros": m.r - m.y[0], "error, PZC": p.r - p.y[0]}
        lab = "error [rad]"
    return plot_two_panels(path, m.t, top, bottom, "motor angle [rad]", lab, title)


def run(args: argparse.Namespace) -> int:
    if not args.digital and (args.ts is not None or args.delay is not None):
        raise ConfigError("--ts and --delay set the digital loop; add --digital (the "
                          "continuous direct method has no sample period)")
    if args.zeros is not None and args.cancel_on is not None:
        raise ConfigError(f"--zeros (={args.zeros!r}) and --cancel-on (={args.cancel_on!r}) "
                          "both choose the reference zeros; give one of them")
    constraints = constraints_from_args(args)
    model = load_plant(args)
    r, data = compute(model, args.pole, parse_pair("--zeros", args.zeros), args.digital,
                      args.ts, args.delay, args.cancel_on, constraints)
    # the continuous design's gains run on the drive's digital PID (its Ts, sec. 4.2)
    r["params"] = design_params(r, "pid", "pid-digital" if args.digital else "pid-direct",
                                model)
    if args.plot is not None:
        resp = move_responses(data)
        if resp["multiple"].y.shape[0] > 1:
            r["residual_vibration"] = residuals(resp)
        kind = "digital" if args.digital else "continuous"
        r["plot"] = str(plot(args.plot, resp, f"Trapezoidal move on {data['plant'].name}, "
                                              f"{kind} PID (Figs. 17/21)"))
    emit(r, args.json, human)
    return 0
