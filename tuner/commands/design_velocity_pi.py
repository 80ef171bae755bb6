"""``tuner design velocity-pi``: the drive's velocity loop (PV, CSV) on Gp/(s(T0 s+1)).

Ki = 1 / T0 puts the PI zero on the velocity pole, Kp = T0 / (Gp tau) the closed-loop
pole at -1 / tau (``tuner.design.velocity_pi``, docs/velocity-loop.md). The result gives
the digital loop's poles on the ZOH plant with the computation delay and, with
``--plot``, its velocity step response. The set goes to the drive's velocity loop
objects 0x2110 (staged), 0x2112 (commit).
"""
from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from tuner.commands._common import emit
from tuner.commands.design_common import (add_plant_arguments, design_params, fmt_list,
                                          load_plant, plant_info)
from tuner.design.velocity_pi import design_velocity_pi, velocity_step


def register(subparsers: Any, group: str) -> None:
    if group != "design":
        return
    p = subparsers.add_parser("velocity-pi", help="the drive's velocity loop (PV, CSV): "
                                                  "PI by pole placement on Gp/(s(T0 s+1))")
    add_plant_arguments(p, "arm-onemass")
    p.add_argument("--tau", type=float, default=0.01,
                   help="closed-loop velocity time constant [s] (default 0.01)")
    p.add_argument("--ts", type=float, default=None,
                   help="sample period [s] (default the plant's)")
    p.add_argument("--delay", type=int, default=None,
                   help="computation delay [samples] (default the plant's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    model = load_plant(args)
    d = design_velocity_pi(model, args.tau, args.ts, args.delay)
    r: dict[str, Any] = {"structure": "velocity-pi", "Kp": d.Kp, "Ki": d.Ki, "tau": d.tau,
                         "Ts": d.Ts, "delay": d.delay, "plant": plant_info(model),
                         "poles": [complex(z) for z in d.poles], "max_pole": d.max_pole,
                         "stable": d.max_pole < 1.0}
    n = int(np.ceil(8 * d.tau / d.Ts)) + 1
    t, v = velocity_step(model, d.Kp, d.Ki, n, d.Ts, d.delay)
    k90 = np.flatnonzero(v >= 0.9)
    r["rise_90"] = float(t[k90[0]]) if k90.size else None
    r["overshoot"] = float(max(0.0, v.max() - 1.0))
    r["params"] = design_params(r, "velocity-pi", "velocity-pi-pole", model, tau=d.tau)
    if args.plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.step(t * 1e3, v, where="post", label="velocity / demand")
        ax.axhline(1.0 - np.exp(-1.0), ls=":", c="grey", label="1 - 1/e")
        ax.axvline(d.tau * 1e3, ls=":", c="grey")
        ax.set_xlabel("t [ms]")
        ax.set_title(f"velocity-pi on {model.name}: tau {d.tau * 1e3:g} ms, Kp {d.Kp:.4g}, "
                     f"Ki {d.Ki:.4g}")
        ax.legend()
        ax.grid(True)
        fig.tight_layout()
        fig.savefig(args.plot)
        plt.close(fig)
        r["plot"] = str(args.plot)
    emit(r, args.json, _human)
    return 0


def _human(r: dict[str, Any]) -> str:
    rise = "-" if r["rise_90"] is None else f"{r['rise_90'] * 1e3:.2f} ms"
    return "\n".join([
        f"velocity-pi on {r['plant']['name']}: Kp = {r['Kp']:.6g}, Ki = {r['Ki']:.6g} 1/s "
        f"(tau {r['tau'] * 1e3:g} ms)",
        f"digital loop (Ts {r['Ts'] * 1e6:g} us, delay {r['delay']}): poles "
        f"{fmt_list(r['poles'])}, max |z| = {r['max_pole']:.4f}",
        f"step: 90 % at {rise}, overshoot {r['overshoot'] * 100:.1f} %",
        "commit it to the drive's velocity loop: 0x2110 (staged), 0x2112 (commit)"])
