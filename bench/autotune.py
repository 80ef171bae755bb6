"""Autotuning on a seeded population of plants of our own, each emulated and commissioned
over CAN (python-can ``virtual`` bus, drive in-process) with the defaults.

    python bench/autotune.py [--n 120] [--seed 7] [--json]

The population (:func:`population`): second-order resonant plants (10-300 Hz, zeta
0.01-0.6), suspended two-mass plants with an anti-resonance, Ts 1e-4...1e-3 s, delay 0-4
samples, feedback noise and encoder quantisation at realistic levels, a declared model
off the true plant by a few percent, and a few deliberately hopeless plants (noise far
above the response; an unstable mode faster than the computation delay allows to
hold). Each drive starts
without a set: the tuner bootstraps from the declared model, identifies, designs,
verifies (noise floor, rest, measured loop margins) and accepts or refuses.

Printed: acceptance rate of the reasonable plants, the margins of every accepted set on
the TRUE plant (computed by ``loop_robustness`` on the true model, not on the model the
design used), the rejection reasons, the wall time per plant and its ratio to the
median of the population measured in the same run. Goals (issue): >= 95 % of the
reasonable plants accepted; every accepted set meets the constraints on the true plant;
no accepted unstable or non-minimum-phase-model design; every hopeless plant rejected
with a reason.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.plant import PlantModel  # noqa: E402

_chan = itertools.count()


@dataclass(frozen=True)
class Case:
    """One plant of the population."""

    name: str
    kind: str                  # resonant, two-mass, hopeless
    true: PlantModel
    declared: PlantModel
    noise_std: float
    encoder_resolution: float | None

    @property
    def hopeless(self) -> bool:
        return self.kind == "hopeless"


def _q(f: float, z: float) -> np.ndarray:
    w = 2 * math.pi * f
    return np.array([1 / w ** 2, 2 * z / w, 1.0])


def _model(name: str, num: np.ndarray, den: np.ndarray, Ts: float, d: int) -> PlantModel:
    return PlantModel(name=name, Ts=Ts, delay_samples=d, num=tuple(num / den[0]),
                      den=tuple(den / den[0]), input_unit="A", output_units=("um",),
                      output_names=("position",))


def population(n: int = 120, seed: int = 7) -> list[Case]:
    """``n`` plants, seeded: 3 of 5 resonant, 2 of 5 two-mass, every 25th hopeless."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        Ts = float(rng.choice([1e-4, 2e-4, 5e-4, 1e-3]))
        d = int(rng.integers(0, 5))
        K = float(10 ** rng.uniform(-0.3, 0.7))                 # 0.5 .. 5 um/A
        f_top = min(300.0, 0.08 / Ts)                           # modes well below Nyquist
        hopeless = i % 25 == 24
        kind = "hopeless" if hopeless else ("two-mass" if i % 5 in (1, 3) else "resonant")
        if kind == "resonant":
            f = float(10 ** rng.uniform(1.0, math.log10(f_top)))
            z = float(10 ** rng.uniform(-2.0, math.log10(0.6)))
            num, den = np.array([K]), _q(f, z)
        elif kind == "two-mass":
            f1 = float(10 ** rng.uniform(1.0, math.log10(max(11.0, f_top / 4))))
            fa = f1 * float(rng.uniform(2.0, 3.5))
            fr = fa * float(rng.uniform(1.3, 1.8))
            num = K * _q(fa, float(rng.uniform(0.01, 0.05)))
            den = np.polymul(_q(f1, float(rng.uniform(0.1, 0.3))),
                             _q(fr, float(rng.uniform(0.02, 0.06))))
        elif i % 50 == 24:                        # a mode at 0.45 Nyquist, long delay
            Ts, d = 1e-3, 4                       # (and, below, noise far above it)
            num, den = np.array([K]), _q(0.45 * 0.5 / Ts, 0.002)
        else:                                     # an unstable mode too fast for the
            Ts, d = 1e-3, 4                       # delay: p * delay = 1.2 (> 1: no
            p = 300.0                             # loop with margins exists)
            num, den = np.array([K]), np.array([1 / p ** 2, 0.0, -1.0])
        true = _model(f"{kind}-{i}", num, den, Ts, d)
        g = float(rng.uniform(0.9, 1.1))
        fs = float(rng.uniform(0.95, 1.05))
        # the declared model: gain and frequencies off by a few percent
        dnum = num * g * np.array([fs ** (2 * (len(num) - 1 - k)) for k in range(len(num))])
        dden = den * np.array([fs ** (2 * (len(den) - 1 - k)) for k in range(len(den))])
        declared = _model(f"{kind}-{i}-declared", dnum, dden, Ts, d)
        resp = 0.5 * K                                        # response to the excitation
        noise = float(resp * 10 ** rng.uniform(-4.0, -2.5))
        if hopeless and i % 50 == 24:
            noise = 30.0 * resp                               # noise far above the response
        enc = float(10 ** np.floor(np.log10(max(noise, 1e-6)))) if rng.uniform() < 0.5 \
            else None
        out.append(Case(true.name, kind, true, declared, noise, enc))
    return out


def true_robustness(case: Case, structure: str, params: dict[str, float]) -> Any:
    from tuner.commissioning.design import controller
    from tuner.design.discrete import zoh
    from tuner.design.robustness import loop_robustness

    return loop_robustness(zoh(case.true), controller(structure, params, case.true.Ts))


