"""``tuner design velocity-pi``: the velocity loop's set by pole placement, its digital
loop, and the drive accepting the set it designs."""
from __future__ import annotations

import json
import math

import pytest

from drive_emulator.sim.drive import DriveConfig, ServoDrive
from protocol.catalog import get_model
from protocol.errors import ConfigError
from tuner.cli import main
from tuner.design.velocity_pi import design_velocity_pi, velocity_loop_poles


def test_pole_placement_on_the_one_mass_axis():
    m = get_model("arm-onemass")
    gp, t0 = m.params["Gp"], m.params["T0"]
    d = design_velocity_pi(m, 0.01)
    assert d.Ki == pytest.approx(1.0 / t0) and d.Kp == pytest.approx(t0 / (gp * 0.01))
    # the digital loop: the cancelled velocity pole exp(-Ts/T0) stays, every root inside
    assert d.max_pole < 1.0
    assert min(abs(d.poles - math.exp(-d.Ts / t0))) < 1e-3
    # a gain 100 times too high is unstable on the same digital loop
    poles, _, _ = velocity_loop_poles(m, 100 * d.Kp, d.Ki)
    assert max(abs(poles)) > 1.0
    with pytest.raises(ConfigError, match="Gp/\\(s\\(T0 s\\+1\\)\\)"):
        design_velocity_pi(get_model("lens"), 0.01)


def test_the_command_and_the_drive_agree(capsys, tmp_path):
    assert main(["design", "velocity-pi", "--tau", "0.01", "--json",
                 "--plot", str(tmp_path / "v.png")]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["stable"] and (tmp_path / "v.png").stat().st_size > 0
    # a first-order loop reaches 90 % at tau ln 10; the delay adds about a sample
    assert r["rise_90"] == pytest.approx(0.01 * math.log(10), rel=0.1)
    assert r["overshoot"] < 0.01
    assert r["params"]["structure"] == "velocity-pi"
    values = r["params"]["values"]
    drive = ServoDrive(DriveConfig(plant="arm-onemass", structure="pid"))
    drive.apply_params(values, "velocity-pi")        # the drive's own stability check
    assert drive.velocity_params == pytest.approx(values)


def test_bad_input_exits_2(capsys):
    assert main(["design", "velocity-pi", "--tau", "-1"]) == 2
    assert "tau (=-1.0)" in capsys.readouterr().err
    assert main(["design", "velocity-pi", "--plant", "lens"]) == 2
