"""Benchmark: FRF estimation + vector fit of the lens and the arm (the commissioning's model step).

Times ``estimate_frf`` + ``fit_plant_model`` on a 32768-sample record and, as the baseline
measured in the same run, scikit-rf's ``VectorFitting`` on the same FRF (same number of
poles, no fixed poles, no weights). Prints wall times, the ratio ours / scikit-rf, and the
resonance found by each. Run by hand: ``.venv/bin/python bench/ident.py``.
"""
from __future__ import annotations

import time
import warnings

import numpy as np
from scipy import signal

from protocol.catalog import get_model
from tuner.design.excitation_plan import excitation_signal, plan_excitation
from tuner.design.ident import estimate_frf, fit_plant_model

REPEAT = 5


def _record(name: str, seed: int = 1):
    """Open-loop ZOH simulation with sensor quantisation and gaussian noise."""
    m = get_model(name)
    modes = (60.0,) if name == "lens" else (16.5, 23.3)
    q, sigma = (0.01, 0.005) if name == "lens" else (2 * np.pi / 2**16, 2e-5)
    plan = plan_excitation(m.Ts, 32768, "stable", 1.0 if name == "lens" else 0.05,
                           modes_hz=modes, seed=seed)
    u = excitation_signal(plan)
    A, B, C, D = m.ss()
    sysd = signal.cont2discrete((A, B, C[:1], D[:1]), m.Ts, method="zoh")
    _, y, _ = signal.dlsim(sysd[:4] + (m.Ts,), u)
    y = y[:, 0]
    if name != "lens":
        y = y - np.mean(y)             # drift of the integrator: a detrended record
    rng = np.random.default_rng(seed)
    y = q * np.round((y + sigma * rng.standard_normal(y.size)) / q)
    return m, plan, u, y


def _time(fn) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(REPEAT):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    from skrf import Frequency, Network
    from skrf.vectorFitting import VectorFitting

    print(f"{'plant':6s} {'ours [ms]':>10s} {'skrf [ms]':>10s} {'ratio':>7s}  "
          f"{'f_res ours':>10s} {'f_res skrf':>10s}")
    for name, order, n_int, nr, nc in (("lens", 2, 0, 0, 1), ("arm", 4, 1, 2, 1)):
        m, plan, u, y = _record(name)
        frf = estimate_frf(plan, u, y)
        t_ours, fit = _time(lambda: fit_plant_model(estimate_frf(plan, u, y), order,
                                                    integrators=n_int, relative_degree=2))

        def skrf_fit():
            ntw = Network(frequency=Frequency.from_f(frf.f, unit="hz"),
                          s=frf.H.reshape(-1, 1, 1))
            vf = VectorFitting(ntw)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                vf.vector_fit(n_poles_real=nr, n_poles_cmplx=nc, init_pole_spacing="log",
                              fit_constant=False, enforce_dc=False)
            return vf

        t_skrf, vf = _time(skrf_fit)
        p = vf.poles[np.argmax(vf.poles.imag)]
        print(f"{name:6s} {1e3 * t_ours:10.2f} {1e3 * t_skrf:10.2f} {t_ours / t_skrf:7.2f}  "
              f"{fit.resonances[0].f_hz:10.3f} {abs(p) / (2 * np.pi):10.3f}")


if __name__ == "__main__":
    main()
