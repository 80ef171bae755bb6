"""Robustness figures (cross-checked against python-control and by their defining
properties), model perturbation, and the margin-constrained automatic designs."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError
from protocol.plant import PlantModel
from tuner.cli import main
from tuner.design import analysis as an
from tuner.design.constrained import (ConstraintsNotMet, MarginConstraints,
                                      bootstrap_lens_tau, bootstrap_pid_pole,
                                      choose_lens_tau, choose_pid_pole, lowfreq_onemass)
from tuner.design.discrete import DiscretePlant, zoh
from tuner.design.lpp import design_digital_pid, design_lens, lens_structure, stability_bound
from tuner.design.robustness import continuous_pid_robustness, loop_robustness
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY, Perturbation, UncertaintySet, perturb

control = pytest.importorskip("control")


def lens_ctrl(d) -> an.DiscreteController:
    return an.lens_controller(d.Kpz, d.az, d.bz, d.cz)


def pc_loop(plant: DiscretePlant, ctrl: an.DiscreteController):
    """The same open loop built by python-control from the plant's state space."""
    P = control.ss(plant.Ad, plant.Bd, plant.C[:1], np.zeros((1, 1)), plant.Ts)
    C = control.tf(ctrl.num_y, ctrl.den, plant.Ts)
    Z = control.tf([1.0], [1.0] + [0.0] * plant.delay, plant.Ts)
    return control.tf(P) * C * Z


def loops():
    lens = get_model("lens")
    out = [(zoh(lens), lens_ctrl(design_lens(lens, t))) for t in (0.006, 0.004, 0.0025)]
    d = design_digital_pid(get_model("arm-onemass"), -200.0)
    for name in ("arm", "arm-exact"):
        out.append((zoh(get_model(name), d.Ts, d.delay),
                    an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts)))
    return out


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("k", range(5))
def test_margins_match_python_control(k):
    plant, ctrl = loops()[k]
    r = loop_robustness(plant, ctrl)
    L = pc_loop(plant, ctrl)
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(L, method="frd")
    assert r.stable
    assert r.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=0.02)
    assert r.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert r.phase_crossover_hz == pytest.approx(wpc / (2 * math.pi), rel=2e-3)
    assert r.gain_crossover_hz == pytest.approx(wgc / (2 * math.pi), rel=2e-3)
    # Ms: python-control's sm = min |1 + L| over its own grid, never below the true one
    assert r.modulus_margin <= sm * (1 + 1e-6) and r.modulus_margin == pytest.approx(sm, rel=5e-3)
    # the closed loop T = L / (1 + L) and the sensitivity on a dense grid
    f = np.geomspace(1e-3, 0.499 / plant.Ts, 20000)
    Lf = np.asarray(L(np.exp(2j * np.pi * f * plant.Ts)))
    assert np.max(np.abs(1 / (1 + Lf))) <= r.ms * (1 + 1e-6)
    T = np.abs(Lf / (1 + Lf))
    below = np.nonzero(T < T[0] / math.sqrt(2))[0]
    assert r.bandwidth_hz == pytest.approx(f[below[0]], rel=2e-3)
    # noise gain: H2 of n -> u = -C_y/(1 + L), from python-control's impulse response
    Cy = control.tf(ctrl.num_y, ctrl.den, plant.Ts)
    H = control.feedback(-Cy, control.tf(control.ss(plant.Ad, plant.Bd, plant.C[:1], 0,
                                                     plant.Ts))
                         * control.tf([1.0], [1.0] + [0.0] * plant.delay, plant.Ts), sign=1)
    n = int(40 / (1 - r.max_pole_radius))               # the slowest pole decays to e^-40
    t, h = control.impulse_response(H, T=np.arange(n) * plant.Ts)
    h = h * plant.Ts                     # python-control's discrete impulse has area 1
    assert r.noise_gain == pytest.approx(math.sqrt(np.sum(h ** 2)), rel=1e-4)


def test_defining_properties_of_the_margins():
    """Scale the controller by the gain margin, delay the loop by the delay margin: the
    loop goes unstable right there."""
    lens = get_model("lens")
    for tau in (0.006, 0.004, 0.003):
        d = design_lens(lens, tau)
        r = loop_robustness(zoh(lens), lens_ctrl(d))
        g = 10 ** (r.gain_margin_db / 20)
        for s, stable in ((0.999, True), (1.001, False)):
            c = an.lens_controller(d.Kpz * g * s, d.az, d.bz, d.cz)
            assert (np.max(np.abs(an.closed_loop_poles(zoh(lens), c))) < 1) == stable
        n = int(math.floor(r.delay_margin_samples))
        for extra, stable in ((n, True), (n + 1, False)):
            pl = zoh(lens, delay=lens.delay_samples + extra)
            assert (np.max(np.abs(an.closed_loop_poles(pl, lens_ctrl(d)))) < 1) == stable


