"""Identification: FRF estimation and vector fitting on simulated drive experiments.

The plants are simulated here with the exact ZOH state space at the loop rate, driven by
the planned excitation, with seeded measurement noise:

- lens (open loop): position sensor quantised to 0.01 um plus white gaussian noise of
  0.005 um RMS; excitation peak 1 A, the drive clips the command at 0.9 A (the recorded u
  is the clipped command); record 32768 samples (4 periods of 8192 at 10 kHz).
- arm (closed loop, integrating): 16-bit/rev encoder (9.59e-5 rad) plus 2e-5 rad RMS
  gaussian noise, white torque disturbance of 0.002 RMS; a low-bandwidth PD
  (Kp = 0.3, Kd = 0.03 s) stabilises it, the excitation (peak 0.5) is added to the
  torque command; record 32768 samples (4 periods of 8192 at 2 kHz).
"""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import signal

from protocol.catalog import ARM_VARIANTS, get_model
from protocol.errors import ConfigError
from protocol.plant import PlantModel
from tuner.design.excitation_plan import excitation_signal, plan_excitation
from tuner.design.ident import (FrfEstimate, antiresonances, estimate_frf,
                                estimate_frf_periodic, estimate_frf_welch, fit_error,
                                fit_plant_model, model_frf, resonances)

LENS_Q, LENS_SIGMA = 0.01, 0.005                 # [um]
ARM_Q, ARM_SIGMA, ARM_DIST = 2 * math.pi / 2**16, 2e-5, 0.002
ARM_KP, ARM_KD = 0.3, 0.03


def _zoh(model: PlantModel):
    A, B, C, D = model.ss()
    Ad, Bd, Cd, _, _ = signal.cont2discrete((A, B, C, D), model.Ts, method="zoh")
    return Ad, Bd[:, 0], Cd


def lens_experiment(seed=1, q=LENS_Q, sigma=LENS_SIGMA, amp=1.0, sat=0.9, kind="multisine",
                    io_lag=0, record=32768, **plan_kw):
    m = get_model("lens")
    plan = plan_excitation(m.Ts, record, "stable", amp, kind=kind, modes_hz=(60.0,),
                           seed=seed, **plan_kw)
    u = np.clip(excitation_signal(plan), -sat * amp, sat * amp)   # applied (saturated)
    Ad, Bd, Cd = _zoh(m)
    x = np.zeros(2)
    y = np.empty(u.size)
    for k in range(u.size):                       # y[k] = C x[k]; x[k+1] = Ad x + Bd u[k]
        y[k] = Cd[0] @ x
        x = Ad @ x + Bd * u[k]
    rng = np.random.default_rng(seed)
    y = y + sigma * rng.standard_normal(y.size)
    if q:
        y = q * np.round(y / q)
    if io_lag:
        y = np.concatenate([np.zeros(io_lag), y[:-io_lag]])
    return m, plan, u, y


def arm_experiment(seed=2, q=ARM_Q, sigma=ARM_SIGMA, dist=ARM_DIST, amp=0.5,
                   n_periods=4, record=32768, **plan_kw):
    m = get_model("arm")
    plan = plan_excitation(m.Ts, record, "integrating", amp, modes_hz=(16.5, 23.3),
                           seed=seed, n_periods=n_periods, **plan_kw)
    r = excitation_signal(plan)
    Ad, Bd, Cd = _zoh(m)
    Ts = m.Ts
    # the PD loop must be stable: states [x, y_prev]
    n = Ad.shape[0]
    Acl = np.zeros((n + 1, n + 1))
    c = Cd[0]
    Acl[:n, :n] = Ad - np.outer(Bd, (ARM_KP + ARM_KD / Ts) * c)
    Acl[:n, n] = Bd * ARM_KD / Ts
    Acl[n, :n] = c
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 0.9999
    rng = np.random.default_rng(seed)
    noise = sigma * rng.standard_normal(r.size)
    w = dist * rng.standard_normal(r.size)
    x = np.zeros(n)
    u = np.empty(r.size)
    y = np.empty(r.size)
    y_prev = 0.0
    for k in range(r.size):
        ym = Cd[0] @ x + noise[k]
        if q:
            ym = q * round(ym / q)
        uk = r[k] - ARM_KP * ym - ARM_KD * (ym - y_prev) / Ts
        y_prev = ym
        u[k], y[k] = uk, ym
        x = Ad @ x + Bd * (uk + w[k])
    return m, plan, r, u, y


