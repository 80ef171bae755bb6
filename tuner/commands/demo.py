"""``tuner demo``: the main job of ``make demo``.

1. Commissioning over CAN: starts ONE ``drive-emulator`` process with a lens drive
   (node 5, LPP structure, factory set = LPP at tau = 6 ms without feedforward) and an
   arm drive (node 6, 2DOF PID, factory set = the sec. 4.2 PID with the double zero on
   the pole) on the default ``udp_multicast`` channel in lockstep mode, commissions the
   lens with ``--model identify`` (LPP + PZC) and the arm with its declared model
   (PID + PZC), prints the before / after step metrics side by side, writes the report
   (``node*_*.png``, ``commission.json``) and stops the emulator.
   ``index.html`` draws every PNG's plot again in a browser, opened from disk
   (:mod:`tuner.console.html_report`).
2. The design-only summary (lens LPP/PZC at tau = 6 ms and its stability bound, the
   Tustin baseline, the arm's continuous and digital PID + PZC): PNGs and
   ``result.json``; ``summary.md`` holds both parts.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from protocol.catalog import get_model
from protocol.schemas import jsonable
from tuner.commands.design_common import fmt_c, fmt_list

TAU = 0.006          # the paper's tau for Figs. 8-11 [s]
ARM_POLE = -200.0    # the paper's sec. 4 design pole [rad/s]


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("demo", help="run the demo: commission a lens and an arm "
                                           "drive over CAN, plus the design summary")
    p.add_argument("--report", type=Path, default=Path("out/demo"),
                   help="report directory (default out/demo)")
    p.add_argument("--arm", default="arm", help="two-mass arm plant for PZC (default arm; "
                                                "arm-exact is the exact-fit variant)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--design-only", action="store_true",
                   help="only the design summary (no drive emulator, no bus)")
    p.add_argument("--port", type=int, default=None,
                   help="UDP port of the bus (default: the project's fixed port)")
    p.set_defaults(func=run)


def compute(arm_name: str = "arm") -> tuple[dict[str, Any], dict[str, Any]]:
    """Pure: the demo's results and the curves to plot."""
    from tuner.commands import design_lpp, design_pid, design_pzc, design_tustin
    from tuner.design.cdm import DEFAULT_GAMMA

    lens = get_model("lens")
    lpp = design_lpp.compute(lens, TAU, DEFAULT_GAMMA, True, 1.0)
    pzc, pzc_resp = design_pzc.compute(lens, TAU, DEFAULT_GAMMA, None, 0.05)
    tus, tus_resp = design_tustin.compute(lens, TAU, DEFAULT_GAMMA, 0.05)
    one = get_model("arm-onemass")
    cont, cont_data = design_pid.compute(one, ARM_POLE, None, False, None, None, arm_name)
    dig, dig_data = design_pid.compute(one, ARM_POLE, None, True, None, None, arm_name)
    cont_resp = design_pid.move_responses(cont_data)
    dig_resp = design_pid.move_responses(dig_data)
    cont["residual_vibration"] = design_pid.residuals(cont_resp)
    dig["residual_vibration"] = design_pid.residuals(dig_resp)
    result = {"schema": "servotwin.demo.design/1", "lens_lpp": lpp,
              "lens_pzc": {k: pzc[k] for k in ("dz", "ez", "dz_scaled", "ez_scaled", "zeros",
                                               "zeros_without_ff", "step_without_ff",
                                               "step_with_ff", "margins")},
              "lens_tustin": tus, "arm_pid_continuous": cont, "arm_pid_digital": dig}
    curves = {"pzc": pzc_resp, "tustin": tus_resp, "cont": cont_resp, "dig": dig_resp,
              "cont_data": cont_data, "dig_data": dig_data}
    return result, curves


