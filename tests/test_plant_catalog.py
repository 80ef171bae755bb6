"""PlantModel JSON round trip, validation, and the catalog against the papers' numbers."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from protocol.catalog import get_model, names, variants
from protocol.errors import ModelError, UnknownNameError
from protocol.plant import PlantModel

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(num=st.lists(finite, min_size=1, max_size=3),
       den_tail=st.lists(finite, min_size=2, max_size=4),
       Ts=st.floats(min_value=1e-6, max_value=1.0), delay=st.integers(0, 10))
def test_tf_json_round_trip(num, den_tail, Ts, delay):
    m = PlantModel(name="u", Ts=Ts, delay_samples=delay, num=num, den=[1.0] + den_tail)
    assert PlantModel.from_json(m.to_json()) == m


@pytest.mark.parametrize("name", names())
def test_catalog_round_trip(name):
    m = get_model(name)
    m2 = PlantModel.from_json(m.to_json())
    assert m2 == m
    num, den = m2.tf()
    assert np.all(np.isfinite(num)) and den[0] == 1.0


@pytest.mark.parametrize("bad, match", [
    (dict(name="x", Ts=0.0, num=[1], den=[1, 1]), "Ts"),
    (dict(name="x", Ts=1e-3, num=[1, 2, 3], den=[1, 1]), "proper"),
    (dict(name="x", Ts=1e-3, num=[float("nan")], den=[1, 1]), "finite"),
    (dict(name="x", Ts=1e-3, delay_samples=-1, num=[1], den=[1, 1]), "delay_samples"),
    (dict(name="x", Ts=1e-3, A=[[0, 1], [0, 0]], B=[[0], [1]], C=[[1, 0, 0]]), "columns"),
    (dict(name="x", Ts=1e-3), "either"),
])
def test_invalid_models_are_refused(bad, match):
    with pytest.raises(ModelError, match=match):
        PlantModel(**bad)


@pytest.mark.parametrize("text, match", [
    ("{", "not valid JSON"), ("[1, 2]", "JSON object"),
    ('{"name": "x", "Ts": 1e-3, "num": [1], "den": [1, 1], "bogus": 1}', "unknown"),
    ('{"name": "x", "num": [1], "den": [1, 1]}', "Ts"),
])
def test_malformed_json(text, match):
    with pytest.raises(ModelError, match=match):
        PlantModel.from_json(text)


def test_unknown_names():
    with pytest.raises(UnknownNameError, match="allowed"):
        get_model("nope")
    with pytest.raises(UnknownNameError, match="P1"):
        get_model("paddle", "P9")
    with pytest.raises(UnknownNameError, match="allowed"):
        get_model("lens", mass=3.0)
    with pytest.raises(ModelError, match="Jm"):
        get_model("arm", Jm=-1.0)


def test_lens_is_eq5_after_zoh():
    # design notes: Eq. 5 is the 10 kHz ZOH of 3.8e5/(s^2 + 2*0.25*w s + w^2), w = 2 pi 60
    from scipy.signal import cont2discrete
    m = get_model("lens")
    num, den = m.tf()
    nd, dd, _ = cont2discrete((num, den), m.Ts, method="zoh")
    nd = np.trim_zeros(nd.ravel(), "f")
    assert nd[0] == pytest.approx(1.8879e-3, abs=5e-8)
    assert nd[1] == pytest.approx(1.8761e-3, abs=5e-8)
    assert dd[1] == pytest.approx(-1.9799, abs=5e-5)
    assert dd[2] == pytest.approx(0.9813, abs=5e-5)
    assert m.delay_samples == 3 and m.Ts == 1e-4


def test_arm_two_mass_low_frequency_asymptote():
    m = get_model("arm")
    p = m.params
    assert 1.0 / (p["Bm"] + p["BL"]) == pytest.approx(71.07, rel=1e-3)
    assert (p["Jm"] + p["JL"]) / (p["Bm"] + p["BL"]) == pytest.approx(0.2067, rel=1e-3)
    num, den = m.tf(0)
    poles = np.roots(den)
    osc = poles[np.argmax(poles.imag)]
    assert abs(osc) / (2 * math.pi) == pytest.approx(23.3, abs=0.1)   # resonance
    fz = np.abs(np.roots(num)).max() / (2 * math.pi)
    assert fz == pytest.approx(16.5, abs=0.1)
    assert m.n_outputs == 2 and m.output_names[1] == "arm_angle"


@pytest.mark.parametrize("variant, zeros, poles, rel", [
    # Tanemura-Chida Eqs. 41-43 (gain 81.02 for all); design notes: Eq. 41 within 0.05 %
    ("P2", (0.0009255, 137.9), ((17.38, 416.6), (6.926, 26.81)), 5e-4),
    ("P1", (0.01193, 57.12), ((20.41, 262.3), (3.928, 17.64)), 2e-3),
    ("P3", (0.001441, 245.4), ((14.24, 540.5), (10.07, 36.79)), 2e-3),
])
def test_paddle_eqs_41_43(variant, zeros, poles, rel):
    m = get_model("paddle", variant)
    num, den = m.tf(0)
    assert num[0] == pytest.approx(81.02, rel=5e-4)
    assert num[1:] / num[0] == pytest.approx(zeros, rel=5e-3)
    expected = np.polymul([1, *poles[0]], [1, *poles[1]])
    assert den == pytest.approx(expected, rel=rel)


def test_paddle_any_length_is_close_to_variants():
    for v in variants("paddle"):
        L = get_model("paddle", v).params["L"]
        smooth = get_model("paddle", f"L={L}")
        exact = get_model("paddle", v)
        assert smooth.tf()[1] == pytest.approx(exact.tf()[1], rel=0.02)
