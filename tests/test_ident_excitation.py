"""Excitation planning and the reference signal generator; the identification plot."""
import json
import math

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError
from tuner.design.excitation_plan import (ExcitationPlan, excitation_period,
                                          excitation_signal, plan_excitation)
from tuner.design.ident import FrfEstimate, fit_plant_model, model_frf


def test_default_plan_from_loop_rate_and_record():
    plan = plan_excitation(1e-4, 32768, "stable", 0.5, modes_hz=(60.0,))
    assert plan.period_samples == 8192 and plan.n_periods == 4
    assert plan.resolution_hz == pytest.approx(1 / (8192 * 1e-4))
    assert plan.f0 == pytest.approx(2 * plan.resolution_hz)
    assert plan.f1 == pytest.approx(0.25 * 5000.0)
    assert plan.f0 * 3 <= 60.0 <= plan.f1 / 3
    assert plan.duration_s == pytest.approx(32768 * 1e-4)
    assert plan.injection == "torque" and not plan.closed_loop
    assert plan.n_samples == 32768 and excitation_signal(plan).size == 32768
    arm = plan_excitation(5e-4, 32768, "integrating", 0.5, modes_hz=(16.5, 23.3))
    assert arm.closed_loop and arm.f1 == pytest.approx(250.0)
    d = json.loads(json.dumps(plan.to_dict()))
    assert d["duration_s"] == plan.duration_s and d["n_lines"] == plan.harmonics().size
    assert ExcitationPlan(**{k: v for k, v in d.items() if k not in
                             ("duration_s", "n_lines", "estimator", "od_representable")}) == plan
    assert plan.estimator == "periodic" and not plan.od_representable


def test_band_widened_for_a_high_mode():
    plan = plan_excitation(1e-4, 32768, "stable", 1.0, modes_hz=(800.0,))
    assert plan.f1 == pytest.approx(2400.0)


@pytest.mark.parametrize("phase", ["schroeder", "random"])
def test_multisine_is_leakage_free_on_its_lines_and_peak_is_amplitude(phase):
    plan = plan_excitation(1e-4, 8192, "stable", 0.7, phase=phase, seed=3,
                           lines_per_decade=20, modes_hz=(60.0,))
    x = excitation_signal(plan)
    assert np.max(np.abs(x)) == pytest.approx(0.7)
    one = excitation_period(plan)
    assert np.array_equal(x, np.tile(one, plan.n_periods))
    X = np.fft.rfft(one)
    k = plan.harmonics()
    off = np.ones(X.size, bool)
    off[k] = False
    assert np.max(np.abs(X[off])) < 1e-9 * np.max(np.abs(X[k]))
    assert np.allclose(np.abs(X[k]), np.abs(X[k[0]]))          # flat amplitude spectrum
    f = k * plan.resolution_hz
    near = f[np.abs(f - 60.0) < 0.3 * 60.0]                     # every bin near the mode
    assert np.allclose(np.diff(near), plan.resolution_hz)
    assert k.size < plan.f1 / plan.resolution_hz / 2           # thinned elsewhere


def test_schroeder_crest_factor_below_random():
    kw = dict(Ts=1e-4, record_samples=16384, plant_kind="stable", amplitude=1.0)
    crest = {}
    for phase in ("schroeder", "random"):
        x = excitation_period(plan_excitation(**kw, phase=phase, seed=1))
        crest[phase] = np.max(np.abs(x)) / np.sqrt(np.mean(x * x))
    assert crest["schroeder"] < 2.0 < crest["random"]


def test_random_phases_depend_on_seed_only():
    a = excitation_signal(plan_excitation(1e-4, 4096, "stable", 1.0, phase="random", seed=5))
    b = excitation_signal(plan_excitation(1e-4, 4096, "stable", 1.0, phase="random", seed=5))
    c = excitation_signal(plan_excitation(1e-4, 4096, "stable", 1.0, phase="random", seed=6))
    assert np.array_equal(a, b) and not np.allclose(a, c)