def test_the_reported_lens_figures():
    """The figures of the radius-0.9 rule on the lens (the fragile automatic choice of
    before) and of the paper's tau = 6 ms."""
    lens = get_model("lens")
    st = lens_structure(lens)
    d = st.design(stability_bound(st, 0.9).tau_bound)
    r = loop_robustness(zoh(lens), lens_ctrl(d))
    assert r.gain_margin_db == pytest.approx(7.2, abs=0.05)
    assert r.phase_margin_deg == pytest.approx(27, abs=0.5)
    assert r.ms == pytest.approx(2.35, abs=0.01)
    assert r.delay_margin_samples == pytest.approx(2.7, abs=0.05)
    late = loop_robustness(zoh(lens, delay=4), lens_ctrl(d))
    assert late.phase_margin_deg == pytest.approx(17, abs=0.5)
    assert late.ms == pytest.approx(3.8, abs=0.05)
    r6 = loop_robustness(zoh(lens), lens_ctrl(design_lens(lens, 0.006)))
    assert r6.noise_gain == pytest.approx(2.8, abs=0.01)     # A RMS per um RMS
    assert r.noise_gain > 100 * r6.noise_gain


def test_continuous_pid_margins_match_python_control():
    arm = get_model("arm")
    Kp, Ki, Kd = 349.008, 66.6667, 0.00496
    r = continuous_pid_robustness(arm, Kp, Ki, Kd)
    num, den = arm.tf(0)
    L = control.tf([Kp * Kd, Kp, Kp * Ki], [1, 0]) * control.tf(num, den)
    gm, pm, sm, wpc, wgc, _ = control.stability_margins(L)
    assert r.stable and math.isinf(r.noise_gain)
    assert r.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=0.01)
    assert r.phase_margin_deg == pytest.approx(pm, abs=0.01)
    assert r.delay_margin_samples * arm.Ts == pytest.approx(math.radians(pm) / wgc, rel=1e-4)


# ------------------------------------------------------------------ perturbation
def test_perturbation_moves_what_it_names():
    lens = get_model("lens")
    p = perturb(lens, Perturbation(gain=1.2, frequency=0.9, damping=0.5, extra_delay=1))
    assert p.delay_samples == lens.delay_samples + 1 and p.Ts == lens.Ts
    w0 = 2 * math.pi * 60.0
    poles = np.roots(p.den)
    assert np.abs(poles) == pytest.approx([0.9 * w0] * 2, rel=1e-9)
    assert -poles[0].real / abs(poles[0]) == pytest.approx(0.125, rel=1e-9)
    assert p.num[0] / p.den[0] == pytest.approx(1.2 * lens.num[0], rel=1e-12)
    assert perturb(lens, Perturbation()) is lens
    # a state-space plant with several outputs: the feedback path, zeros moved too
    arm = get_model("arm")
    q = perturb(arm, Perturbation(frequency=1.1, zero_frequency=0.9))
    z0 = np.roots(arm.tf(0)[0])
    z1 = np.roots(np.asarray(q.num))
    assert np.sort(np.abs(z1)) == pytest.approx(np.sort(np.abs(z0)) * 0.9, rel=1e-8)
    assert q.output_names == arm.output_names[:1]
    with pytest.raises(ConfigError, match="gain"):
        Perturbation(gain=0.0)
    with pytest.raises(ConfigError, match="damping"):
        UncertaintySet(damping=1.5)


def test_uncertainty_set_members():
    lens = get_model("lens")
    ps = DEFAULT_UNCERTAINTY.perturbations(lens)
    assert ps[0].nominal and len(ps) == 3 * 3 * 2 * 2    # no zeros: zero factor fixed
    assert {p.zero_frequency for p in ps} == {1.0}
    arm = DEFAULT_UNCERTAINTY.perturbations(get_model("arm"))
    assert len(arm) == 3 * 3 * 3 * 2 * 2


# ------------------------------------------------------------------ constraints
@pytest.mark.parametrize("kw, match", [
    ({"min_gm_db": -1.0}, "min_gm_db"), ({"min_pm_deg": 90.0}, "min_pm_deg"),
    ({"max_ms": 1.0}, "max_ms"), ({"min_delay_margin": float("nan")}, "min_delay_margin"),
])
def test_constraints_validate(kw, match):
    with pytest.raises(ConfigError, match=match):
        MarginConstraints(**kw)


@pytest.mark.parametrize("flag, value", [("--min-gm", "-3"), ("--min-pm", "95"),
                                         ("--max-ms", "0.5"), ("--min-delay-margin", "inf")])
