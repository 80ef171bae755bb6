"""Benchmark: one LPP lens design (tau -> poles -> parameters) and a stability-bound search.

Each figure is printed next to a baseline measured in the same run: a plain
``numpy.linalg.solve`` of the 8x8 system of Eq. 11. Targets on the project machine: one
design < 200 us, one bound search < 20 ms.

    .venv/bin/python bench/design.py
"""
from __future__ import annotations

import time

import numpy as np

from protocol.catalog import get_model
from tuner.design.lpp import lens_structure, stability_bound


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
    t_bound = best_of(lambda: stability_bound(st), 50)
    b = stability_bound(st)
    print(f"numpy.linalg.solve 8x8 (baseline)   {t_solve * 1e6:9.1f} us")
    print(f"one LPP design (tau -> parameters)  {t_design * 1e6:9.1f} us   "
          f"{t_design / t_solve:6.1f} x baseline   target < 200 us")
    print(f"  determined-pole radius only       {t_radius * 1e6:9.1f} us   "
          f"{t_radius / t_solve:6.1f} x baseline")
    print(f"stability-bound search              {t_bound * 1e3:9.3f} ms   "
          f"{t_bound / t_solve:6.0f} x baseline   target < 20 ms   "
          f"({b.iterations} bisections, tau* = {b.tau_bound * 1e3:.4f} ms)")


if __name__ == "__main__":
    main()