def run_case(case: Case, seed: int = 0) -> dict[str, Any]:
    """Emulate ``case`` (no set, declared model, noise) and commission it with the
    defaults over the virtual CAN bus; the outcome and the true-plant margins."""
    import can

    from drive_emulator.node.device import DriveNode, NodeConfig
    from drive_emulator.node.drive_port import servo_drive_factory
    from drive_emulator.node.runner import NodeRunner
    from drive_emulator.node.store import MemoryStore
    from drive_emulator.sim.drive import DriveConfig
    from protocol.bus import BusConfig
    from tuner.commissioning.options import CommissionOptions
    from tuner.design.constrained import DEFAULT_CONSTRAINTS
    from tuner.master.bus import close_network, open_network
    from tuner.master.commission import commission

    ratio = max(1, int(round(1e-2 / case.true.Ts)))
    cfg = DriveConfig(plant=case.true, nominal=case.declared, structure="lpp", params=None,
                      cycle_ratio=ratio, noise_std=case.noise_std,
                      encoder_resolution=case.encoder_resolution, seed=seed)
    node = DriveNode(NodeConfig(5, increments_per_unit=100.0), servo_drive_factory(cfg),
                     MemoryStore())
    channel = f"bench-autotune-{next(_chan)}"
    bus = can.Bus(interface="virtual", channel=channel)
    runner = NodeRunner(bus, [node]).start_thread()
    net = open_network(BusConfig("virtual", channel))
    t0 = time.perf_counter()
    try:
        res = commission(net, 5, CommissionOptions(model="identify", store=False))
    finally:
        wall = time.perf_counter() - t0
        close_network(net)
        runner.stop()
        bus.shutdown()
    out: dict[str, Any] = {"name": case.name, "kind": case.kind, "Ts": case.true.Ts,
                           "delay": case.true.delay_samples, "noise_std": case.noise_std,
                           "encoder": case.encoder_resolution, "status": res.status,
                           "reason": res.reason, "wall_s": wall}
    if res.accepted and res.design is not None:
        out["params"] = dict(res.design.params)
        rob = true_robustness(case, res.design.structure, dict(res.design.params))
        out["true"] = {"stable": rob.stable, "gm_db": rob.gain_margin_db,
                       "pm_deg": rob.phase_margin_deg, "ms": rob.ms,
                       "delay_margin": rob.delay_margin_samples}
        out["meets"] = not DEFAULT_CONSTRAINTS.violations(rob)
        out["true_violations"] = list(DEFAULT_CONSTRAINTS.violations(rob))
        zeros = res.fit.zeros if res.fit is not None else ()
        out["nmp_model"] = any(z.real > 0 for z in zeros)
        if res.loop_margins:
            out["measured"] = res.loop_margins["measured"]
    return out


def _reason_class(r: str) -> str:
    for key in ("quality gate", "measured gain margin", "measured phase margin",
                "measured Ms", "measured delay margin", "overshoot", "not at rest",
                "ConstraintsNotMet", "prediction", "Timeout", "settling"):
        if key in r:
            return key
    return r.split(":")[0][:60]


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r["kind"] != "hopeless"]
    hop = [r for r in rows if r["kind"] == "hopeless"]
    acc = [r for r in ok if r["status"] == "accepted"]
    rej: dict[str, int] = {}
    for r in rows:
        if r["status"] != "accepted":
            k = _reason_class(r["reason"])
            rej[k] = rej.get(k, 0) + 1
    walls = sorted(r["wall_s"] for r in rows)
    med = walls[len(walls) // 2] if walls else math.nan

    def q(key: str) -> list[float]:
        v = sorted(r["true"][key] for r in acc if "true" in r)
        return [v[0], v[len(v) // 2], v[-1]] if v else []

    return {"plants": len(rows), "reasonable": len(ok), "accepted": len(acc),
            "acceptance_rate": len(acc) / len(ok) if ok else math.nan,
            "accepted_meeting_constraints_on_true_plant":
                sum(1 for r in acc if r.get("meets")),
            "accepted_unstable_on_true_plant":
                sum(1 for r in acc if not r["true"]["stable"]),
            "accepted_nmp_models": sum(1 for r in acc if r.get("nmp_model")),
            "hopeless": len(hop),
            "hopeless_rejected_with_reason": sum(1 for r in hop if r["status"] != "accepted"
                                                 and r["reason"]),
            "true_gm_db_min_median_max": q("gm_db"), "true_pm_deg_min_median_max": q("pm_deg"),
            "true_ms_min_median_max": q("ms"),
            "true_delay_margin_min_median_max": q("delay_margin"),
            "rejections": rej, "wall_s_median": med,
            "wall_s_max_over_median": (walls[-1] / med) if walls else math.nan}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=120)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    for case in population(a.n, a.seed):
        r = run_case(case)
        rows.append(r)
        t = r.get("true")
        fig = (f"true GM {t['gm_db']:.1f} dB PM {t['pm_deg']:.0f} deg Ms {t['ms']:.2f} "
               f"DM {t['delay_margin']:.1f}{'' if r['meets'] else ' MISSES'}") if t else \
            r["reason"][:110]
        print(f"{r['name']:16s} Ts {r['Ts']:.0e} d {r['delay']} {r['status']:8s} "
              f"{r['wall_s']:6.1f} s  {fig}", flush=True)
    s = summary(rows)
    print(json.dumps(s, indent=1) if not a.json else json.dumps({"summary": s,
                                                                   "plants": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
