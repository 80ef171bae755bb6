"""SAC with the designed PFC on the paddle (Tanemura-Chida Secs. 2.2, 5.4, 5.5;
docs/design-notes.md)."""
import math

import numpy as np
import pytest

from drive_emulator.control.sac import (SACLoop, SACParams, simulate_sac_continuous,
                                        simulate_sac_discrete, square_wave)
from protocol.catalog import PADDLE_VARIANTS, get_model
from protocol.errors import ConfigError, DesignError, UnknownNameError
from tuner.design.pfc import PFCDesigner, paper_desired_model, paper_initial_pfc
from tuner.design.sac_design import (antiresonance, offset_ref_scale, paper_reference_model,
                                     sac_parameter_set, vibratory_rms)

GP = get_model("paddle", "P2").tf(0)
TS = 2e-3


@pytest.fixture(scope="module")
def designed():
    return PFCDesigner("descriptor").design(*GP, *paper_desired_model(), *paper_initial_pfc())


@pytest.fixture(scope="module")
def params(designed):
    return SACParams.from_dict(sac_parameter_set(designed.num, designed.den))


@pytest.fixture(scope="module")
def low_gain():
    return SACParams.from_dict(sac_parameter_set(*paper_initial_pfc(2.0)))   # Eq. 45, b = 2


def test_parameter_set_round_trip(params):
    d = params.to_dict()
    assert SACParams.from_dict(d).to_dict() == d
    # Eqs. 49-52
    wn = 0.8 * 2 * math.pi
    assert d["Gm_b0"] == pytest.approx(wn * wn) and d["Gm_a1"] == pytest.approx(1.414 * wn)
    assert [d[f"Gamma_P_{i}"] for i in range(4)] == [10, 1, 1, 0.1]
    assert [d[f"Gamma_I_{i}"] for i in range(4)] == [100, 1, 1, 1]
    assert [d[f"k_I0_{i}"] for i in range(4)] == [-20, 0, 0, 1]
    assert (d["sigma_1"], d["sigma_2"]) == (1e-2, 1e-5)
    assert all(isinstance(v, float) for v in d.values())
    assert SACParams.from_dict(d) == params
    with pytest.raises(ValueError):
        params.gamma_p[0] = 5.0                     # the set is immutable


@pytest.mark.parametrize("change, err, match", [
    ({"bogus": 1.0}, UnknownNameError, "bogus"),
    ({"Gamma_P_0": 0.0}, ConfigError, "Gamma_P_0"),
    ({"Gamma_I_3": -1.0}, ConfigError, "Gamma_I_3"),
    ({"sigma_1": 0.0}, ConfigError, "sigma_1"),
    ({"sigma_2": -1e-3}, ConfigError, "sigma_2"),
    ({"ref_scale": 0.0}, ConfigError, "ref_scale"),
    ({"Gf_a0": -5.0}, ConfigError, "Hurwitz"),
    ({"Gm_a1": -1.0}, ConfigError, "Hurwitz"),
    ({"k_I0_2": float("nan")}, ConfigError, "finite"),
    ({"Gamma_P_4": 1.0}, ConfigError, "Gamma_P_4"),
])
def test_bad_parameter_sets_are_refused(params, change, err, match):
    d = params.to_dict()
    d.update(change)
    with pytest.raises(err, match=match):
        SACParams.from_dict(d)


def test_missing_parameter_is_refused(params):
    d = params.to_dict()
    del d["k_I0_3"]
    with pytest.raises(ConfigError, match="k_I0_3"):
        SACParams.from_dict(d)


def test_sac_parameter_set_validation():
    with pytest.raises(ConfigError, match="gamma_p"):
        sac_parameter_set(*paper_initial_pfc(), gamma_p=(1.0, 1.0))
    with pytest.raises(ConfigError, match="strictly proper"):
        sac_parameter_set([1.0, 2.0], [1.0, 3.0])


def test_first_samples_follow_eqs_5_to_8(params):
    loop = SACLoop.from_parameter_set(params.to_dict(), TS)
    u0 = loop.step(0.0, 1.0)
    # x_m = 0, x_f = 0, e_a = 0: z = [0, 0, 0, u_m], k = k_I(0) -> u_p = k_u u_m = 1
    assert u0 == pytest.approx(1.0)
    assert loop.k_I == pytest.approx(params.k_i0 * (1 - TS * params.sigma_2))
    y_m = float(loop.c_m @ loop.x_m)
    y_f = float(loop.c_f @ loop.x_f)
    e_a = 0.3 + y_f - y_m
    z = np.r_[e_a, loop.x_m, 1.0]
    k_I = loop.k_I.copy()
    k = -params.gamma_p * z * e_a + k_I
    u1 = loop.step(0.3, 1.0)
    assert u1 == pytest.approx(k @ z)
    sig = e_a ** 2 / (1 + e_a ** 2) * params.sigma_1 + params.sigma_2
    assert loop.k_I == pytest.approx(k_I + TS * (-params.gamma_i * z * e_a - sig * k_I))
    loop.reset()
    assert np.all(loop.x_m == 0) and loop.k_I == pytest.approx(params.k_i0)


