"""``tuner commission``: tune a drive on the bus, verify it, store it or roll back.

::

    tuner commission --node 5 [--loop position|velocity]
                     [--method lpp-pzc|pid-pzc|pfc-sac|velocity-pi] [--velocity-step V]
                     [--model declared|identify|FILE] [--tau S | --radius R] [--pole P]
                     [--min-gm DB] [--min-pm DEG] [--max-ms MS] [--min-delay-margin N]
                     [--interface udp_multicast --channel 239.74.163.12 --port 43114]
                     [--max-overshoot PCT] [--max-settling S] [--min-vibration-ratio X]
                     [--no-store] [--json] [--report DIR]

Progress goes to stderr, the result to stdout (``--json``: one JSON object). Exit
status 0 when accepted, 1 when rejected or failed (the previous set is active), 2 for
bad arguments.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from protocol.bus import INTERFACES, BusConfig
from protocol.errors import ConfigError
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT
from protocol.schemas import jsonable
from tuner.commands.design_common import add_constraint_arguments, check_tau_arg, \
    constraints_from_args


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", choices=INTERFACES, default="udp_multicast",
                   help="python-can interface (default udp_multicast)")
    p.add_argument("--channel", default=None,
                   help=f"multicast group / virtual channel / netdev ({DEFAULT_UDP_GROUP})")
    p.add_argument("--port", type=int, default=DEFAULT_UDP_PORT,
                   help=f"UDP port (default {DEFAULT_UDP_PORT})")


def bus_from_args(args: argparse.Namespace) -> BusConfig:
    ch = args.channel or (DEFAULT_UDP_GROUP if args.interface == "udp_multicast" else
                          "vcan0" if args.interface == "socketcan" else "servotwin")
    return BusConfig(interface=args.interface, channel=ch, port=args.port)


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("commission", help="identify, design, write, verify and "
                                                 "store (or roll back) a drive's tuning")
    p.add_argument("--node", type=int, required=True, help="node id (1-127)")
    p.add_argument("--loop", choices=("position", "velocity"), default="position",
                   help="the loop commissioned: position (0x2100, default) or velocity "
                        "(the PV / CSV loop's set 0x2110, velocity-pi, verified with a "
                        "velocity step)")
    p.add_argument("--method", choices=("lpp-pzc", "pid-pzc", "pfc-sac", "velocity-pi"),
                   default=None,
                   help="design method (default: from the drive's controller structure; "
                        "velocity-pi with --loop velocity)")
    p.add_argument("--model", default="declared",
                   help="declared (the drive's nominal model), identify, or a plant model "
                        "JSON file (servotwin.plant/1)")
    p.add_argument("--tau", type=float, default=None, help="LPP (or velocity loop) tau "
                   "[s], an override (default: the fastest tau meeting the margin "
                   "constraints)")
    p.add_argument("--velocity-step", type=float, default=None, metavar="V",
                   help="--loop velocity: the verification step [plant unit/s] (default "
                        "1, more when the noise floor needs it)")
    p.add_argument("--radius", type=float, default=None,
                   help="override: the smallest tau whose determined poles stay inside "
                        "this radius")
    p.add_argument("--pole", type=float, default=None,
                   help="PID triple pole [rad/s], an override (default: the fastest pole "
                        "meeting the margin constraints)")
    add_constraint_arguments(p)
    p.add_argument("--max-overshoot", type=float, default=None, help="verify: %% limit")
    p.add_argument("--max-settling", type=float, default=None, help="verify: [s] limit")
    p.add_argument("--min-vibration-ratio", type=float, default=None,
                   help="verify: old / new residual vibration at least this")
    p.add_argument("--max-prediction-error", type=float, default=None,
                   help="verify: relative RMS measured vs predicted (default 0.2)")
    p.add_argument("--ident-samples", type=int, default=8192,
                   help="identification record [samples] (default 8192)")
    p.add_argument("--torque-limit", type=float, default=None, metavar="LIMIT",
                   help="the amplifier's peak command [plant input unit]; the smaller of "
                        "it and the drive's 0x6072 x 0x6076 bounds the excitation and the "
                        "verify move (default: the drive's)")
    p.add_argument("--upload-rereads", type=int, default=3,
                   help="read a recorder capture whose CRC fails again up to N times "
                        "(0-10, default 3)")
    p.add_argument("--sac-amplitude", type=float, default=1.0,
                   help="pfc-sac: square wave amplitude [plant unit] (default 1)")
    p.add_argument("--sac-half-period", type=float, default=25.0,
                   help="pfc-sac: square wave half period [s] (default 25, Sec. 5.4)")
    p.add_argument("--sac-half-periods", type=int, default=2,
                   help="pfc-sac: half periods per run (default 2)")
    p.add_argument("--max-steady-state-error", type=float, default=0.05,
                   help="pfc-sac verify: |theta_1 - command| / amplitude (default 0.05)")
    p.add_argument("--hold", type=float, default=None, metavar="S",
                   help="a fixed hold after each run [s] instead of waiting until the axis "
                        "is measured at rest")
    p.add_argument("--rest-timeout", type=float, default=10.0, metavar="S",
                   help="simulated time to wait for the axis to come to rest (default 10)")
    p.add_argument("--no-loop-margins", action="store_true",
                   help="skip the measured loop margins (excitation with the loop closed)")
    p.add_argument("--no-store", action="store_true", help="do not store (0x1010) when "
                   "accepted")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the move with the previous set")
    add_bus_arguments(p)
    p.add_argument("--report", type=Path, default=None, help="write PNGs + summary.md here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def options_from_args(args: argparse.Namespace) -> Any:
    """The frozen CommissionOptions of the command line (ConfigError on bad values)."""
    from dataclasses import replace

    from protocol.plant import PlantModel
    from protocol.schemas import VerifyThresholds
    from tuner.commissioning.options import CommissionOptions, default_thresholds

    model: Any = args.model
    if model not in ("declared", "identify"):
        path = Path(model)
        try:
            model = PlantModel.from_json(path.read_text())
        except OSError as err:
            raise ConfigError(f"--model {args.model!r}: not 'declared', 'identify' or a "
                              f"readable plant model file ({err})") from err
    verify = None
    if any(v is not None for v in (args.max_overshoot, args.max_settling,
                                   args.min_vibration_ratio, args.max_prediction_error)):
        base = default_thresholds(args.method or ("velocity-pi" if args.loop == "velocity"
                                                  else "lpp-pzc"))
        kw = {}
        if args.max_overshoot is not None:
            kw["max_overshoot_pct"] = args.max_overshoot
        if args.max_settling is not None:
            kw["max_settling_s"] = args.max_settling
        if args.min_vibration_ratio is not None:
            kw["min_vibration_ratio"] = args.min_vibration_ratio
        if args.max_prediction_error is not None:
            kw["max_prediction_error"] = args.max_prediction_error
        verify = replace(base, **kw) if isinstance(base, VerifyThresholds) else None
    if args.tau is not None and args.radius is not None:
        raise ConfigError(f"--tau (={args.tau!r}) and --radius (={args.radius!r}) both "
                          "choose tau: give one of them")
    return CommissionOptions(method=args.method, loop=args.loop,
                             velocity_step=args.velocity_step,
                             model=model, tau=check_tau_arg(args.tau),
                             radius=args.radius, pole=args.pole,
                             constraints=constraints_from_args(args), verify=verify,
                             store=not args.no_store, baseline=not args.no_baseline,
                             ident_samples=args.ident_samples, hold_s=args.hold,
                             rest_timeout_s=args.rest_timeout,
                             loop_margins=not args.no_loop_margins,
                             upload_rereads=args.upload_rereads,
                             torque_limit=args.torque_limit,
                             sac_amplitude=args.sac_amplitude,
                             sac_half_period_s=args.sac_half_period,
                             sac_half_periods=args.sac_half_periods,
                             sac_max_steady_state_error=args.max_steady_state_error)


def human(d: dict[str, Any]) -> str:
    lines = [f"drive {d['node_id']}: {d['status'].upper()} - {d['reason']}"]
    des = d.get("design")
    if des:
        lines.append(f"  {des['method']} set: " + ", ".join(
            f"{k} = {v:.6g}" for k, v in des["params"].items()))
        if des.get("tau") is not None:
            lines.append(f"  tau = {des['tau'] * 1e3:.4f} ms ({des.get('rule', 'given')})")
        elif des.get("pole") is not None:
            lines.append(f"  pole = {des['pole']:.4g} rad/s ({des.get('rule', 'given')})")
        if des.get("margins"):
            from tuner.design.robustness import format_margins

            lines.append("  predicted margins: " + format_margins(des["margins"]))
        for w in des.get("warnings", []):
            lines.append(f"  warning: {w}")
    ident = d.get("identification")
    if ident:
        lines.append(f"  identified: resonances {[round(f, 2) for f in ident['resonances_hz']]}"
                     f" Hz, anti-resonances {[round(f, 2) for f in ident['antiresonances_hz']]}"
                     f" Hz, fit error {ident['fit_error']:.3g}")
    for key in ("before", "after"):
        m = d.get(key)
        if m:
            mm, pm = m["metrics"], m["predicted"]
            lines.append(f"  {key:6s}: overshoot {mm['overshoot_pct']:.3f} % (predicted "
                         f"{pm['overshoot_pct']:.3f}), settling {mm['settling_time'] * 1e3:.2f}"
                         f" ms, residual vibration {mm['residual_vibration']:.3g}, "
                         f"prediction error {m['prediction_error']:.2g}")
    vm = (des or {}).get("loop_margins")
    if vm:
        lines.append(f"  predicted velocity loop margins: gain {vm['gain_margin_db']:.2f} dB, "
                     f"phase {vm['phase_margin_deg']:.1f} deg, Ms {vm['ms']:.3f}, delay "
                     f"{vm['delay_margin_samples']:.2f} samples")
    def ms(v: Any) -> str:
        return f"{float(v) * 1e3:.2f} ms" if isinstance(v, (int, float)) else "never"

    for key in ("velocity_before", "velocity_after"):
        m = d.get(key)
        if m:
            lines.append(f"  {key[9:]:6s}: velocity step {m['step']:.4g}: overshoot "
                         f"{m['overshoot_pct']:.3f} % (predicted "
                         f"{m['predicted_overshoot_pct']:.3f}), settling "
                         f"{ms(m['settling_s'])} (predicted {ms(m['predicted_settling_s'])}), "
                         f"prediction error {m['prediction_error']:.2g}")
    ps = d.get("predicted_square")
    if ps:
        lines.append(f"  PFC fitting rate {ps.get('fit_percent', float('nan')):.2f} %, "
                     f"offset ratio Gp(0)/Ga(0) {ps['offset_ratio']:.4f}, predicted y_p/r "
                     f"{ps['steady_state_ratio']:.4f}")
    for key in ("square_before", "square_after"):
        m = d.get(key)
        if m:
            lines.append(f"  {key[7:]:6s}: vibratory u_p rms {m['vibratory_rms']:.4g} (band "
                         f"{m['w_band']:.3f} rad/s), max steady-state error "
                         f"{m['max_steady_state_error'] * 100:.2f} %")
    lm = d.get("loop_margins")
    if lm:
        lines.append("  loop margins          predicted  on the lines   measured")
        for k, label, fmt in (("gain_margin_db", "gain margin [dB]", ".2f"),
                              ("phase_margin_deg", "phase margin [deg]", ".1f"),
                              ("ms", "Ms", ".3f"),
                              ("delay_margin_samples", "delay margin [samples]", ".2f")):
            vals = [lm["predicted"].get(k), lm["predicted_on_lines"].get(k),
                    lm["measured"].get(k)]
            cells = ["-" if v is None else f"{float(v):{fmt}}" for v in vals]
            lines.append(f"  {label:22s}{cells[0]:>9s}{cells[1]:>15s}{cells[2]:>11s}")
        band = lm["measured"]["band_hz"]
        lines.append(f"  (measured with the loop closed, excitation at the controller output, "
                     f"{band[0]:.3g}-{band[1]:.4g} Hz)")
    for c in d.get("checks", []):
        lines.append(f"  [{'ok' if c['passed'] else 'FAIL'}] {c['text']}")
    for s in d.get("steps", []):
        lines.append(f"  step {s['name']:9s} {s['wall_s']:7.3f} s wall  {s['sim_s']:7.3f} s "
                     "simulated")
    a = d.get("active")
    if a:
        lines.append(f"  active set: id {a['set_id']} CRC {a['crc32']}"
                     f"{' (stored)' if d['stored'] else ''}")
    return "\n".join(lines)


class ProgressBar:
    """The long steps of a commissioning run as a rich progress bar on the terminal:
    the step, what it waits for, the fraction, and the simulated and wall time."""

    def __init__(self, node: int) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn

        self.node = node
        self.console = Console(stderr=True)
        self.bar = Progress(TextColumn("[bold]node {task.fields[node]}[/] {task.description}"),
                            BarColumn(), TaskProgressColumn(),
                            TextColumn("{task.fields[times]}"), console=self.console,
                            transient=True)
        self.bar.start()
        self.task = self.bar.add_task("", total=None, node=node, times="")

    def step(self, step: str, msg: str) -> None:
        if msg == "start":
            self.bar.update(self.task, description=step, total=None, completed=0, times="")
        else:
            self.console.print(f"[node {self.node}] {step}: {msg}")

    def update(self, step: str, what: str, detail: Any) -> None:
        times = f"{detail['sim_s']:.3f} s simulated, {detail['wall_s']:.1f} s wall"
        if detail.get("fraction") is None:
            self.bar.update(self.task, description=f"{step}: {what}", times=times)
        else:
            self.bar.update(self.task, description=f"{step}: {what}", total=detail["total"],
                            completed=detail["done"], times=times)

    def close(self) -> None:
        self.bar.stop()


def run(args: argparse.Namespace) -> int:
    from tuner.master.bus import close_network, open_network
    from tuner.master.commission import commission

    opts = options_from_args(args)
    cfg = bus_from_args(args)

    bar = ProgressBar(args.node) if not args.json and sys.stdout.isatty() else None

    def progress(step: str, msg: str) -> None:
        if bar is not None:
            bar.step(step, msg)
        else:
            print(f"[node {args.node}] {step}: {msg}", file=sys.stderr, flush=True)

    net = open_network(cfg)
    try:
        res = commission(net, args.node, opts, progress,
                         bar.update if bar is not None else None)
    finally:
        close_network(net)
        if bar is not None:
            bar.close()
    d = res.to_dict()
    if args.report is not None:
        from tuner.report.commission_report import write_report

        d["report"] = [str(p) for p in write_report(args.report, [res])]
    if args.json:
        print(json.dumps(jsonable(d)))
    else:
        print(human(jsonable(d)))
    return 0 if res.accepted else 1