def _true_modes(model: PlantModel):
    num, den = model.tf()
    fz = sorted(abs(z) / (2 * math.pi) for z in np.roots(num) if z.imag > 0)
    fp = sorted(abs(p) / (2 * math.pi) for p in np.roots(den) if p.imag > 0)
    return fz, fp


# ------------------------------------------------------------------ lens (open loop)
@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 7, 42])
def test_lens_60hz_resonance_within_2_percent(seed):
    m, plan, u, y = lens_experiment(seed=seed)
    frf = estimate_frf(plan, u, y)
    assert frf.method == "periodic-H1" and frf.n_averages == 3
    fit = fit_plant_model(frf, 2, relative_degree=2, name="lens-id", input_unit="A",
                          output_unit="um")
    (res,) = fit.resonances
    assert abs(res.f_hz - 60.0) / 60.0 < 0.02
    assert abs(res.zeta - 0.25) < 0.02
    # the fit explains the data as well as the true plant does (noise-limited)
    assert fit.fit_error <= 1.02 * fit_error(m, frf)
    # and it is the continuous plant: G(jw) of the fit matches the catalog's within 1 %
    f = np.geomspace(1, 1000, 50)
    Hc = model_frf(fit.model, f, sampled=False)
    Hc0 = model_frf(m, f, sampled=False)
    assert np.max(np.abs(Hc / Hc0 - 1)) < 0.01
    assert fit.model.Ts == m.Ts and fit.model.num is not None and len(fit.model.num) == 1


def test_lens_report_numbers():
    """Accuracy figures for the report (seed 1), printed with -s."""
    m, plan, u, y = lens_experiment(seed=1)
    fit = fit_plant_model(estimate_frf(plan, u, y), 2, relative_degree=2)
    err = abs(fit.resonances[0].f_hz - 60.0) / 60.0
    print(f"\nlens: f0 = {fit.resonances[0].f_hz:.4f} Hz (err {100 * err:.3f} %), "
          f"zeta = {fit.resonances[0].zeta:.4f}, fit error {fit.fit_error:.4f}, "
          f"iterations {fit.n_iter}")
    assert err < 0.02


@pytest.mark.parametrize("kw", [dict(kind="chirp-log"), dict(kind="chirp-lin"),
                                dict(kind="multisine", phase="random", n_periods=1)])
def test_lens_resonance_from_single_sweep_or_single_period_by_welch(kw):
    """What 0x2300 alone can configure: one chirp, or one random-phase multisine period."""
    m, plan, u, y = lens_experiment(seed=3, sat=1.0, **kw)
    assert plan.estimator == "welch"
    frf = estimate_frf(plan, u, y)
    assert frf.method == "welch-H1" and frf.n_averages == (7 if plan.kind == "multisine" else 8)
    fit = fit_plant_model(frf, 2, relative_degree=2)
    assert abs(fit.resonances[0].f_hz - 60.0) / 60.0 < 0.005       # well inside 2 %
    assert fit.fit_error <= 1.05 * fit_error(m, frf)


@pytest.mark.slow
def test_surplus_order_keeps_the_resonance_and_drops_cancelling_pairs():
    m, plan, u, y = lens_experiment(seed=1)
    frf = estimate_frf(plan, u, y)
    fit = fit_plant_model(frf, 4, relative_degree=2)
    (res,) = fit.resonances
    assert abs(res.f_hz - 60.0) / 60.0 < 0.02 and fit.antiresonances == ()
    assert any("nearly cancels" in n for n in fit.notes)
    assert fit.fit_error <= 1.02 * fit_error(m, frf)


