"""Benchmark: wall time of the whole lens commissioning over CAN (identification
included) and of each step, with the simulated time each step covers (lockstep
speed-up = simulated / wall).

One ``drive-emulator`` process (lens, node 5, factory set LPP tau = 6 ms without
feedforward) on its own ``udp_multicast`` group, lockstep. Two runs per cycle length
(10 ms and 1 ms communication cycle): ``--model identify`` and, as the baseline
measured in the same run, ``--model declared`` (same drive, no identification).
Target on the project machine: the whole identify run under 15 s wall.

    .venv/bin/python bench/commission.py
"""
from __future__ import annotations

import os
import tempfile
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


def main() -> None:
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
