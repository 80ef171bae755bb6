"""The emulated drive against the design library (tuner/design): the papers' claims,
measured on the simulated loops."""
import numpy as np
import pytest

from drive_emulator.sim import DriveConfig, ServoDrive
from protocol.catalog import get_model
from tuner.design.analysis import (closed_loop_poles, continuous_pid_poles,
                                   oscillating_pair, pid_controller, residual_vibration)
from tuner.design.direct import pid_triple_pole, with_zeros
from tuner.design.discrete import zoh
from tuner.design.lpp import design_digital_pid, design_lens
from tuner.design.pzc import digital_pzc
from tuner.design.tustin import design_tustin

TAU = 0.006


def lens_step_overshoot(params, n=1500):
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=params))
    d.enable()
    d.step(1.0)
    y = d.advance(n)["lens_position"]
    return (y.max() - 1.0) * 100.0, y


@pytest.fixture(scope="module")
def lens_sets():
    d = design_lens(get_model("lens"), TAU)
    ff = digital_pzc(d)
    t = design_tustin(get_model("lens"), TAU)
    base = dict(Kpz=d.Kpz, az=d.az, bz=d.bz, cz=d.cz)
    return {"lpp": dict(base, dz=0.0, ez=0.0), "lpp_ff": dict(base, dz=ff.dz, ez=ff.ez),
            "tustin_ff": dict(Kpz=t.Kpz, az=t.az, bz=t.bz, cz=t.cz, dz=t.dz, ez=t.ez)}


def test_lens_design_matches_table1_and_feedforward(lens_sets):
    p = lens_sets["lpp_ff"]
    # Table 1 (tau = 6 ms) and the normalised FF of docs/design-notes.md
    assert p["Kpz"] == pytest.approx(2.6979, abs=1e-4)
    assert p["az"] == pytest.approx(-0.8214, abs=1e-4)
    assert p["dz"] == pytest.approx(0.8085, abs=1e-4)
    assert p["ez"] == pytest.approx(-0.7901, abs=1e-4)


def test_lens_overshoot_without_and_with_feedforward(lens_sets):
    os_no, y_no = lens_step_overshoot(lens_sets["lpp"])
    os_ff, y_ff = lens_step_overshoot(lens_sets["lpp_ff"])
    assert 7.0 < os_no < 9.0             # "about 8 %" (Fig. 9 dashed)
    assert os_ff < 0.1                   # smooth (Fig. 9 solid)
    assert abs(y_ff[-1] - 1.0) < 1e-3 and abs(y_no[-1] - 1.0) < 1e-3


def test_tustin_with_feedforward_overshoots_more_than_lpp(lens_sets):
    os_t, _ = lens_step_overshoot(lens_sets["tustin_ff"])
    os_l, _ = lens_step_overshoot(lens_sets["lpp_ff"])
    # Fig. 11(b): the delay moved the Tustin poles, its zeros no longer cancel them
    assert os_t > 0.1
    assert os_t > 10 * max(os_l, 1e-3)


def test_the_drive_accepts_the_design_and_refuses_past_the_stability_bound():
    from protocol.errors import DesignError

    d = ServoDrive(DriveConfig(plant="lens", structure="lpp"))
    ok = design_lens(get_model("lens"), 0.0023)
    d.validate_params(dict(Kpz=ok.Kpz, az=ok.az, bz=ok.bz, cz=ok.cz, dz=0.0, ez=0.0))
    bad = design_lens(get_model("lens"), 0.0022)
    with pytest.raises(DesignError, match="unstable"):
        d.validate_params(dict(Kpz=bad.Kpz, az=bad.az, bz=bad.bz, cz=bad.cz, dz=0.0, ez=0.0))
    # the drive's closed-loop poles are exactly the design's (LPP assigned +
    # determined), with the feedforward on: it shares the controller's states
    from drive_emulator.sim.kernel import closed_loop

    ff = digital_pzc(ok)
    d.apply_params(dict(Kpz=ok.Kpz, az=ok.az, bz=ok.bz, cz=ok.cz, dz=ff.dz, ez=ff.ez))
    d.enable()
    A, *_ = closed_loop(d.plant, d._real, d.delay_samples)
    ours = np.sort_complex(np.linalg.eigvals(A)[np.abs(np.linalg.eigvals(A)) > 1e-9])
    theirs = np.sort_complex(np.r_[ok.assigned_poles, ok.determined_poles])
    np.testing.assert_allclose(ours, theirs, atol=1e-6)


