"""Defining properties of the LPP / PZC design, over random plants, delays and tau."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from protocol.catalog import get_model
from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from tuner.design import analysis as an
from tuner.design.direct import pid_place, pzc_alpha_beta, reference_zeros
from tuner.design.discrete import zoh
from tuner.design.lpp import (design_digital_pid, design_lens, design_lpp, lens_fixed_part,
                              lens_structure, lpp_structure, real_poly)
from tuner.design.pzc import digital_pzc

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def rel_residual(coeffs: np.ndarray, root: complex) -> float:
    """|gamma(p)| / sum |gamma_i| |p|^i: the relative residual of a root."""
    powers = np.abs(root) ** np.arange(coeffs.size - 1, -1, -1)
    return abs(np.polyval(coeffs, root)) / float(np.sum(np.abs(coeffs) * powers))


@st.composite
def stable_plants(draw):
    """A random stable continuous plant of order 1..3 (real or complex poles), Ts, delay."""
    order = draw(st.integers(1, 3))
    poles = []
    while len(poles) < order:
        if order - len(poles) >= 2 and draw(st.booleans()):
            w = draw(st.floats(20.0, 2000.0))
            z = draw(st.floats(0.05, 0.9))
            poles += [complex(-z * w, w * math.sqrt(1 - z * z)),
                      complex(-z * w, -w * math.sqrt(1 - z * z))]
        else:
            poles.append(complex(-draw(st.floats(5.0, 3000.0)), 0.0))
    den = np.real(np.poly(poles))
    gain = draw(st.floats(0.1, 1e3)) * den[-1]
    Ts = draw(st.sampled_from([1e-4, 2e-4, 5e-4, 1e-3]))
    delay = draw(st.integers(0, 4))
    return PlantModel(name="rand", Ts=Ts, delay_samples=delay, num=[gain], den=list(den))


@pytest.mark.slow
@SETTINGS
@given(model=stable_plants(), k=st.floats(15.0, 300.0))
def test_lens_structure_assigned_poles_are_closed_loop_roots(model, k):
    tau = k * model.Ts
    try:
        d = design_lens(model, tau)
    except DesignError:
        assume(False)
    plant = zoh(model)
    n, den = lens_fixed_part(plant)
    alpha = np.array([1.0, d.az])
    beta = d.Kpz * np.array([1.0, d.bz, d.cz])
    gamma = np.polyadd(np.polymul(alpha, den), np.polymul(beta, n))   # Eq. 8
    assert gamma.size - 1 == den.size                                  # degree deg d + 1
    for p in d.assigned_poles:
        assert rel_residual(gamma, p) < 1e-8
    # gamma = P_p (z^nq + Q_p): the determined poles are the remaining roots
    for q in d.determined_poles:
        assert rel_residual(gamma, q) < 1e-6


@SETTINGS
@given(n_alpha=st.integers(0, 2), n_beta=st.integers(0, 3),
       extra=st.integers(0, 4), seed=st.integers(0, 2 ** 31 - 1))
def test_general_builder_places_assigned_poles(n_alpha, n_beta, extra, seed):
    rng = np.random.default_rng(seed)
    deg_n = int(rng.integers(0, 3))
    deg_d = max(n_beta + deg_n - n_alpha, n_beta + 1) + extra     # proper, n_q >= 0
    n = rng.normal(size=deg_n + 1)
    d = np.concatenate(([1.0], rng.normal(size=deg_d)))
    n_p = n_alpha + n_beta + 1
    poles = []
    while len(poles) < n_p:
        r = rng.uniform(0.1, 0.95)
        if n_p - len(poles) >= 2 and rng.random() < 0.5:
            th = rng.uniform(0.05, 2.5)
            poles += [r * np.exp(1j * th), r * np.exp(-1j * th)]
        else:
            poles.append(complex(rng.uniform(-0.95, 0.95)))
    try:
        sol = design_lpp(n, d, n_alpha, n_beta, poles)
    except DesignError:
        assume(False)
    assume(np.linalg.cond(sol.E) < 1e8)
    gamma = np.polyadd(np.polymul(sol.alpha, d), np.polymul(sol.beta, n))
    gamma = gamma / gamma[0]
    for p in poles:
        assert rel_residual(gamma, p) < 1e-8
    # gamma is exactly P_p (z^nq + Q_p)
    np.testing.assert_allclose(gamma, np.polymul(sol.P_p, sol.Q), rtol=1e-8,
                               atol=1e-8 * np.max(np.abs(gamma)))
    # theta^T E = psi^T (Eq. 11)
    np.testing.assert_allclose(sol.theta @ sol.E, sol.psi, atol=1e-9 * max(
        1.0, float(np.max(np.abs(sol.theta)))))


def test_builder_equals_printed_eq14():
    """E and psi of the general builder are the printed Eq. 13 / Eq. 14 for the lens."""
    model = get_model("lens")
    plant = zoh(model)
    n, d = lens_fixed_part(plant)
    st_ = lpp_structure(n, d, 1, 2)
    a = d[::-1]                                   # ascending: 0 0 0 a3 a4 a5 1
    assert np.all(a[:3] == 0) and a[6] == 1.0
    a3, a4, a5 = a[3:6]
    b0, b1 = n[::-1]
    P = real_poly(design_lens(model, 0.006).assigned_poles)
    P0, P1, P2, P3 = P[::-1][:4]
    E_printed = np.array([
        [0, 0, 0, a3, a4, a5, 1, 0],
        [0, 0, 0, 0, a3, a4, a5, 1],
        [b0, b1, 0, 0, 0, 0, 0, 0],
        [0, b0, b1, 0, 0, 0, 0, 0],
        [0, 0, b0, b1, 0, 0, 0, 0],
        [-P0, -P1, -P2, -P3, -1, 0, 0, 0],
        [0, -P0, -P1, -P2, -P3, -1, 0, 0],
        [0, 0, -P0, -P1, -P2, -P3, -1, 0],
    ])
    psi_printed = np.array([0, 0, 0, P0, P1, P2, P3, 1])
    E, psi = st_.matrices(P)
    np.testing.assert_array_equal(E, E_printed)
    np.testing.assert_array_equal(psi, psi_printed)
    # and the design solves exactly that system (theta = psi^T E^-1)
    theta = np.linalg.solve(E_printed.T, psi_printed)
    dl = design_lens(model, 0.006)
    np.testing.assert_allclose([theta[2 + 2] / theta[1], theta[0] / theta[1]],
                               [dl.Kpz, dl.az], rtol=1e-12)


@pytest.mark.slow
@SETTINGS
@given(model=stable_plants(), k=st.floats(20.0, 200.0),
       r=st.floats(0.3, 0.99), th=st.floats(0.0, 0.5))
def test_digital_pzc_zeros_land_where_asked(model, k, r, th):
    try:
        d = design_lens(model, k * model.Ts)
    except DesignError:
        assume(False)
    z = complex(r * math.cos(th), r * math.sin(th))
    pz = digital_pzc(d, z)
    ctrl = an.lens_controller(d.Kpz, d.az, d.bz, d.cz, pz.dz, pz.ez)
    got = np.sort_complex(np.roots(ctrl.num_r))
    want = np.sort_complex(np.array([z, z.conjugate()]))
    assert np.max(np.abs(got - want)) < 1e-6 * max(1.0, abs(z)) + (1e-4 if th < 1e-3 else 0)
    # the scaled convention is Kpz x the normalised one
    assert pz.dz_scaled == pytest.approx(d.Kpz * pz.dz)
    assert pz.ez_scaled == pytest.approx(d.Kpz * pz.ez)


@SETTINGS
@given(Gp=st.floats(1.0, 1e3), T0=st.floats(0.01, 1.0), p=st.floats(10.0, 1000.0),
       zr=st.floats(-500.0, -1.0), zi=st.floats(0.0, 500.0))
def test_continuous_pzc_zeros_and_triple_pole(Gp, T0, p, zr, zi):
    assume(3 * p * T0 > 1.01)
    Kp, Ki, Kd = pid_place(Gp, T0, [-p, -p, -p])
    c = np.array([T0, 1 + Kp * Kd * Gp, Kp * Gp, Kp * Ki * Gp])     # Eq. 3 denominator
    assert rel_residual(c, -p) < 1e-8
    a, b = pzc_alpha_beta(Ki, Kd, complex(zr, zi))
    z = reference_zeros(Ki, Kd, a, b)
    want = np.sort_complex(np.array([complex(zr, zi), complex(zr, -zi)]))
    err = np.max(np.abs(np.sort_complex(z) - want))
    assert err < 1e-6 * abs(complex(zr, zi)) + (1e-3 * abs(zr) if zi < 1e-3 * abs(zr) else 0)


@pytest.mark.slow
@SETTINGS
@given(T0=st.floats(0.05, 0.5), p=st.floats(50.0, 400.0), delay=st.integers(0, 3),
       zr=st.floats(-50.0, -1.0), zi=st.floats(10.0, 300.0))
def test_digital_pid_properties(T0, p, delay, zr, zi):
    model = get_model("arm-onemass", T0=T0)
    try:
        d = design_digital_pid(model, -p, delay=delay, zeros=complex(zr, zi))
    except DesignError:
        assume(False)
    plant = zoh(model, d.Ts, d.delay)
    ctrl = an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts)
    # assigned triple pole: root of the characteristic polynomial den_c d_p z^delay + n_y n_p
    den = np.polymul(np.polymul(ctrl.den, plant.den),
                     np.concatenate(([1.0], np.zeros(delay))))
    gamma = np.polyadd(den, np.polymul(ctrl.num_y, plant.num))
    zp = math.exp(-p * d.Ts)
    assert rel_residual(gamma, zp) < 1e-8
    assert np.polyval(np.polyder(gamma), zp) == pytest.approx(0.0, abs=1e-6 * np.sum(
        np.abs(gamma)))                                               # multiple root
    zz = np.exp(complex(zr, zi) * d.Ts)
    got = np.sort_complex(np.roots(ctrl.num_r))
    assert np.max(np.abs(got - np.sort_complex(np.array([zz, zz.conjugate()])))) < 1e-7


def test_cdm_coefficients_and_poles():
    from tuner.design.cdm import cdm_coefficients, cdm_poles

    tau = 0.006
    a = cdm_coefficients(tau, (2.5, 2.0, 2.0))
    np.testing.assert_allclose(a, [1.0, tau, tau ** 2 / 2.5, tau ** 3 / (2.0 * 2.5 ** 2),
                                   tau ** 4 / (2.0 * 2.0 ** 2 * 2.5 ** 3)], rtol=1e-15)
    for p in cdm_poles(tau):
        assert rel_residual(a[::-1], p) < 1e-12
    # poles scale as 1/tau
    np.testing.assert_allclose(cdm_poles(0.003), 2 * cdm_poles(0.006), rtol=1e-14)


def test_wrong_number_of_assigned_poles():
    st_ = lpp_structure([1.0, 0.5], [1.0, -1.5, 0.7, 0.0], 1, 2)
    with pytest.raises(DesignError, match="assigns exactly 4 poles; got 5"):
        st_.solve([0.5, 0.5, 0.5, 0.5, 0.5])
    with pytest.raises(DesignError, match="assigns exactly 4 poles; got 3"):
        st_.solve([0.5, 0.5, 0.5])
    with pytest.raises(DesignError, match="conjugate"):
        st_.solve([0.5 + 0.1j, 0.5, 0.5, 0.5])
    with pytest.raises(DesignError, match="improper"):
        lpp_structure([1.0, 0.5, 0.1], [1.0, -1.0], 0, 2)
    with pytest.raises(DesignError, match="4 free parameters"):
        lens_structure(get_model("lens"), (2.5, 2.0, 2.0, 2.0))


@pytest.mark.parametrize("tau", [0.0, -0.006, float("nan"), float("inf")])
def test_bad_tau(tau):
    with pytest.raises(ConfigError, match="tau"):
        design_lens(get_model("lens"), tau)


def test_degenerate_structure_is_a_design_error():
    # d(z) = z n(z): beta = -z alpha cancels, a parameter has no effect
    with pytest.raises(DesignError, match="degenerate"):
        design_lpp([1.0, -0.5], [1.0, -0.5, 0.0], 0, 1, [0.5, 0.5])


def test_common_factor_becomes_a_determined_pole():
    # n and d share z = 1: no parameter can move it, LPP reports it as determined
    sol = design_lpp([1.0, -1.0], np.polymul([1.0, -1.0], [1.0, -1.0, 0.0]), 1, 1,
                     [0.5, 0.5, 0.5])
    assert np.min(np.abs(sol.determined_poles - 1.0)) < 1e-9