def summary(r: dict[str, Any]) -> str:
    L, P, T = r["lens_lpp"], r["lens_pzc"], r["lens_tustin"]
    C, D = r["arm_pid_continuous"], r["arm_pid_digital"]
    a, b = P["step_without_ff"], P["step_with_ff"]
    osc_c = C.get("oscillating_pole")
    osc_d = D.get("oscillating_pole")
    return "\n".join([
        "# servotwin design demo",
        "",
        "## Lens (60 Hz spring-mass, 10 kHz, 3 samples delay): LPP + PZC",
        f"- tau = {L['tau'] * 1e3:g} ms: Kpz = {L['Kpz']:.4f}, az = {L['az']:.4f}, "
        f"bz = {L['bz']:.4f}, cz = {L['cz']:.4f}",
        f"- assigned poles {fmt_list(L['assigned_poles'])}",
        f"- determined poles {fmt_list(L['determined_poles'])} "
        f"(max |q| = {L['max_determined_radius']:.4f})",
        f"- stability bound tau* = {L['tau_bound'] * 1e3:.4f} ms",
        f"- PZC: dz = {P['dz']:.4f}, ez = {P['ez']:.4f} (Eq. 16/17); Kpz dz = "
        f"{P['dz_scaled']:.4f}, Kpz ez = {P['ez_scaled']:.4f}",
        f"- step without FF: overshoot {a['overshoot_pct']:.2f} %, settling "
        f"{a['settling_time'] * 1e3:.2f} ms; with FF: overshoot {b['overshoot_pct']:.3f} %, "
        f"settling {b['settling_time'] * 1e3:.2f} ms",
        f"- margins: gain {P['margins']['gain_margin_db']:.2f} dB, phase "
        f"{P['margins']['phase_margin_deg']:.1f} deg",
        "",
        "## Lens: Tustin baseline (sec. 3.4)",
        f"- continuous Kp = {T['Kp']:.4f}, a = {T['a']:.1f}, b = {T['b']:.1f}, "
        f"c = {T['c']:.0f}, d = {T['d']:.4f}, e = {T['e']:.1f}",
        f"- Tustin Kpz = {T['Kpz']:.4f}, az = {T['az']:.4f}, bz = {T['bz']:.4f}, "
        f"cz = {T['cz']:.4f}, Kpz dz = {T['dz_scaled']:.4f}, Kpz ez = {T['ez_scaled']:.4f}",
        f"- closed-loop poles with the delay {fmt_list(T['closed_loop_poles'])}",
        f"- step with FF: Tustin overshoot {T['step_tustin_with_ff']['overshoot_pct']:.3f} "
        f"%, LPP {T['step_lpp_with_ff']['overshoot_pct']:.3f} %",
        "",
        "## Robot arm: 2DOF PID + PZC (triple pole -200 rad/s)",
        f"- continuous (Gp = {C['Gp']:g}, T0 = {C['T0']:g}): Kp = {C['Kp']:.1f}, "
        f"Ki = {C['Ki']:.2f}, Kd = {C['Kd']:.5f}; PZC on "
        f"{C['closed_loop_poles_on']['plant']} pair "
        f"{fmt_c(osc_c, 2) if osc_c is not None else '-'}: alpha = {C['alpha']:.4f}, "
        f"beta = {C['beta']:.4f}; residual vibration {C['residual_vibration']['multiple']:.3g}"
        f" -> {C['residual_vibration']['pzc']:.3g} rad",
        f"- digital (LPP, Ts = {D['Ts']:g} s, delay {D['delay_samples']}): "
        f"Kp = {D['Kp']:.1f}, Ki = {D['Ki']:.2f}, Kd = {D['Kd']:.5f}; PZC pair "
        f"{fmt_c(osc_d, 2) if osc_d is not None else '-'}: alpha = {D['alpha']:.4f}, "
        f"beta = {D['beta']:.4f}; residual vibration {D['residual_vibration']['multiple']:.3g}"
        f" -> {D['residual_vibration']['pzc']:.3g} rad; margins "
        f"{D['margins']['gain_margin_db']:.2f} dB / {D['margins']['phase_margin_deg']:.1f} "
        "deg",
    ])