def test_constraint_flags_are_one_line_exit_2(capsys, flag, value):
    assert main(["design", "lpp", f"{flag}={value}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and flag in err


def independent_margins(model: PlantModel, Kpz, az, bz, cz):
    """GM, PM, Ms of the lens loop by python-control on its own transfer functions."""
    plant = zoh(model)
    ctrl = an.lens_controller(Kpz, az, bz, cz)
    gm, pm, sm, *_ = control.stability_margins(pc_loop(plant, ctrl), method="frd")
    return 20 * math.log10(gm), pm, 1 / sm


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_lens_automatic_tau_is_the_fastest_that_meets_the_constraints():
    lens = get_model("lens")
    c = MarginConstraints()
    ch = choose_lens_tau(lens, c)
    assert 4.5e-3 < ch.value < 7e-3                  # near the paper's 6 ms
    d = ch.design
    gm, pm, ms = independent_margins(lens, d.Kpz, d.az, d.bz, d.cz)
    assert gm >= 10 - 0.02 and pm >= 40 - 0.05 and ms <= 1.7 + 0.005
    r = ch.candidate.robustness
    assert r.delay_margin_samples >= 3 and not c.violations(r)
    assert ch.candidate.robust_stable
    faster = design_lens(lens, ch.value * 0.99)
    assert c.violations(loop_robustness(zoh(lens), lens_ctrl(faster)))
    # stable on every member of the uncertainty set
    for p in DEFAULT_UNCERTAINTY.perturbations(lens):
        pl = zoh(perturb(lens, p))
        assert np.max(np.abs(an.closed_loop_poles(pl, lens_ctrl(d)))) < 1


def test_impossible_constraints_fail_naming_the_best(capsys):
    with pytest.raises(ConstraintsNotMet, match="best reachable: tau = .* with GM") as ei:
        choose_lens_tau(get_model("lens"), MarginConstraints(min_pm_deg=89.0))
    assert ei.value.best is not None and ei.value.best.robustness is not None
    assert main(["design", "lpp", "--min-pm", "89"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "best reachable" in err and "PM" in err


def test_lens_bootstrap_meets_the_constraints_on_the_corners():
    lens = get_model("lens")
    b = bootstrap_lens_tau(lens)
    a = choose_lens_tau(lens)
    assert b.value > a.value and b.bootstrap
    c = MarginConstraints()
    u = DEFAULT_UNCERTAINTY
    for p in u.perturbations(lens):
        if p.damping == u.damping and p.extra_delay == u.extra_delay and p.gain != 1.0 \
                and p.frequency != 1.0:
            r = loop_robustness(zoh(perturb(lens, p)), lens_ctrl(b.design))
            assert not c.violations(r), p.label()


@pytest.mark.slow
@pytest.mark.parametrize("chooser", [choose_pid_pole, bootstrap_pid_pole])
def test_pid_automatic_pole_on_the_arm(chooser):
    arm = get_model("arm")
    ch = chooser(arm)
    d = ch.design
    ctrl = an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts)
    plant = zoh(arm)
    gm, pm, sm, *_ = control.stability_margins(pc_loop(plant, ctrl), method="frd")
    assert abs(20 * math.log10(gm)) >= 10 - 0.02 and abs(pm) >= 40 - 0.05
    assert 1 / sm <= 1.7 + 0.005
    faster = design_digital_pid(lowfreq_onemass(arm), ch.value * 1.01)
    r = loop_robustness(plant, an.pid_controller(faster.Kp, faster.Ki, faster.Kd,
                                                 faster.alpha, faster.beta, faster.Ts))
    if chooser is choose_pid_pole:
        assert MarginConstraints().violations(r)


@pytest.mark.slow
def test_cli_reports_margins_everywhere(capsys):
    def j(*argv):
        assert main(list(argv) + ["--json"]) == 0
        return json.loads(capsys.readouterr().out)
    keys = {"gain_margin_db", "phase_margin_deg", "ms", "modulus_margin",
            "delay_margin_samples", "bandwidth_hz", "noise_gain", "gain_crossover_hz",
            "phase_crossover_hz"}
    for argv in (["design", "lpp"], ["design", "lpp", "--tau", "0.006"],
                 ["design", "pzc", "--tau", "0.006"], ["design", "tustin"],
                 ["design", "pid", "--plant", "arm-onemass", "--pole", "-200"],
                 ["design", "pid", "--digital", "--pole", "-200"]):
        r = j(*argv)
        assert keys <= set(r["margins"]), argv
        assert isinstance(r["warnings"], list) and "violations" in r
    r = j("design", "lpp")
    assert r["rule"] == "margins" and r["violations"] == []
    assert r["automatic"]["constraints"]["max_ms"] == 1.7
    r = j("design", "lpp", "--radius", "0.9")
    assert r["rule"] == "radius" and r["tau"] == pytest.approx(2.2493e-3, abs=1e-7)
    assert r["margins"]["ms"] > 2.3 and r["violations"]
    r = j("design", "pid", "--digital")
    assert r["rule"] == "margins" and r["violations"] == []
    assert main(["design", "lpp", "--tau", "0.006"]) == 0
    out = capsys.readouterr().out
    assert "margins: gain 13.86 dB, phase 46.8 deg, Ms 1.594" in out
    assert "meets GM >= 10 dB" in out