def test_known_record_lag_is_removed():
    m, plan, u, y = lens_experiment(seed=5, io_lag=2)
    frf = estimate_frf(plan, u, y)
    fit = fit_plant_model(frf, 2, relative_degree=2, io_delay_samples=2, delay_samples=3)
    assert abs(fit.resonances[0].f_hz - 60.0) / 60.0 < 0.02
    assert fit.model.delay_samples == 3 and fit.io_delay_samples == 2
    ignored = fit_plant_model(frf, 2, relative_degree=2)
    assert fit.fit_error < 0.8 * ignored.fit_error


# ------------------------------------------------------------------ arm (closed loop)
@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 11, 23])
def test_arm_antiresonance_and_resonance_within_3_percent(seed):
    m, plan, r, u, y = arm_experiment(seed=seed)
    assert plan.closed_loop
    frf = estimate_frf(plan, u, y, r=r)
    assert frf.method == "periodic-ref"
    fit = fit_plant_model(frf, 4, integrators=1, relative_degree=2, name="arm-id")
    (res,) = fit.resonances
    (anti,) = fit.antiresonances
    p = ARM_VARIANTS["default"]
    assert abs(anti.f_hz - p.antiresonance_hz) / p.antiresonance_hz < 0.03
    assert abs(res.f_hz - p.resonance_hz) / p.resonance_hz < 0.03
    assert abs(anti.f_hz - 16.5) / 16.5 < 0.03 and abs(res.f_hz - 23.3) / 23.3 < 0.03
    fz, fp = _true_modes(m)                       # against the exact damped roots
    assert abs(anti.f_hz - fz[0]) / fz[0] < 0.005 and abs(res.f_hz - fp[0]) / fp[0] < 0.005
    assert fit.poles[0] == 0                       # the fixed integrator stayed at s = 0
    assert all(pl.real < 0 for pl in fit.poles[1:])
    assert fit.fit_error <= 1.02 * fit_error(m, frf)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(n_periods=1, phase="random"),
                                dict(n_periods=1, kind="chirp-lin")])
def test_arm_modes_from_single_period_closed_loop_welch(kw):
    m, plan, r, u, y = arm_experiment(seed=4, **kw)
    assert plan.od_representable and plan.estimator == "welch"
    frf = estimate_frf(plan, u, y, r=r)
    assert frf.method == "welch-ref"
    fit = fit_plant_model(frf, 4, integrators=1, relative_degree=2)
    p = ARM_VARIANTS["default"]
    assert abs(fit.antiresonances[0].f_hz - p.antiresonance_hz) / p.antiresonance_hz < 0.03
    assert abs(fit.resonances[0].f_hz - p.resonance_hz) / p.resonance_hz < 0.03


def test_arm_report_numbers():
    m, plan, r, u, y = arm_experiment(seed=2)
    fit = fit_plant_model(estimate_frf(plan, u, y, r=r), 4, integrators=1, relative_degree=2)
    p = ARM_VARIANTS["default"]
    ea = abs(fit.antiresonances[0].f_hz - p.antiresonance_hz) / p.antiresonance_hz
    er = abs(fit.resonances[0].f_hz - p.resonance_hz) / p.resonance_hz
    print(f"\narm: anti-resonance {fit.antiresonances[0].f_hz:.4f} Hz (err {100 * ea:.3f} % "
          f"vs {p.antiresonance_hz:.4f}), resonance {fit.resonances[0].f_hz:.4f} Hz "
          f"(err {100 * er:.3f} % vs {p.resonance_hz:.4f}), fit error {fit.fit_error:.4f}")
    assert ea < 0.03 and er < 0.03


