"""Benchmark: one LPP lens design (tau -> poles -> parameters), the tau-interval search,
the robustness figures of one loop and one margin-constrained automatic design.

Each figure is printed next to a baseline measured in the same run: a plain
``numpy.linalg.solve`` of the 8x8 system of Eq. 11. Targets on the project machine: one
design < 1 ms (Eq. 11 is solved in v = (z - 1)/(Ts/tau), built per tau, for its
conditioning: docs/robust-design.md), one interval search < 200 ms, one constrained
design < 1 s.

    .venv/bin/python bench/design.py
"""
from __future__ import annotations

import time

import numpy as np

from protocol.catalog import get_model
from tuner.design import analysis as an
from tuner.design.constrained import choose_lens_tau, choose_pid_pole
from tuner.design.lpp import lens_structure, stability_bound
from tuner.design.robustness import loop_robustness


def best_of(f, n: int, repeat: int = 7) -> float:
    """Best mean time of ``n`` calls over ``repeat`` rounds [s]."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def main() -> None:
    st = lens_structure(get_model("lens"))
    st.design(0.006)                                    # warm caches
    P = np.poly(st.assigned(0.006)[1]).real
    E, psi = st.lpp.matrices(P)
    Et = np.ascontiguousarray(E.T)
    t_solve = best_of(lambda: np.linalg.solve(Et, psi), 20000)
    t_design = best_of(lambda: st.design(0.006), 5000)
    t_radius = best_of(lambda: st.determined_radius(0.006), 5000)
    t_bound = best_of(lambda: stability_bound(st), 5, 3)
    b = stability_bound(st)
    d = st.design(0.006)
    ctrl = an.lens_controller(d.Kpz, d.az, d.bz, d.cz)
    t_rob = best_of(lambda: loop_robustness(st.plant, ctrl), 20, 3)
    lens, arm = get_model("lens"), get_model("arm")
    choose_lens_tau(lens)                               # warm the uncertainty set
    choose_pid_pole(arm)
    t_auto = best_of(lambda: choose_lens_tau(lens), 3, 3)
    t_pid = best_of(lambda: choose_pid_pole(arm), 2, 2)
    ch = choose_lens_tau(lens)
    print(f"numpy.linalg.solve 8x8 (baseline)   {t_solve * 1e6:9.1f} us")
    print(f"one LPP design (tau -> parameters)  {t_design * 1e6:9.1f} us   "
          f"{t_design / t_solve:6.1f} x baseline   target < 1 ms")
    print(f"  determined-pole radius only       {t_radius * 1e6:9.1f} us   "
          f"{t_radius / t_solve:6.1f} x baseline")
    print(f"tau-interval search (stability)     {t_bound * 1e3:9.3f} ms   "
          f"{t_bound / t_solve:6.0f} x baseline   target < 200 ms   "
          f"({b.iterations} radius evaluations, tau* = {b.tau_bound * 1e3:.4f} ms)")
    print(f"robustness figures of one loop      {t_rob * 1e3:9.3f} ms   "
          f"{t_rob / t_solve:6.0f} x baseline")
    print(f"constrained automatic tau (lens)    {t_auto * 1e3:9.1f} ms   "
          f"{t_auto / t_solve:6.0f} x baseline   target < 1 s   "
          f"(tau = {ch.value * 1e3:.3f} ms, {ch.evaluations} candidates)")
    print(f"constrained automatic pole (arm)    {t_pid * 1e3:9.1f} ms   "
          f"{t_pid / t_solve:6.0f} x baseline")


if __name__ == "__main__":
    main()