def test_square_wave():
    assert square_wave(np.array([0.0, 24.99, 25.0, 49.99, 50.0])).tolist() == [1, 1, -1, -1, 1]


@pytest.mark.slow
@pytest.mark.parametrize("variant, factor", [("P2", 5.0), ("P1", 5.0), ("P3", 3.0)])
def test_vibratory_input_suppressed(params, low_gain, variant, factor):
    plant = PADDLE_VARIANTS[variant]
    w = antiresonance(plant.J2, plant.K)
    assert w == pytest.approx({"P1": 7.56, "P2": 11.74, "P3": 15.67}[variant], abs=0.01)
    good = simulate_sac_discrete(params, plant, 100.0)
    bad = simulate_sac_discrete(low_gain, plant, 100.0)
    ratio = vibratory_rms(bad.u_p, TS, w) / vibratory_rms(good.u_p, TS, w)
    assert ratio >= factor, f"{variant}: only {ratio:.2f}x"
    # both track: e_a small at the end of each half period
    assert abs(good.e_a[-1]) < 1e-2 and abs(bad.e_a[-1]) < 1e-2


@pytest.mark.slow
def test_discrete_matches_continuous(params, low_gain):
    plant = PADDLE_VARIANTS["P2"]
    w = antiresonance(plant.J2, plant.K)
    for p in (params, low_gain):
        c = simulate_sac_continuous(p, plant, 30.0)
        d = simulate_sac_discrete(p, plant, 30.0)
        for sig in ("u_p", "y_p", "e_a"):
            a, b = getattr(d, sig), getattr(c, sig)
            assert np.linalg.norm(a - b) / np.linalg.norm(b) < 0.05, sig
        assert vibratory_rms(d.u_p, TS, w) == pytest.approx(vibratory_rms(c.u_p, TS, w),
                                                            rel=0.05)


@pytest.mark.slow
def test_offset_and_its_compensation(designed):
    plant = PADDLE_VARIANTS["P2"]
    ratio = designed.offset_ratio                   # Gp(0)/Ga(0), design notes: 0.838
    plain = SACParams.from_dict(sac_parameter_set(designed.num, designed.den))
    scale = offset_ref_scale(*GP, designed.num, designed.den)
    assert scale == pytest.approx(1 / ratio)
    comp = SACParams.from_dict(sac_parameter_set(designed.num, designed.den, ref_scale=scale))
    a = simulate_sac_discrete(plain, plant, 25.0)
    b = simulate_sac_discrete(comp, plant, 25.0)
    assert a.y_p[-1] == pytest.approx(ratio, rel=0.01)   # settles short of the command 1
    assert b.y_p[-1] == pytest.approx(1.0, rel=0.01)     # compensated: on the command


def test_offset_scale_refuses_negative_ratio():
    with pytest.raises(DesignError):
        offset_ref_scale([1.0], [1.0, 1.0], [-2.0], [1.0, 1.0])


def test_vibratory_rms_picks_the_band():
    t = np.arange(0, 20, TS)
    u = np.sin(11.74 * t) + np.sin(2.0 * t)
    assert vibratory_rms(u, TS, 11.74) == pytest.approx(1 / math.sqrt(2), rel=0.05)
    assert vibratory_rms(np.sin(2.0 * t), TS, 11.74) < 0.02
    with pytest.raises(ConfigError):
        vibratory_rms(u, TS, 11.74, rel_band=1.5)


def test_reference_model_eq49():
    num, den = paper_reference_model()
    assert np.polyval(num, 0) / np.polyval(den, 0) == pytest.approx(1.0)
    assert np.roots(den).real == pytest.approx([-0.707 * 0.8 * 2 * math.pi] * 2)


def test_loop_rejects_bad_ts(params):
    with pytest.raises(ConfigError, match="Ts"):
        SACLoop(params, 0.0)


@pytest.mark.slow
def test_ideal_derivative_is_close_to_the_filtered_one(params):
    # tau = 0: the PD loop of Eq. 41's model (ideal derivative); tau = 1 ms barely differs
    plant = PADDLE_VARIANTS["P2"]
    a = simulate_sac_continuous(params, plant, 5.0, tau=0.0)
    b = simulate_sac_continuous(params, plant, 5.0, tau=1e-3)
    assert np.linalg.norm(a.y_p - b.y_p) / np.linalg.norm(b.y_p) < 0.01
    assert np.linalg.norm(a.u_p - b.u_p) / np.linalg.norm(b.u_p) < 0.02