def test_fixed_known_poles_are_kept():
    m, plan, r, u, y = arm_experiment(seed=2)
    frf = estimate_frf(plan, u, y, r=r)
    p_real = -(ARM_VARIANTS["default"].Bm + ARM_VARIANTS["default"].BL) / (
        ARM_VARIANTS["default"].Jm + ARM_VARIANTS["default"].JL)   # rigid-body pole
    fit = fit_plant_model(frf, 4, integrators=1, fixed_poles=[p_real], relative_degree=2)
    assert p_real in fit.poles and fit.poles[0] == 0
    p = ARM_VARIANTS["default"]
    assert abs(fit.resonances[0].f_hz - p.resonance_hz) / p.resonance_hz < 0.03
    assert abs(fit.antiresonances[0].f_hz - p.antiresonance_hz) / p.antiresonance_hz < 0.03
    # all poles known: only the numerator is fitted
    num0, den0 = m.tf()
    known = [complex(q) for q in np.roots(den0) if q.imag > 0 or (q.imag == 0 and q.real < -1)]
    only_num = fit_plant_model(frf, 4, integrators=1, fixed_poles=known, relative_degree=2)
    assert only_num.n_iter == 0
    assert only_num.fit_error <= 1.02 * fit_error(m, frf)
    with pytest.raises(ConfigError, match="exceed order"):
        fit_plant_model(frf, 2, integrators=1, fixed_poles=known, relative_degree=2)
    with pytest.raises(ConfigError, match="use integrators"):
        fit_plant_model(frf, 4, fixed_poles=[0.0])


def test_closed_loop_h1_is_biased_instrument_estimate_is_not():
    """Measurement noise fed back makes u correlated with it: H1 drifts towards -1/C."""
    m, plan, r, u, y = arm_experiment(seed=1, sigma=2e-3, dist=0.0, amp=0.2, n_periods=16)
    ref = estimate_frf(plan, u, y, r=r)
    h1 = estimate_frf_periodic(u, y, m.Ts, plan.period_samples,
                               transient_periods=plan.transient_periods,
                               harmonics=plan.harmonics())
    H0 = model_frf(m, ref.f)
    sel = (ref.f > 100) & (ref.f < 250)            # where the noise dominates
    e_ref = abs(np.mean(ref.H[sel] / H0[sel]) - 1)
    e_h1 = abs(np.mean(h1.H[sel] / H0[sel]) - 1)
    assert e_h1 > 1.0 and e_h1 > 3 * e_ref
    # H1 tends to -1/C(z) of the PD controller there
    x = np.exp(2j * np.pi * ref.f[sel] * m.Ts)
    C = ARM_KP + ARM_KD * (1 - 1 / x) / m.Ts
    assert abs(np.mean(h1.H[sel] * -C) - 1) < abs(np.mean(h1.H[sel] / H0[sel]) - 1)


def test_estimate_frf_requires_r_in_closed_loop():
    m, plan, r, u, y = arm_experiment(seed=2, n_periods=4, record=4096)
    with pytest.raises(ConfigError, match="r .*required"):
        estimate_frf(plan, u, y)


# ------------------------------------------------------------------ exactness
def test_noise_free_fit_is_exact_for_zoh_data():
    """On exact ZOH data the continuous poles and zeros come back to 1e-6."""
    for name, order, n_int, f in (("lens", 2, 0, np.geomspace(2, 2000, 200)),
                                  ("arm", 4, 1, np.geomspace(0.3, 400, 300)),
                                  ("arm-exact", 4, 1, np.geomspace(0.3, 400, 300)),
                                  ("paddle", 4, 0, np.geomspace(0.05, 100, 300))):
        m = get_model(name)
        frf = FrfEstimate(f=f, H=model_frf(m, f), coherence=np.ones(f.size),
                          n_averages=2, method="periodic-H1", Ts=m.Ts)
        fit = fit_plant_model(frf, order, integrators=n_int, relative_degree=2)
        num0, den0 = m.tf()
        p0 = np.sort_complex(np.roots(den0))
        p1 = np.sort_complex(np.array(fit.poles))
        assert np.max(np.abs(p1 - p0) / np.maximum(np.abs(p0), 1.0)) < 1e-6, name
        z0 = np.sort_complex(np.roots(num0))
        z1 = np.sort_complex(np.array(fit.zeros))
        assert z0.size == z1.size and np.max(np.abs(z1 - z0) / np.abs(z0), initial=0) < 1e-6
        assert fit.fit_error < 1e-7 and fit.converged