@pytest.mark.parametrize("kind", ["chirp-lin", "chirp-log"])
def test_chirp_sweeps_the_band(kind):
    plan = plan_excitation(1e-4, 32768, "stable", 0.3, kind=kind, band=(10.0, 1000.0))
    assert plan.n_periods == 1 and plan.estimator == "welch"
    assert plan.od_representable == (kind == "chirp-lin")
    x = excitation_signal(plan)
    assert np.max(np.abs(x)) <= 0.3 + 1e-12
    # instantaneous frequency from zero crossings follows the sweep law f0 -> f1
    zc = np.flatnonzero(np.diff(np.signbit(x)))
    t = zc * plan.Ts
    f_inst = 0.5 / np.diff(t)
    tm = 0.5 * (t[1:] + t[:-1]) / (plan.period_samples * plan.Ts)
    law = 10.0 + 990.0 * tm if kind == "chirp-lin" else 10.0 * 100.0 ** tm
    assert np.median(np.abs(f_inst / law - 1)) < 0.05
    assert f_inst[-1] == pytest.approx(1000.0, rel=0.15)
    X = np.abs(np.fft.rfft(x)) ** 2
    k = plan.harmonics()
    assert X[k].sum() > 0.95 * X.sum()                           # energy in the band


@pytest.mark.parametrize("kwargs, match", [
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0,
          band=(10.0, 6000.0)), r"f1 \(=6000.0 Hz\).*Nyquist frequency 5000"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0,
          band=(10.0, 5000.0)), "Nyquist"),
    (dict(Ts=5e-4, record_samples=1024, plant_kind="integrating", amplitude=1.0,
          modes_hz=(16.5,)), r"16.5 Hz is not resolved"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0,
          modes_hz=(4900.0,)), "too close to the Nyquist"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="wobbly", amplitude=1.0),
     r"plant_kind \(='wobbly'\)"),
    (dict(Ts=0.0, record_samples=32768, plant_kind="stable", amplitude=1.0), r"Ts \(=0.0\)"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=-1.0),
     r"amplitude \(=-1.0\)"),
    (dict(Ts=1e-4, record_samples=10, plant_kind="stable", amplitude=1.0),
     r"record_samples \(=10\)"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0, n_periods=0),
     r"n_periods \(=0\)"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0,
          kind="chirp-lin", n_periods=4), r"n_periods \(=4\) must be 1 for a chirp-lin"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0, kind="noise"),
     r"kind \(='noise'\)"),
    (dict(Ts=1e-4, record_samples=32768, plant_kind="stable", amplitude=1.0,
          band=(0.1, 100.0)), r"f0 \(=0.1 Hz\) must be >= the resolution"),
])
def test_bad_plans_raise_config_error(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        plan_excitation(**kwargs)


@pytest.mark.parametrize("kw", [
    dict(kind="multisine", phase="schroeder"),
    dict(kind="multisine", phase="random", seed=12345),
    dict(kind="multisine", phase="random", seed=7, n_periods=1),
    dict(kind="chirp-lin"),
    dict(kind="chirp-log"),
])
def test_same_samples_as_the_drive_generator(kw):
    """The drive's generator, configured from the plan, injects exactly our signal."""
    from drive_emulator.control.excitation import ExcitationSpec
    from drive_emulator.control.excitation import excitation_signal as drive_signal

    from tuner.design.excitation_plan import drive_excitation_args

    plan = plan_excitation(1e-4, 16384, "stable", 0.4, modes_hz=(60.0,), **kw)
    spec = ExcitationSpec(**drive_excitation_args(plan))
    theirs = drive_signal(spec, plan.Ts)
    ours = excitation_signal(plan)
    assert theirs.shape == ours.shape
    assert np.max(np.abs(theirs - ours)) < 1e-9 * plan.amplitude
    assert plan.od_representable == (kw.get("n_periods") == 1 or kw["kind"] == "chirp-lin")


def test_thinned_grid_is_not_for_the_drive():
    from tuner.design.excitation_plan import drive_excitation_args

    plan = plan_excitation(1e-4, 16384, "stable", 0.4, lines_per_decade=30)
    with pytest.raises(ConfigError, match=r"lines_per_decade \(=30\)"):
        drive_excitation_args(plan)


@pytest.mark.slow
def test_plot_writes_png(tmp_path):
    from tuner.report.ident_plots import plot_ident

    m = get_model("arm")
    f = np.geomspace(0.5, 250, 200)
    rng = np.random.default_rng(0)
    H = model_frf(m, f) * (1 + 0.01 * rng.standard_normal(f.size))
    frf = FrfEstimate(f=f, H=H, coherence=np.clip(1 - f / 300, 0, 1), n_averages=3,
                      method="periodic-ref", Ts=m.Ts)
    fit = fit_plant_model(frf, 4, integrators=1, relative_degree=2)
    out = plot_ident(frf, fit, tmp_path / "sub" / "arm_frf.png", title="arm",
                     true_model=m)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert math.isclose(fit.resonances[0].f_hz, 23.28, rel_tol=0.03)
