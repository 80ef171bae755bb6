"""Pure figures of the verification (tuner.commissioning.measure) and the model-quality
gate (tuner.commissioning.quality), against values computed here."""
from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError
from tuner.commissioning.design import controller, design_lpp_pzc, design_pid_pzc
from tuner.commissioning.measure import NoiseFloor, controller_response, frf_margins, \
    noise_floor, rest_check
from tuner.commissioning.options import ident_attempts
from tuner.commissioning.quality import QualityThresholds, model_quality
from tuner.design.ident import FrfEstimate, fit_plant_model, model_frf
from tuner.design.robustness import loop_robustness
from tuner.design.discrete import zoh


def test_noise_floor_of_a_quantised_noisy_standstill():
    rng = np.random.default_rng(1)
    y = np.round((0.3 + 0.005 * rng.standard_normal(4096)) / 0.01) * 0.01
    nf = noise_floor(y)
    assert nf.step == pytest.approx(0.01, rel=1e-9)
    assert nf.sigma == pytest.approx(math.hypot(0.005, 0.01 / math.sqrt(12)), rel=0.1)
    assert nf.tolerance() == pytest.approx(0.02)           # 3 sigma = 0.017 -> 2 steps
    assert nf.min_amplitude() == pytest.approx(1.0)
    drift = noise_floor(np.linspace(0.0, 1.0, 2000))       # a ramp is no noise
    assert drift.sigma < 1e-9 and drift.step == 0.0
    with pytest.raises(ConfigError):
        noise_floor([1.0, 2.0])


def test_rest_check_sees_drift_and_ripple_but_not_noise():
    Ts, n = 1e-4, 400
    rng = np.random.default_rng(2)
    nf = NoiseFloor(0.005, 0.0, 1024)
    t = np.arange(n) * Ts
    still = 1.0 + 0.005 * rng.standard_normal(n)
    assert rest_check(still, np.ones(n), Ts, nf, 1.0).at_rest
    moving = still + 2.0 * t                               # 2 unit/s creep
    assert not rest_check(moving, np.ones(n), Ts, nf, 1.0).at_rest
    ringing = still + 0.05 * np.sin(2 * np.pi * 60 * t)
    c = rest_check(ringing, np.ones(n), Ts, nf, 1.0)
    assert not c.at_rest and c.ripple > c.ripple_limit
    off = rest_check(still, np.full(n, 1.1), Ts, nf, 1.0)  # 0.1 following error
    assert not off.at_rest and abs(off.error) > off.error_limit


@pytest.mark.parametrize("which", ["lens", "arm"])
def test_frf_margins_on_dense_lines_equal_the_design_figures(which):
    m = get_model(which)
    d = design_lpp_pzc(m, tau=0.006) if which == "lens" else design_pid_pzc(m, -104.0)
    ctrl = controller(d.structure, d.params, m.Ts)
    f = np.linspace(1.0, 0.45 / m.Ts, 4000)
    L = controller_response(ctrl, f, m.Ts) * model_frf(m, f, io_delay_samples=m.delay_samples)
    got = frf_margins(f, L, m.Ts)
    ref = loop_robustness(zoh(m), ctrl)
    assert got.gain_margin_db == pytest.approx(ref.gain_margin_db, abs=0.02)
    assert got.phase_margin_deg == pytest.approx(ref.phase_margin_deg, abs=0.2)
    assert got.ms == pytest.approx(ref.ms, rel=2e-3)
    assert got.delay_margin_samples == pytest.approx(ref.delay_margin_samples, rel=1e-2)


def test_quality_gate_refuses_an_unsupported_rhp_zero_and_accepts_good_data():
    two = get_model("arm")
    f = np.geomspace(2.0, 400.0, 300)
    H = model_frf(two, f, io_delay_samples=0)
    good = FrfEstimate(f=f, H=H, coherence=np.ones_like(f), n_averages=8,
                       method="welch-ref", Ts=two.Ts)
    fit = fit_plant_model(good, 4, integrators=1, relative_degree=2,
                          delay_samples=two.delay_samples)
    q = model_quality(fit, good, QualityThresholds())
    assert q.passed, q.reasons
    rng = np.random.default_rng(0)
    noisy = FrfEstimate(f=f, H=H * (1 + 0.8 * (rng.standard_normal(f.size)
                                                + 1j * rng.standard_normal(f.size))),
                        coherence=np.full_like(f, 0.2), n_averages=2, method="welch-ref",
                        Ts=two.Ts)
    fit2 = fit_plant_model(noisy, 4, integrators=1, relative_degree=2,
                           delay_samples=two.delay_samples)
    q2 = model_quality(fit2, noisy, QualityThresholds())
    assert not q2.passed
    assert any("coherence" in r for r in q2.reasons)
    with pytest.raises(ConfigError):
        QualityThresholds(max_fit_error=0.0)


def test_ident_attempts_double_amplitude_and_record_within_limits():
    assert ident_attempts(0.5, 8192, 2, None) == [(0.5, 8192), (1.0, 16384), (2.0, 32768)]
    assert ident_attempts(0.5, 150000, 2, 0.6) == [(0.5, 150000), (0.6, 200000)]
    assert ident_attempts(0.5, 200000, 3, 0.5) == [(0.5, 200000)]


def test_coherent_band_is_where_the_response_stands_above_the_noise():
    """A resonant plant's response sinks into flat feedback noise at high frequency:
    the gate reads the coherence (and the fit error) over the band from the lowest line
    up to where the median coherence still reaches the threshold, and wants a decade."""
    from tuner.commissioning.quality import coherent_band
    g = np.r_[np.full(30, 0.95), np.full(70, 0.3)]        # median >= 0.7 up to line 59
    assert coherent_band(g, 0.7) == 59 and coherent_band(g, 0.99) == 0
    assert coherent_band(np.full(5, 0.9), 0.7) == 5
    m = get_model("lens")
    f = np.geomspace(5.0, 2500.0, 400)
    H = model_frf(m, f, io_delay_samples=m.delay_samples)
    coh = 1.0 / (1.0 + (f / 80.0) ** 4)            # noise takes over above ~80 Hz
    est = FrfEstimate(f=f, H=H, coherence=coh, n_averages=8, method="welch-ref", Ts=m.Ts)
    fit = fit_plant_model(est, 2, relative_degree=2, delay_samples=m.delay_samples)
    q = model_quality(fit, est, QualityThresholds())
    assert q.passed, q.reasons
    assert q.band_hz[0] == pytest.approx(5.0) and 80.0 < q.band_hz[1] < 2000.0
    assert q.coherence_median >= 0.7 and tuple(q.measured_band_hz) == (5.0, 2500.0)
    narrow = FrfEstimate(f=f, H=H, coherence=1.0 / (1.0 + (f / 12.0) ** 4), n_averages=8,
                         method="welch-ref", Ts=m.Ts)
    q2 = model_quality(fit, narrow, QualityThresholds())
    assert not q2.passed and any("spans less than 10 x" in r for r in q2.reasons)