def write_report(out: Path, result: dict[str, Any], curves: dict[str, Any]) -> list[str]:
    """I/O: PNGs, summary.md and result.json into ``out``; returns the file names."""
    from tuner.commands import design_lpp, design_pid, design_pzc
    from tuner.design.cdm import DEFAULT_GAMMA
    from tuner.report.design_plots import plot_pole_zero, plot_responses

    out.mkdir(parents=True, exist_ok=True)
    lens = get_model("lens")
    files = []
    design_lpp.plot_locus(out / "lens_locus.png", lens, DEFAULT_GAMMA, TAU)
    files.append("lens_locus.png")
    design_pzc.plot(out / "lens_step_pzc.png", curves["pzc"],
                    "Lens reference step with and without feedforward (Fig. 9)")
    files.append("lens_step_pzc.png")
    tr = curves["tustin"]
    plot_responses(out / "lens_tustin_vs_lpp.png", tr["t"],
                   {"Tustin transform + FF": tr["tustin"], "LPP + FF": tr["lpp"]},
                   reference=tr["r"], title="Lens step: Tustin vs LPP (Fig. 11)",
                   ylabel="lens position [um]", styles={"Tustin transform + FF": "--"})
    files.append("lens_tustin_vs_lpp.png")
    L, T = result["lens_lpp"], result["lens_tustin"]
    plot_pole_zero(out / "lens_poles_zeros.png",
                   {"LPP": np.array(L["assigned_poles"]),
                    "Tustin + delay": np.array(T["closed_loop_poles"])},
                   {"PZC": np.array(result["lens_pzc"]["zeros"]),
                    "no FF": np.array(result["lens_pzc"]["zeros_without_ff"])},
                   title="Lens: dominant poles and reference zeros",
                   zoom=(0.93, 1.0, -0.09, 0.09))
    files.append("lens_poles_zeros.png")
    design_pid.plot(out / "arm_continuous.png", curves["cont"],
                    "Arm trapezoidal move, continuous PID (Fig. 17)")
    design_pid.plot(out / "arm_digital.png", curves["dig"],
                    "Arm trapezoidal move, digital PID by LPP (Fig. 21)")
    files += ["arm_continuous.png", "arm_digital.png"]
    md = summary(result) + "\n\n## Plots\n" + "\n".join(f"![{f}]({f})" for f in files) + "\n"
    (out / "summary.md").write_text(md)
    (out / "result.json").write_text(json.dumps(jsonable(result), indent=2) + "\n")
    return files + ["summary.md", "result.json"]


LENS_NODE, ARM_NODE = 5, 6


def factory_sets() -> tuple[dict[str, float], dict[str, float]]:
    """Pure: the drives' factory sets (the 'before'): lens LPP at tau = 6 ms without
    feedforward, arm sec. 4.2 PID (triple pole -200 rad/s, double zero on the pole)."""
    from tuner.commissioning.design import design_lpp_pzc, design_pid_pzc

    lens = design_lpp_pzc(get_model("lens"), tau=TAU, pzc=False).params
    arm = design_pid_pzc(get_model("arm"), ARM_POLE, pzc=False).params
    return dict(lens), dict(arm)


