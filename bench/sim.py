"""Benchmark: the drive emulator's servo loop against a hand-written scalar loop.

2 s of the lens loop at 10 kHz (200 000 samples; LPP tau = 6 ms with PZC feedforward,
3-sample delay, a reference step), run by ``ServoDrive.advance`` and by a minimal
pure-Python scalar loop of the same controller and plant, measured in the same run.
Also: 8 drives stepped together (bulk and in 1 kHz lockstep cycles), and the resident
memory of the process holding 8 drives with their recorder buffers.

Targets: >= 1 000 000 samples/s, >= 40 % of the hand-written loop's rate, RSS < 300 MB.

    .venv/bin/python bench/sim.py [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import psutil

from drive_emulator.plants import discretize_zoh, plant_model
from drive_emulator.sim import DriveConfig, ServoDrive
from protocol.catalog import get_model
from tuner.design.lpp import design_lens
from tuner.design.pzc import digital_pzc

N = 200_000
STEP = 100.0  # [um]


def lens_params() -> dict[str, float]:
    d = design_lens(get_model("lens"), 0.006)
    ff = digital_pzc(d)
    return dict(Kpz=d.Kpz, az=d.az, bz=d.bz, cz=d.cz, dz=ff.dz, ez=ff.ez)


def hand_loop(p: dict[str, float], n: int) -> tuple[float, np.ndarray]:
    """The same loop, written naively: scalars, a delay list, the difference equations."""
    pl = discretize_zoh(plant_model("lens"))
    (a00, a01), (a10, a11) = pl.Ad.tolist()
    b0, b1 = pl.Bd[:, 0].tolist()
    c0, c1 = pl.Cd[0].tolist()
    Kpz, az, bz, cz, dz, ez = (p[k] for k in ("Kpz", "az", "bz", "cz", "dz", "ez"))
    x0 = x1 = 0.0
    u1 = du1 = e1 = e2 = r1 = r2 = 0.0
    delay = [0.0, 0.0, 0.0]
    ys = []
    t0 = time.perf_counter()
    for _ in range(n):
        r = STEP
        y = c0 * x0 + c1 * x1
        e = r - y
        du = -az * du1 + Kpz * (e + bz * e1 + cz * e2) - Kpz * (dz * r + (ez - dz) * r1
                                                                - ez * r2)
        u = u1 + du
        u1, du1, e2, e1, r2, r1 = u, du, e1, e, r1, r
        delay.append(u)
        up = delay.pop(0)
        x0, x1 = a00 * x0 + a01 * x1 + b0 * up, a10 * x0 + a11 * x1 + b1 * up
        ys.append(y)
    dt = time.perf_counter() - t0
    return dt, np.array(ys)


def drive_run(p: dict[str, float], n: int, **cfg: object) -> tuple[float, float, np.ndarray]:
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=p, **cfg))
    d.enable()
    d.step(STEP)
    t0 = time.perf_counter()
    sig = d.advance(n)                      # cold: includes building the lifted loop
    cold = time.perf_counter() - t0
    warm = float("inf")
    for _ in range(3):
        d.step(0.0 if d.reference else STEP)
        t0 = time.perf_counter()
        d.advance(n)
        warm = min(warm, time.perf_counter() - t0)
    return cold, warm, sig["position"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    p = lens_params()
    proc = psutil.Process()
    rss0 = proc.memory_info().rss
    hand_t = min(hand_loop(p, N)[0] for _ in range(2))
    _, y_hand = hand_loop(p, N)
    cold, warm, y_drive = drive_run(p, N)
    agree = float(np.max(np.abs(y_hand - y_drive)) / STEP)
    _, exact, y_exact = drive_run(p, N, fast_path=False, torque_limit=1e3)
    _, real, _ = drive_run(p, N, torque_limit=40.0, encoder_resolution=1e-3, noise_std=1e-3)

    drives = []
    for i in range(8):
        d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=p, seed=i))
        d.recorder.configure(["reference", "position", "error", "command", "excitation",
                              "lens_position"], length=N, trigger="move")
        d.arm_recorder()
        d.enable()
        d.step(STEP)
        drives.append(d)
    t0 = time.perf_counter()
    for d in drives:
        d.advance(N)
    bulk8 = time.perf_counter() - t0
    cycles = 2000                            # 2 s of 1 kHz communication cycles
    for d in drives:
        d.step(0.0)
    t0 = time.perf_counter()
    for _ in range(cycles):
        for d in drives:
            d.advance_cycle()
    lock8 = time.perf_counter() - t0
    rss = proc.memory_info().rss
    res = {
        "samples": N,
        "drive_samples_per_s": N / warm,
        "drive_cold_samples_per_s": N / cold,
        "hand_samples_per_s": N / hand_t,
        "ratio_drive_to_hand": hand_t / warm,
        "exact_per_sample_samples_per_s": N / exact,
        "quantised_noisy_saturating_samples_per_s": N / real,
        "max_rel_difference_exact_vs_hand": float(np.max(np.abs(y_hand - y_exact)) / STEP),
        "max_rel_difference_drive_vs_hand": agree,
        "eight_drives_bulk_samples_per_s": 8 * N / bulk8,
        "eight_drives_lockstep_samples_per_s": 8 * cycles * 10 / lock8,
        "eight_drives_lockstep_realtime_factor": cycles * 1e-3 / lock8,
        "rss_mb_8_drives": rss / 2 ** 20,
        "rss_mb_before": rss0 / 2 ** 20,
        "recorder_mb_8_drives": sum(d.recorder.nbytes for d in drives) / 2 ** 20,
    }
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"lens loop, {N} samples at 10 kHz (2 s)")
        print(f"  ServoDrive.advance     {res['drive_samples_per_s']:>12,.0f} samples/s "
              f"(cold {res['drive_cold_samples_per_s']:,.0f})")
        print(f"  hand-written loop      {res['hand_samples_per_s']:>12,.0f} samples/s")
        print(f"  ratio drive / hand     {res['ratio_drive_to_hand']:>12.2f}   (target >= 0.4)")
        print(f"  max |y_drive - y_hand| / step = {agree:.2e}")
        print(f"  exact per-sample path  {res['exact_per_sample_samples_per_s']:>12,.0f} "
              f"samples/s (fast_path=False, saturation armed)")
        print(f"  + quantisation, noise  {res['quantised_noisy_saturating_samples_per_s']:>12,.0f}"
              " samples/s (encoder 1e-3 um, noise 1e-3 um, limit 40 A)")
        bulk = res["eight_drives_bulk_samples_per_s"]
        print(f"8 drives, bulk advance   {bulk:>12,.0f} samples/s")
        print(f"8 drives, 1 kHz lockstep {res['eight_drives_lockstep_samples_per_s']:>12,.0f} "
              f"samples/s ({res['eight_drives_lockstep_realtime_factor']:.1f}x real time)")
        print(f"RSS with 8 drives        {res['rss_mb_8_drives']:>12.1f} MB (recorders "
              f"{res['recorder_mb_8_drives']:.1f} MB, process after imports "
              f"{res['rss_mb_before']:.1f} MB; target < 300 MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
