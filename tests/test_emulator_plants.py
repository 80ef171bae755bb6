"""Emulator plants: exact ZOH against scipy's cont2discrete, perturbation, bad parameters."""
import json
import math

import numpy as np
import pytest
from scipy import signal

from drive_emulator.plants import PLANT_NAMES, discretize_zoh, plant_from_json, plant_model
from drive_emulator.sim import DriveConfig, ServoDrive
from protocol.catalog import PaddleParams
from protocol.errors import ModelError, UnknownNameError
from protocol.plant import PlantModel

CASES = [(n, None) for n in PLANT_NAMES] + [("paddle", "P1"), ("paddle", "P3"),
                                            ("paddle", "L=0.2"), ("arm", "exact")]


@pytest.mark.parametrize("name, variant", CASES)
def test_zoh_matches_cont2discrete(name, variant):
    m = plant_model(name, variant)
    d = discretize_zoh(m)
    A, B, C, D = m.ss()
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), m.Ts, method="zoh")
    np.testing.assert_allclose(d.Ad, Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.Bd, Bd, rtol=1e-10, atol=1e-14 * np.abs(Bd).max())
    np.testing.assert_array_equal(d.Cd, Cd)
    np.testing.assert_array_equal(d.Dd, Dd)
    assert d.output_names == m.output_names


def test_zoh_at_other_rate_and_user_json_model():
    text = json.dumps({"schema": "servotwin.plant/1", "name": "my-axis", "Ts": 1e-4,
                       "delay_samples": 2, "num": [1.0, 3.0e5], "den": [1.0, 188.5, 142122.3],
                       "output_names": ["pos"]})
    m = plant_from_json(text)
    for Ts in (1e-4, 2.5e-4):
        d = discretize_zoh(m, Ts)
        A, B, C, D = m.ss()
        Ad, Bd, *_ = signal.cont2discrete((A, B, C, D), Ts, method="zoh")
        np.testing.assert_allclose(d.Ad, Ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(d.Bd, Bd, rtol=1e-10)
    with pytest.raises(ModelError, match="Ts"):
        discretize_zoh(m, -1.0)
    with pytest.raises(ModelError, match="JSON"):
        plant_from_json("{not json")


def test_lens_zoh_is_eq5():
    num, den = discretize_zoh(plant_model("lens")).tf()
    # Urakawa Eq. 5
    np.testing.assert_allclose(num[1:], [1.8879e-3, 1.8761e-3], rtol=1e-4)
    np.testing.assert_allclose(den, [1.0, -1.9799, 0.9813], atol=5e-5)


def test_paddle_is_the_torque_input_two_mass_plant():
    m = plant_model("paddle", "P2")
    A, B, C, D = PaddleParams.from_params(m.params).ss_open()
    np.testing.assert_array_equal(np.array(m.A), A)
    assert m.output_names[0] == "theta_1"
    # paddle-pd is the catalog model with the continuous minor PD loop closed
    pd = plant_model("paddle-pd", "P2")
    Ap, Bp, _, _ = PaddleParams.from_params(pd.params).ss()
    np.testing.assert_allclose(np.array(pd.A), Ap)
    # Eq. 41's gain kp/J1 at high frequency: num leading coefficient
    num, _ = pd.tf(0)
    assert num[np.nonzero(num)[0][0]] == pytest.approx(3.5 / 0.0432, rel=1e-9)


def test_perturbed_plant_differs_from_declared_model():
    d = ServoDrive(DriveConfig(plant="paddle", variant="P2", overrides={"L": 0.435},
                               structure="pid"))
    assert d.plant_model.params["L"] == pytest.approx(0.435)
    assert d.nominal_model.params["L"] == pytest.approx(0.290)
    assert d.plant_model.params["J2"] > d.nominal_model.params["J2"]
    # P1's catalog J2 is the measured one; L = 0.435 via the smooth model is close to it
    assert d.plant_model.params["J2"] == pytest.approx(0.16762, rel=0.01)
    # lens perturbed by parameter
    lz = ServoDrive(DriveConfig(plant="lens", overrides={"f0": 70.0}))
    assert lz.plant_model.params["f0"] == 70.0 and lz.nominal_model.params["f0"] == 60.0


@pytest.mark.parametrize("name, variant, ov, exc, match", [
    ("arm", None, {"Jm": -1e-3}, ModelError, "Jm"),
    ("arm", None, {"k": float("nan")}, ModelError, "k"),
    ("lens", None, {"zeta": float("inf")}, ModelError, "zeta"),
    ("paddle", "P2", {"J1": 0.0}, ModelError, "J1"),
    ("paddle", "P2", {"L": 2.0}, ModelError, "L"),
    ("arm", "bogus", {}, UnknownNameError, "bogus"),
    ("paddle", "P9", {}, UnknownNameError, "P9"),
    ("lens", None, {"mass": 1.0}, UnknownNameError, "mass"),
    ("bogus-plant", None, {}, UnknownNameError, "bogus-plant"),
])
def test_bad_plant_parameters_raise_typed_errors(name, variant, ov, exc, match):
    with pytest.raises(exc, match=match):
        plant_model(name, variant, ov)
    with pytest.raises(exc, match=match):
        ServoDrive(DriveConfig(plant=name, variant=variant, overrides=ov))


def test_feedthrough_plant_needs_a_delay():
    m = PlantModel(name="ft", Ts=1e-3, num=[1.0, 2.0], den=[1.0, 3.0], delay_samples=0)
    from protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="feedthrough"):
        ServoDrive(DriveConfig(plant=m, structure="pid"))
    ServoDrive(DriveConfig(plant=m, structure="pid", delay_samples=1))


def test_drive_config_typed_errors():
    from protocol.errors import ConfigError

    for kw, match in [({"Ts": float("nan")}, "Ts"), ({"delay_samples": -1}, "delay_samples"),
                      ({"cycle_ratio": 0}, "cycle_ratio"), ({"torque_limit": -1.0},
                                                            "torque_limit"),
                      ({"noise_std": -0.1}, "noise_std"), ({"encoder_resolution": 0.0},
                                                           "encoder_resolution"),
                      ({"encoder_counts_per_rev": 0}, "encoder_counts_per_rev"),
                      ({"seed": 1.5}, "seed"), ({"structure": "fuzzy"}, "fuzzy")]:
        with pytest.raises(ConfigError, match=match):
            ServoDrive(DriveConfig(plant="lens", **kw))
    assert math.isclose(ServoDrive(DriveConfig(plant="arm", encoder_counts_per_rev=4096))
                        ._res, 2 * math.pi / 4096)


def test_a_json_plant_runs_like_the_catalog_plant():
    """The lens as a user's JSON transfer function gives the catalog lens loop."""
    from protocol.catalog import get_model

    text = get_model("lens").to_json()
    user = plant_from_json(text.replace('"lens"', '"my-lens"', 1))
    p = dict(Kpz=2.6979, az=-0.8214, bz=-1.9653, cz=0.9662, dz=0.0, ez=0.0)
    out = []
    for plant in (user, "lens"):
        d = ServoDrive(DriveConfig(plant=plant, structure="lpp", params=p))
        assert d.delay_samples == 3 and d.Ts == 1e-4
        d.enable()
        d.step(1.0)
        out.append(d.advance(500)["position"])
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-12)
    from protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="overrides"):
        ServoDrive(DriveConfig(plant=user, overrides={"f0": 70.0}))
