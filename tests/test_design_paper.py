"""Urakawa (PZC + LPP) printed values, as docs/design-notes.md says to read them.

Each printed number is compared within its printed precision: half a unit of its last
printed digit. Where the paper's *inputs* are themselves rounded (the sec. 2.3 plant fit,
the printed oscillating poles), the output is computed over the rounding box of the
inputs and the printed value must fall inside the resulting interval (plus half a digit).
Documented discrepancies are asserted as documented.
"""
import itertools
import math

import numpy as np
import pytest

from protocol.catalog import get_model
from tuner.design import analysis as an
from tuner.design.cdm import cdm_poles, to_z
from tuner.design.direct import (pid_triple_pole, pzc_alpha_beta, reference_zeros)
from tuner.design.discrete import zoh
from tuner.design.lpp import (design_digital_pid, design_lens, digital_pid_alpha_beta,
                              lens_structure, stability_bound)
from tuner.design.pzc import digital_pzc
from tuner.design.pzc import reference_zeros as lens_reference_zeros
from tuner.design.tustin import design_tustin


def half_ulp(printed: str) -> float:
    """Half a unit of the last printed digit of ``printed``."""
    s = printed.strip().lstrip("+-")
    if "e" in s.lower():
        mant, exp = s.lower().split("e")
        dec = len(mant.split(".")[1]) if "." in mant else 0
        return 0.5 * 10.0 ** (int(exp) - dec)
    dec = len(s.split(".")[1]) if "." in s else 0
    return 0.5 * 10.0 ** (-dec)


def assert_printed(value: float, printed: str, what: str = "") -> None:
    tol = half_ulp(printed) * (1 + 1e-9)
    assert abs(value - float(printed)) <= tol, f"{what}: {value!r} vs printed {printed}"


def assert_in_box(f, inputs: dict, printed: str, what: str = "") -> None:
    """``printed`` lies in [min, max] of f over the rounding box of the printed inputs."""
    names = list(inputs)
    corners = []
    for signs in itertools.product((-1.0, 1.0), repeat=len(names)):
        kw = {n: float(inputs[n]) + s * half_ulp(inputs[n]) for n, s in zip(names, signs)}
        corners.append(f(**kw))
    lo, hi = min(corners), max(corners)
    h = half_ulp(printed)
    assert lo - h <= float(printed) <= hi + h, f"{what}: printed {printed} not in [{lo}, {hi}]"


@pytest.fixture(scope="module")
def lens():
    return get_model("lens")


# ------------------------------------------------------------------- Eq. 5 and Table 1
def test_eq5_zoh_plant(lens):
    p = zoh(lens)
    assert_printed(p.num[0], "1.8879e-3")
    assert_printed(p.num[1], "1.8761e-3")
    assert_printed(p.den[1], "-1.9799")
    assert_printed(p.den[2], "0.9813")


TABLE1 = {  # tau: Kpz, az, bz, cz, q1, q2, q3
    0.006: ("2.6979", "-0.8214", "-1.9653", "0.9662", "0.0615", "0.1829", "-0.1552"),
    0.004: ("8.3740", "-0.6598", "-1.9431", "0.9448", "0.0558", "0.2875", "-0.2222"),
    0.003: ("20.5926", "-0.3842", "-1.9243", "0.9268", "0.0010", "0.4045", "-0.3053"),
    0.0023: ("72.7533", "0.6357", "-1.9022", "0.9062", "-0.2607", "0.4522", "-0.7011"),
    0.0022: ("104.5798", "1.2349", "-1.8977", "0.9021", "-0.2891", "0.3798", "-1.2242"),
}