def test_periodic_estimator_is_exact_in_steady_state_and_coherence_sees_noise():
    m, plan, u, y = lens_experiment(seed=1, q=0.0, sigma=0.0, sat=1.0)
    frf = estimate_frf(plan, u, y)
    assert np.max(np.abs(frf.H / model_frf(m, frf.f) - 1)) < 1e-9
    assert np.min(frf.coherence) > 1 - 1e-9
    noise = np.random.default_rng(0).standard_normal(u.size)     # y unrelated to u
    g = estimate_frf(plan, u, noise).coherence
    assert abs(np.mean(g) - 1 / 3) < 0.05                         # E[g] = 1/M, M = 3


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(f0=st.floats(5.0, 500.0), zeta=st.floats(0.01, 0.6), gain=st.floats(1e-3, 1e6))
def test_any_second_order_plant_is_recovered_exactly(f0, zeta, gain):
    w = 2 * math.pi * f0
    m = PlantModel(name="p", Ts=1e-4, num=[gain], den=[1.0, 2 * zeta * w, w * w])
    f = np.geomspace(f0 / 20, min(20 * f0, 4000.0), 150)
    frf = FrfEstimate(f=f, H=model_frf(m, f), coherence=np.ones(f.size), n_averages=2,
                      method="periodic-H1", Ts=m.Ts)
    fit = fit_plant_model(frf, 2, relative_degree=2)
    p0 = np.roots(m.den)
    p0 = p0[np.argmax(p0.imag)]
    p1 = max(fit.poles, key=lambda p: p.imag)
    assert abs(p1 - p0) / abs(p0) < 1e-6
    assert fit.model.num[0] == pytest.approx(gain, rel=1e-6)


@pytest.mark.slow
def test_cross_check_against_scikit_rf_vector_fitting():
    """An independent implementation finds the same lens pole on clean data; being a
    continuous fit of sampled data, its model error is larger than ours (ZOH lag)."""
    skrf = pytest.importorskip("skrf")
    m = get_model("lens")
    f = np.geomspace(2, 1000, 200)
    H = model_frf(m, f)
    ntw = skrf.Network(frequency=skrf.Frequency.from_f(f, unit="hz"), s=H.reshape(-1, 1, 1))
    from skrf.vectorFitting import VectorFitting
    vf = VectorFitting(ntw)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            vf.vector_fit(n_poles_real=0, n_poles_cmplx=1, init_pole_spacing="log",
                          fit_constant=False, enforce_dc=False)
    p_skrf = vf.poles[np.argmax(vf.poles.imag)]
    frf = FrfEstimate(f=f, H=H, coherence=np.ones(f.size), n_averages=2,
                      method="periodic-H1", Ts=m.Ts)
    fit = fit_plant_model(frf, 2, relative_degree=2)
    p_ours = fit.resonances[0].s
    assert abs(p_ours - p_skrf) / abs(p_skrf) < 2e-3
    e_skrf = np.sqrt(np.mean(np.abs(vf.get_model_response(0, 0, f) / H - 1) ** 2))
    assert fit.fit_error < 1e-6 < e_skrf


# ------------------------------------------------------------------ determinism, records
@pytest.mark.slow
def test_determinism_for_a_seed():
    a = lens_experiment(seed=9, phase="random")
    b = lens_experiment(seed=9, phase="random")
    c = lens_experiment(seed=10, phase="random")
    assert np.array_equal(a[2], b[2]) and np.array_equal(a[3], b[3])
    assert not np.array_equal(a[2], c[2])
    fa = fit_plant_model(estimate_frf(a[1], a[2], a[3]), 2, relative_degree=2)
    fb = fit_plant_model(estimate_frf(b[1], b[2], b[3]), 2, relative_degree=2)
    assert fa.model == fb.model and fa.fit_error == fb.fit_error


