"""The "sac" structure in the stepper: the SAC law of control/sac.py through the drive's
minor PD loop on the torque-input paddle, against the SAC module's own discrete harness."""
import math

import numpy as np
import pytest

from drive_emulator.control.sac import simulate_sac_discrete
from drive_emulator.control.trajectory import Square
from drive_emulator.sim import DriveConfig, ServoDrive
from protocol.catalog import PaddleParams, get_model
from protocol.errors import ConfigError, UnknownNameError
from tuner.design.sac_design import sac_parameter_set

W1, W2 = 20 * math.pi, 40 * math.pi


def low_gain_pfc(b=2.0):
    """Eq. 45 with b_{n-1} = b (the low-gain comparison PFC)."""
    num = b * np.array([1.0, 2 * W1, W1 * W1])
    den = np.polymul([1.0, 10.0], [1.0, 2 * W2, W2 * W2])
    return num, den


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["P2", "P1"])
def test_sac_drive_matches_the_sac_harness(variant):
    params = sac_parameter_set(*low_gain_pfc())
    d = ServoDrive(DriveConfig(plant="paddle", variant=variant, structure="sac",
                               params=params, minor_pd=True))
    assert d.Ts == 2e-3 and d.delay_samples == 0
    d.enable()
    d.start_trajectory(Square(center=0.0, amplitude=1.0, period=50.0))
    n = 6000                                             # 12 s
    s = d.advance(n)
    from drive_emulator.control.sac import SACParams

    ref = simulate_sac_discrete(SACParams.from_dict(params),
                                PaddleParams.from_params(get_model("paddle", variant).params),
                                t_end=n * 2e-3)
    np.testing.assert_allclose(s["theta_1"], ref.y_p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s["command"], ref.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s["u_p"], ref.u_p, rtol=0, atol=1e-9)   # recorder signal
    assert np.max(np.abs(s["theta_1"])) > 0.3               # it moved


def test_sac_parameter_set_is_validated_whole():
    params = sac_parameter_set(*low_gain_pfc())
    d = ServoDrive(DriveConfig(plant="paddle", structure="sac", params=params,
                               minor_pd=True))
    bad = dict(params, sigma_1=-1.0)
    with pytest.raises(ConfigError, match="sigma_1"):
        d.apply_params(bad)
    with pytest.raises(UnknownNameError, match="bogus"):
        d.apply_params(dict(params, bogus=1.0))
    assert d.active_params == params
    assert "Gf_b2" in d.param_names()


def test_u_p_is_recorded_only_with_a_minor_pd_loop():
    lens = ServoDrive(DriveConfig(plant="lens"))
    assert "u_p" not in lens.signal_names
    d = ServoDrive(DriveConfig(plant="paddle", structure="sac",
                               params=sac_parameter_set(*low_gain_pfc()), minor_pd=True))
    assert "u_p" in d.signal_names
    assert np.all(np.isnan(d.advance(10)["u_p"]))          # disabled: no law output