@pytest.mark.parametrize("tau", sorted(TABLE1))
def test_table1(lens, tau):
    d = design_lens(lens, tau)
    Kpz, az, bz, cz, q1, q2, q3 = TABLE1[tau]
    for v, s, name in ((d.Kpz, Kpz, "Kpz"), (d.az, az, "az"), (d.bz, bz, "bz"),
                       (d.cz, cz, "cz")):
        assert_printed(v, s, f"{name} at tau={tau}")
    q = d.determined_poles
    assert q.size == 3
    pair, real = q[:2], q[2]                     # q1 +/- j q2 one pair, q3 the real one
    assert pair[0] == np.conj(pair[1])
    assert real.imag == 0.0
    assert_printed(pair[0].real, q1, f"q1 at tau={tau}")
    assert_printed(abs(pair[0].imag), q2, f"q2 at tau={tau}")
    assert_printed(real.real, q3, f"q3 at tau={tau}")


def test_tau6_poles(lens):
    s = cdm_poles(0.006)
    for p, (re, im) in zip(s[::2], (("-416.7", "573.5"), ("-416.7", "135.4"))):
        assert_printed(p.real, re)
        assert_printed(p.imag, im)
    z = design_lens(lens, 0.006).assigned_poles
    np.testing.assert_allclose(z, to_z(s, 1e-4))
    assert_printed(z[0].real, "0.9576")
    assert_printed(z[0].imag, "0.055")
    assert_printed(z[2].real, "0.9591")
    assert_printed(z[2].imag, "0.013")


def test_stability_bound(lens):
    b = stability_bound(lens_structure(lens))
    assert_printed(b.tau_bound * 1e3, "2.2314")
    assert abs(np.max(np.abs(b.determined_poles)) - 1.0) < 1e-6
    # the paper's reading of Table 1: 2.3 ms stable, 2.2 ms unstable
    assert design_lens(lens, 0.0023).max_determined_radius < 1.0
    assert design_lens(lens, 0.0022).max_determined_radius > 1.0


def test_stability_bound_radius(lens):
    st = lens_structure(lens)
    b = stability_bound(st, radius=0.8)
    assert b.tau_bound > stability_bound(st).tau_bound
    assert abs(st.determined_radius(b.tau_bound) - 0.8) < 1e-6


# ------------------------------------------------------------------- PZC (Eqs. 15-17)
def test_pzc_both_conventions(lens):
    d = design_lens(lens, 0.006)
    z = digital_pzc(d)
    assert_printed(z.dz, "0.8085")
    assert_printed(z.ez, "-0.7901")
    assert_printed(z.dz_scaled, "2.1813")
    assert_printed(z.ez_scaled, "-2.1315")
    np.testing.assert_allclose(z.zeros[:2], d.assigned_poles[:2], rtol=1e-12)
    zz = lens_reference_zeros(d.bz, d.cz)        # without FF: 0.9826 +/- 0.0249j
    assert_printed(zz[0].real, "0.9826")
    assert_printed(abs(zz[0].imag), "0.0249")


def test_step_metrics_with_and_without_ff(lens):
    d = design_lens(lens, 0.006)
    z = digital_pzc(d)
    r0 = an.simulate_lens_loop(lens, d.Kpz, d.az, d.bz, d.cz, duration=0.05)
    r1 = an.simulate_lens_loop(lens, d.Kpz, d.az, d.bz, d.cz, z.dz, z.ez, duration=0.05)
    m0 = an.step_metrics(r0.t, r0.y[0], 1.0)
    m1 = an.step_metrics(r1.t, r1.y[0], 1.0)
    assert 7.0 < m0.overshoot_pct < 9.5          # "about 8 %"
    assert m1.overshoot_pct < 0.1
    assert abs(r1.y[0, -1] - 1.0) < 1e-3          # integral action