def test_records_are_frozen_and_json():
    m, plan, u, y = lens_experiment(seed=1)
    frf = estimate_frf(plan, u, y)
    with pytest.raises(ValueError):
        frf.H[0] = 0
    with pytest.raises(AttributeError):
        frf.n_averages = 5  # type: ignore[misc]
    fit = fit_plant_model(frf, 2, relative_degree=2)
    d = json.loads(json.dumps(fit.to_dict()))
    assert PlantModel.from_dict(d["model"]) == fit.model
    assert d["resonances"][0]["f_hz"] == fit.resonances[0].f_hz
    assert json.loads(json.dumps(frf.to_dict()))["method"] == "periodic-H1"
    assert resonances(fit.model)[0].f_hz == pytest.approx(fit.resonances[0].f_hz)
    assert antiresonances(fit.model) == ()


# ------------------------------------------------------------------ bad inputs
def _clean_frf():
    m = get_model("lens")
    f = np.geomspace(2, 1000, 50)
    return FrfEstimate(f=f, H=model_frf(m, f), coherence=np.ones(50), n_averages=2,
                       method="periodic-H1", Ts=m.Ts)


@pytest.mark.parametrize("call, match", [
    (lambda: estimate_frf_periodic(np.ones(100), np.ones(99), 1e-3, 10), r"len\(u\) = 100"),
    (lambda: estimate_frf_welch(np.ones(100), np.ones(101), 1e-3, nperseg=20),
     r"len\(y\) = 101"),
    (lambda: estimate_frf_periodic(np.r_[np.ones(50), np.nan, np.ones(49)], np.ones(100),
                                   1e-3, 10), r"u\[50\] = nan"),
    (lambda: estimate_frf_periodic(np.ones(100), np.r_[np.ones(99), np.inf], 1e-3, 10),
     r"y\[99\] = inf"),
    (lambda: estimate_frf_periodic(np.ones(100), np.ones(100), 1e-3, 10,
                                   r=np.ones(90)), r"r must have the length"),
    (lambda: estimate_frf_periodic(np.ones(20), np.ones(20), 1e-3, 10), "periods"),
    (lambda: estimate_frf_welch(np.random.default_rng(0).standard_normal(400),
                                np.random.default_rng(1).standard_normal(400), 1e-3,
                                nperseg=64, band=(10, 600)), r"600.*Nyquist frequency 500"),
    (lambda: estimate_frf_welch(np.ones(100), np.ones(100), 1e-3, nperseg=80, overlap=0),
     "segment"),
    (lambda: fit_plant_model(_clean_frf(), 0), r"order \(=0\)"),
    (lambda: fit_plant_model(_clean_frf(), 2, integrators=3), r"integrators \(=3\)"),
    (lambda: fit_plant_model(_clean_frf(), 2, relative_degree=3), r"relative_degree \(=3\)"),
    (lambda: fit_plant_model(_clean_frf(), 2, weighting="magic"), "weighting"),
    (lambda: fit_plant_model(_clean_frf(), 2, band=(1.0, 6000.0)), r"6000.*Nyquist"),
    (lambda: fit_plant_model(_clean_frf(), 30), "order"),
    (lambda: fit_plant_model(_clean_frf(), 8, band=(2.0, 10.0)), "too few"),
    (lambda: FrfEstimate(f=[1.0, 6000.0], H=[1, 1], coherence=[1, 1], n_averages=2,
                         method="periodic-H1", Ts=1e-4), "f must ascend"),
    (lambda: FrfEstimate(f=[1.0, 2.0], H=[1, 1], coherence=[1, 1], n_averages=2,
                         method="guess", Ts=1e-4), "method"),
])
def test_bad_inputs_raise_config_error(call, match):
    with pytest.raises(ConfigError, match=match):
        call()