# ------------------------------------------------------------------------- arm
MOVE = (1.0, 4.0, 40.0)        # 1 rad, 4 rad/s, 40 rad/s^2: 0.35 s trapezoid


def arm_vibration(params, plant="arm"):
    d = ServoDrive(DriveConfig(plant=plant, structure="pid", params=params))
    d.enable()
    d.start_move(*MOVE)
    s = d.advance(3000)                     # 1.5 s at 0.5 ms
    t = np.arange(3000) * d.Ts
    return residual_vibration(t, s["arm_angle"], 1.0, 0.35 + 0.05)


@pytest.fixture(scope="module")
def arm_designs():
    arm = get_model("arm")
    # continuous-pole (direct method) design, triple pole at -200 rad/s
    c = pid_triple_pole(71.07, 0.2067, 200.0)
    s_osc = oscillating_pair(continuous_pid_poles(arm, c.Kp, c.Ki, c.Kd))
    c_pzc = with_zeros(c, (s_osc, s_osc.conjugate()))
    # digital (LPP) design on the one-mass model, zeros on the digital loop's oscillation
    g = design_digital_pid(get_model("arm-onemass"), -200.0)
    pl = zoh(arm)
    z_osc = oscillating_pair(closed_loop_poles(pl, pid_controller(g.Kp, g.Ki, g.Kd, 0.0, 0.0,
                                                                  pl.Ts)), pl.Ts)
    g_pzc = design_digital_pid(get_model("arm-onemass"), -200.0,
                               zeros=(z_osc, z_osc.conjugate()))
    P = lambda x: dict(Kp=x.Kp, Ki=x.Ki, Kd=x.Kd, alpha=x.alpha, beta=x.beta)  # noqa: E731
    return {"cont": P(c), "cont_pzc": P(c_pzc), "dig": P(g), "dig_pzc": P(g_pzc),
            "s_osc": s_osc}


def test_arm_direct_method_gains_are_the_formulas(arm_designs):
    p, Gp, T0 = 200.0, 71.07, 0.2067
    c = arm_designs["cont"]
    assert c["Kp"] == pytest.approx(3 * p * p * T0 / Gp)
    assert c["Ki"] == pytest.approx(p / 3)
    assert c["Kd"] == pytest.approx((3 * p * T0 - 1) / (c["Kp"] * Gp))
    # design notes: the continuous oscillating pole is -2.76 + 101.18j; PZC alpha, beta
    assert arm_designs["s_osc"] == pytest.approx(-2.76 + 101.18j, abs=0.02)
    assert arm_designs["cont_pzc"]["alpha"] == pytest.approx(0.9640, abs=2e-4)
    assert arm_designs["cont_pzc"]["beta"] == pytest.approx(-0.3121, abs=5e-4)


@pytest.mark.parametrize("design", ["cont", "dig"])
def test_arm_residual_vibration_drops_with_pzc(arm_designs, design):
    v_multi = arm_vibration(arm_designs[design])
    v_pzc = arm_vibration(arm_designs[design + "_pzc"])
    assert v_multi > 1e-3                     # the arm rings after the move (Fig. 17a/21a)
    assert v_multi / v_pzc > 5.0              # several-fold smaller with PZC (Fig. 17b/21b)


def test_arm_exact_variant_runs_the_digital_design(arm_designs):
    v = arm_vibration(arm_designs["dig_pzc"], plant="arm-exact")
    assert np.isfinite(v)
