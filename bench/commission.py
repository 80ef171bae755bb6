"""Benchmark: wall time of the whole lens commissioning over CAN (identification
included) and of each step, with the simulated time each step covers (lockstep
speed-up = simulated / wall).

One ``drive-emulator`` process (lens, node 5, factory set LPP tau = 6 ms without
feedforward) on its own ``udp_multicast`` group, lockstep. Two runs per cycle length
(10 ms and 1 ms communication cycle): ``--model identify`` and, as the baseline
measured in the same run, ``--model declared`` (same drive, no identification).
Target on the project machine: the whole identify run under 15 s wall.

``--jobs N``: N lens drives (nodes 5, 6, ...) in one emulator process on one bus,
commissioned one after the other (the baseline) and then all at once on the one bus
clock: wall time of each and the ratio (at once / one by one), SYNCs sent.

    .venv/bin/python bench/commission.py
    .venv/bin/python bench/commission.py --jobs 3 [--model identify]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time

from protocol.launcher import EmulatorProcess
from protocol.bus import BusConfig
from protocol.catalog import get_model
from protocol.paramset import ParamSet
from tuner.master.bus import close_network, open_network
from tuner.commissioning.design import design_lpp_pzc
from tuner.commissioning.options import CommissionOptions
from tuner.master.commission import commission

GROUP = f"239.74.201.{1 + os.getpid() % 250}"
PORT = 45000 + os.getpid() % 4000
TARGET_S = 15.0


def run(cycle: str, model: str) -> tuple[object, float]:
    lens = design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params
    cfg = {"interface": "udp_multicast", "channel": GROUP, "port": PORT,
           "mode": "lockstep", "cycle": cycle,
           "nodes": [{"id": 5, "plant": "lens", "structure": "lpp",
                      "params": ParamSet.from_mapping("lpp", lens).to_dict()}]}
    with tempfile.TemporaryDirectory() as tmp, EmulatorProcess(config=cfg, workdir=tmp):
        net = open_network(BusConfig("udp_multicast", GROUP, PORT))
        try:
            t0 = time.perf_counter()
            res = commission(net, 5, CommissionOptions(model=model, store=False))
            wall = time.perf_counter() - t0
        finally:
            close_network(net)
    return res, wall


def jobs(n: int, model: str, cycle: str = "10ms") -> None:
    """N concurrent commissionings vs the same N one after the other (same run)."""
    lens = design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params
    ids = list(range(5, 5 + n))
    node = {"plant": "lens", "structure": "lpp",
            "params": ParamSet.from_mapping("lpp", lens).to_dict()}
    cfg = {"interface": "udp_multicast", "channel": GROUP, "port": PORT,
           "mode": "lockstep", "cycle": cycle, "nodes": [{"id": i, **node} for i in ids]}
    opts = CommissionOptions(model=model, store=False)
    walls: dict[str, float] = {}
    syncs: dict[str, int] = {}
    for how in ("one by one", "at once"):
        with tempfile.TemporaryDirectory() as tmp, EmulatorProcess(config=cfg, workdir=tmp):
            net = open_network(BusConfig("udp_multicast", GROUP, PORT))
            try:
                out: dict[int, object] = {}
                t0 = time.perf_counter()
                if how == "one by one":
                    for i in ids:
                        out[i] = commission(net, i, opts)
                else:
                    threads = [threading.Thread(
                        target=lambda i=i: out.__setitem__(i, commission(net, i, opts)))
                        for i in ids]
                    for t in threads:
                        t.start()
                    for t in threads:
                        t.join()
                walls[how] = time.perf_counter() - t0
                syncs[how] = net.clock.stats.sent
            finally:
                close_network(net)
        status = sorted({getattr(r, "status") for r in out.values()})
        print(f"{n} lens jobs ({model}, {cycle}) {how:>10}: {walls[how]:7.2f} s wall, "
              f"{syncs[how]:6d} SYNCs, status {status}")
    print(f"at once / one by one = {walls['at once'] / walls['one by one']:.2f} "
          f"(wall), {syncs['at once'] / syncs['one by one']:.2f} (SYNCs)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=0,
                    help="N concurrent jobs vs N sequential (only that line)")
    ap.add_argument("--model", default="declared", choices=("declared", "identify"))
    args = ap.parse_args()
    if args.jobs:
        if not 1 <= args.jobs <= 8:
            ap.error(f"--jobs (={args.jobs}) must be in [1, 8]")
        jobs(args.jobs, args.model)
        return
    for cycle in ("10ms", "1ms"):
        base, base_wall = run(cycle, "declared")
        res, wall = run(cycle, "identify")
        print(f"== lens, lockstep, {cycle} communication cycle ==")
        print(f"{'step':<10}{'wall [s]':>10}{'simulated [s]':>15}{'speed-up':>10}")
        for s in res.steps:
            sp = f"{s.sim_s / s.wall_s:10.2f}" if s.sim_s > 0 else f"{'-':>10}"
            print(f"{s.name:<10}{s.wall_s:10.3f}{s.sim_s:15.3f}{sp}")
            if s.name == "model":
                d = s.detail
                print(f"  excite+record {d['excite_record_wall_s']:.3f} s wall / "
                      f"{d['excite_record_sim_s']:.3f} s sim, upload {d['upload_bytes']} B "
                      f"in {d['upload_wall_s']:.3f} s "
                      f"({d['upload_bytes'] / d['upload_wall_s'] / 1e3:.0f} kB/s), "
                      f"FRF + fit {d['estimate_fit_wall_s']:.3f} s")
        sim = res.stats["simulated_s"]
        print(f"{'total':<10}{wall:10.3f}{sim:15.3f}{sim / wall:10.2f}   status "
              f"{res.status}, resonance {res.fit.resonances[0].f_hz:.3f} Hz, overshoot "
              f"{res.before.metrics.overshoot_pct:.2f} % -> "
              f"{res.after.metrics.overshoot_pct:.4f} %")
        print(f"baseline (declared model, same drive): {base_wall:.3f} s wall, "
              f"{base.stats['simulated_s']:.3f} s simulated; identify / declared = "
              f"{wall / base_wall:.2f}; identify run / {TARGET_S:g} s target = "
              f"{wall / TARGET_S:.2f}\n")


if __name__ == "__main__":
    main()