# ------------------------------------------------------------------- Tustin (sec. 3.4)
def test_tustin(lens):
    t = design_tustin(lens, 0.006)
    for v, s in ((t.Kp, "2.5477"), (t.a, "1478.2"), (t.b, "380.8"), (t.c, "99625"),
                 (t.d, "0.8017"), (t.e, "215.5"), (t.Kpz, "2.4181"), (t.az, "-0.8624"),
                 (t.bz, "-1.9617"), (t.cz, "0.9626"), (t.dz_scaled, "1.9276")):
        assert_printed(v, s)
    # printed ez = -1.8675 is a digit slip for -1.8765 (design notes)
    assert_printed(t.ez_scaled, "-1.8765")
    assert abs(t.ez_scaled - -1.8675) > 5e-3
    # the 4 continuous poles assigned exactly
    np.testing.assert_allclose(t.s_poles, cdm_poles(0.006))
    assert t.s_determined.size == 0
    # closed-loop poles of the digital loop with the 3-sample delay
    cl = t.closed_loop_poles
    dom = sorted([p for p in cl if p.imag > 0 and p.real > 0.9], key=lambda p: p.imag)
    assert len(dom) == 2
    assert_printed(dom[0].real, "0.9674")
    assert_printed(dom[0].imag, "0.0172")
    assert_printed(dom[1].real, "0.9670")
    assert_printed(dom[1].imag, "0.0719")
    assert_printed(t.z_zeros[0].real, "0.9576")
    assert_printed(abs(t.z_zeros[0].imag), "0.0550")


def test_tustin_overshoots_more_than_lpp(lens):
    t = design_tustin(lens, 0.006)
    d = design_lens(lens, 0.006)
    z = digital_pzc(d)
    rt = an.simulate_lens_loop(lens, t.Kpz, t.az, t.bz, t.cz, t.dz, t.ez)
    rl = an.simulate_lens_loop(lens, d.Kpz, d.az, d.bz, d.cz, z.dz, z.ez)
    assert an.step_metrics(rt.t, rt.y[0], 1.0).overshoot_pct > \
        2 * an.step_metrics(rl.t, rl.y[0], 1.0).overshoot_pct


# ------------------------------------------------------------------- sec. 2.3
def test_sec23_gains():
    d = pid_triple_pole(745.3, 0.2268, 300)
    assert_in_box(lambda Gp, T0: pid_triple_pole(Gp, T0, 300).Kp,
                  {"Gp": "745.3", "T0": "0.2268"}, "82.15", "Kp (sec. 2.3 plant fit)")
    assert_printed(d.Ki, "100")
    assert_printed(d.Kd, "0.003317")
    np.testing.assert_allclose(d.poles, [-300] * 3, atol=0.02)     # triple root
    z0 = reference_zeros(d.Ki, d.Kd, 0.0, 0.0)
    assert_printed(z0[0].real, "-150.7")
    assert_printed(abs(z0[0].imag), "86.2")
    a, b = pzc_alpha_beta(d.Ki, d.Kd, (-300.0, -300.0))
    assert_printed(a, "0.3333")
    assert_printed(b, "0.6650")


def test_sec23_pzc_zeros_at_minus_300():
    d = pid_triple_pole(745.3, 0.2268, 300)
    np.testing.assert_allclose(reference_zeros(d.Ki, d.Kd, d.alpha, d.beta), [-300, -300],
                               rtol=1e-6)


# ------------------------------------------------------------------- sec. 4.1
def test_sec41_continuous():
    d = pid_triple_pole(71.07, 0.2067, 200)
    assert_printed(d.Ki, "66.7")
    assert_printed(d.Kd, "0.00496")
    assert_printed(d.alpha, "0.333")
    assert_printed(d.beta, "0.664")
    assert_printed(d.Kp, "349.0")
    # printed Kp = 604.1 is 1.7309 x ours (design notes)
    assert abs(604.1 / d.Kp - 1.7309) < 0.05 / d.Kp + 0.5e-4
    # PZC on the oscillating pole -2.76 +/- 101.18j (printed to 0.01)
    f_a = lambda re, im: pzc_alpha_beta(d.Ki, d.Kd, complex(re, im))[0]  # noqa: E731
    f_b = lambda re, im: pzc_alpha_beta(d.Ki, d.Kd, complex(re, im))[1]  # noqa: E731
    assert_in_box(f_a, {"re": "-2.76", "im": "101.18"}, "0.9640", "alpha")
    assert_in_box(f_b, {"re": "-2.76", "im": "101.18"}, "-0.3121", "beta")


