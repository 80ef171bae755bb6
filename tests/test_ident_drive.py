"""Identification on the drive emulator's pure API (no bus): plan -> generator -> recorder
-> estimate -> fit, with the drive's own noise, quantisation, saturation and delay line.

Signals recorded: ``plant_input`` (the command that reaches the plant, after saturation
and the delay line), ``position`` (noisy quantised feedback) and ``excitation`` (the
instrument); ``command`` with ``io_delay_samples = delay_samples`` is equivalent.
"""
import numpy as np
import pytest

from drive_emulator.sim.drive import DriveConfig, ServoDrive
from protocol.catalog import ARM_VARIANTS
from tuner.design.excitation_plan import (drive_excitation_args, excitation_signal,
                                          plan_excitation)
from tuner.design.ident import estimate_frf, fit_plant_model


def _run(cfg: DriveConfig, plan):
    drive = ServoDrive(cfg)
    drive.excitation.configure(**drive_excitation_args(plan))
    drive.recorder.configure(signals=("plant_input", "command", "position", "excitation"),
                             length=plan.n_samples, decimation=1, trigger="excitation",
                             pre_trigger=0)
    drive.enable()
    drive.arm_recorder()
    drive.excitation.start()
    drive.advance(plan.n_samples + 8)
    return drive, drive.recorder.data()


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(n_periods=1, phase="random", seed=4),
                                dict(n_periods=4, phase="schroeder")])
def test_arm_on_the_emulated_drive(kw):
    cfg = DriveConfig(plant="arm", structure="pid",
                      params=dict(Kp=0.3, Ki=0.0, Kd=0.1, alpha=0.0, beta=0.0),
                      encoder_counts_per_rev=2**16, noise_std=2e-5, seed=3,
                      torque_limit=5.0)
    plan = plan_excitation(5e-4, 32768, "integrating", 0.5, modes_hz=(16.5, 23.3), **kw)
    drive, rec = _run(cfg, plan)
    assert np.max(np.abs(rec["excitation"] - excitation_signal(plan))) < 1e-9
    frf = estimate_frf(plan, rec["plant_input"], rec["position"], r=rec["excitation"])
    fit = fit_plant_model(frf, 4, integrators=1, relative_degree=2)
    p = ARM_VARIANTS["default"]
    assert abs(fit.antiresonances[0].f_hz - p.antiresonance_hz) / p.antiresonance_hz < 0.03
    assert abs(fit.resonances[0].f_hz - p.resonance_hz) / p.resonance_hz < 0.03
    via_cmd = fit_plant_model(estimate_frf(plan, rec["command"], rec["position"],
                                           r=rec["excitation"]), 4, integrators=1,
                              relative_degree=2, io_delay_samples=drive.delay_samples)
    assert via_cmd.resonances[0].f_hz == pytest.approx(fit.resonances[0].f_hz, rel=1e-3)


def test_lens_on_the_emulated_drive():
    cfg = DriveConfig(plant="lens", structure="pid",
                      params=dict(Kp=0.05, Ki=0.0, Kd=0.0, alpha=0.0, beta=0.0),
                      encoder_resolution=0.01, noise_std=0.005, seed=5, torque_limit=0.9)
    plan = plan_excitation(1e-4, 32768, "stable", 1.0, modes_hz=(60.0,))
    drive, rec = _run(cfg, plan)
    assert np.max(np.abs(rec["plant_input"])) <= 0.9 + 1e-12      # saturated
    frf = estimate_frf(plan, rec["plant_input"], rec["position"], r=rec["excitation"])
    fit = fit_plant_model(frf, 2, relative_degree=2, delay_samples=drive.delay_samples)
    assert abs(fit.resonances[0].f_hz - 60.0) / 60.0 < 0.02
    assert fit.model.delay_samples == 3