def commissioning(port: int | None = None, progress: Any = None) -> list[Any]:
    """I/O: one emulator process with both drives, commission both, stop it."""
    import tempfile

    from protocol.bus import BusConfig
    from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT
    from tuner.master.bus import close_network, open_network
    from protocol.paramset import ParamSet
    from tuner.commissioning.options import CommissionOptions
    from tuner.master.commission import commission
    from protocol.launcher import EmulatorProcess

    lens, arm = factory_sets()
    port = port or DEFAULT_UDP_PORT
    cfg = {"interface": "udp_multicast", "channel": DEFAULT_UDP_GROUP, "port": port,
           "mode": "lockstep", "cycle": "10ms",
           "nodes": [{"id": LENS_NODE, "plant": "lens", "structure": "lpp",
                      "store": "lens.json", "params": ParamSet.from_mapping("lpp", lens).to_dict()},
                     {"id": ARM_NODE, "plant": "arm", "structure": "pid",
                      "store": "arm.json", "params": ParamSet.from_mapping("pid", arm).to_dict()}]}
    with tempfile.TemporaryDirectory(prefix="servotwin-demo-") as tmp:
        with EmulatorProcess(config=cfg, workdir=tmp):
            net = open_network(BusConfig("udp_multicast", DEFAULT_UDP_GROUP, port))
            try:
                r1 = commission(net, LENS_NODE, CommissionOptions(model="identify"),
                                progress)
                # the paper's pole for Fig. 21 (the automatic pole meeting the default
                # margins on the arm is slower and cancels less of the vibration); its
                # GM of 5.8 dB is below the default constraint, so the measured-margin
                # acceptance is off for this reproduction
                r2 = commission(net, ARM_NODE, CommissionOptions(
                    model="declared", pole=ARM_POLE, loop_margins=False), progress)
            finally:
                close_network(net)
    return [r1, r2]


def side_by_side(results: list[Any]) -> str:
    """Before / after table of the commissioned drives."""
    rows = [f"{'drive':<16}{'':>9}{'overshoot %':>13}{'settling ms':>13}"
            f"{'resid. vib.':>13}{'pred. overshoot %':>19}"]
    for r in results:
        name = f"{r.node_id} ({r.method})"
        for m in (r.before, r.after):
            if m is None:
                continue
            rows.append(f"{name:<16}{m.label:>9}{m.metrics.overshoot_pct:>13.3f}"
                        f"{m.metrics.settling_time * 1e3:>13.2f}"
                        f"{m.metrics.residual_vibration:>13.3g}"
                        f"{m.predicted_metrics.overshoot_pct:>19.3f}")
            name = ""
        rows.append(f"{'':<16}{'status':>9}  {r.status}: {r.reason}")
        if r.before is not None and r.after is not None and r.after.y_last is not None:
            rv = r.before.metrics.residual_vibration / max(
                r.after.metrics.residual_vibration, 1e-300)
            rows.append(f"{'':<16}{'':>9}  residual vibration of the arm angle {rv:.1f}x "
                        "smaller")
    return "\n".join(rows)


def run(args: argparse.Namespace) -> int:
    import sys

    from tuner.console.html_report import write_html
    from tuner.report.figures import collect

    result, curves = compute(args.arm)
    with collect() as figures:               # every PNG's data, for index.html
        files = write_report(args.report, result, curves)
        out: dict[str, Any] = dict(result)
        if not args.design_only:
            from tuner.report.commission_report import write_report as write_commission

            def progress(step: str, msg: str) -> None:
                if not args.json:
                    print(f"  {step}: {msg}", file=sys.stderr, flush=True)

            results = commissioning(args.port, progress)
            # one summary.md: the commissioning report first, the design summary after
            design_md = (args.report / "summary.md").read_text()
            cfiles = write_commission(args.report, results, extra_md=design_md)
            files += [p.name for p in cfiles if p.name != "summary.md"]
            out["commissioning"] = [r.to_dict() for r in results]
    # the commissioning figures first, as in summary.md
    figures.sort(key=lambda f: not str(f["png"]).startswith("node"))
    write_html(args.report / "index.html", figures, "demo report")
    files.append("index.html")
    if args.json:
        print(json.dumps(jsonable(out)))
    else:
        print(summary(result).replace("# ", "").replace("#", ""))
        if not args.design_only:
            print("\n== commissioning over CAN (one drive-emulator process, lockstep) ==")
            print(side_by_side(results))
        print(f"\nreport: {args.report}/ ({', '.join(files)})")
    if args.design_only:
        return 0
    return 0 if all(r.accepted for r in results) else 1