def test_sec41_oscillating_pole_of_the_arm():
    d = pid_triple_pole(71.07, 0.2067, 200)
    # exact-fit variant: the published -2.76 +/- 101.18j to every digit
    p = an.oscillating_pair(an.continuous_pid_poles(get_model("arm-exact"), d.Kp, d.Ki,
                                                    d.Kd))
    assert_printed(p.real, "-2.76")
    assert_printed(p.imag, "101.18")
    # default variant: -2.760 +/- 101.167j (101.17, one digit from the printed 101.18)
    p = an.oscillating_pair(an.continuous_pid_poles(get_model("arm"), d.Kp, d.Ki, d.Kd))
    assert_printed(p.real, "-2.76")
    assert abs(p.imag - 101.18) < 0.02


# ------------------------------------------------------------------- sec. 4.2
@pytest.fixture(scope="module")
def digital():
    return design_digital_pid(get_model("arm-onemass"), -200)


def test_sec42_digital_gains(digital):
    d = digital
    assert_printed(d.Ki, "61.7")
    assert_printed(d.alpha, "0.398")
    assert_printed(d.Kp, "192.1")
    assert abs(332.5 / d.Kp - 1.7309) < 0.05 / d.Kp + 0.5e-4     # printed Kp = 1.7309 x
    # Kd: printed 0.00571, ours 0.0057045 (0.1 % low, half a digit outside its rounding)
    assert abs(d.Kd - 0.00571) < 1e-5
    assert_printed(d.Kd, "0.0057045")
    # printed beta = 0.6756 does not reproduce: a double zero at exp(-200 T) needs 0.7557
    assert_printed(d.beta, "0.7557")
    assert abs(d.beta - 0.6756) > 0.05
    zp = math.exp(-200 * 5e-4)
    np.testing.assert_allclose(d.assigned_poles, [zp] * 3)
    num_r = an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts).num_r
    np.testing.assert_allclose(np.roots(num_r), [zp, zp], atol=1e-6)


def test_sec42_pzc(digital):
    d = digital
    # the oscillating pole of the digital loop on the exact-fit arm: -2.49 +/- 98.60j
    plant = zoh(get_model("arm-exact"), d.Ts, d.delay)
    cl = an.closed_loop_poles(plant, an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta,
                                                       d.Ts))
    p = an.oscillating_pair(cl, d.Ts)
    assert_printed(p.real, "-2.49")
    assert_printed(p.imag, "98.60")

    # what reproduces: the digital PZC (zeros at exp(s T)) gives 0.9838 / -0.1100
    def f(re, im, k):
        z = np.exp(complex(re, im) * d.Ts)
        return digital_pid_alpha_beta(d.Ki, d.Kd, d.Ts, z)[k]

    assert_in_box(lambda re, im: f(re, im, 0), {"re": "-2.49", "im": "98.60"}, "0.9838")
    assert_in_box(lambda re, im: f(re, im, 1), {"re": "-2.49", "im": "98.60"}, "-0.1100")
    # the continuous Eq. 4 formula with the digital gains does not
    a_c, b_c = pzc_alpha_beta(d.Ki, d.Kd, complex(-2.49, 98.60))
    assert abs(a_c - 0.9838) > 0.01


def test_exact_arm_digital_loop_has_small_gain_margin(digital):
    d = digital
    m = an.margins(zoh(get_model("arm-exact"), d.Ts, d.delay),
                   an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts))
    assert 0.5 < m.gain_margin_db < 1.3            # design notes: only 0.9 dB
