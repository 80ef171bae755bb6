"""The fallback family of the automatic lens design: where no tau of the LPP family
meets the margin constraints, the lens structure optimised for the largest integral
gain that does. Judged independently with python-control on the loop's own transfer
functions (tests/test_autotune.py's true_margins)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.plant import PlantModel
from tuner.commissioning.design import design_lpp_pzc
from tuner.commissioning.move import design_for_move, predicted_move
from tuner.commissioning.options import default_move
from tuner.design import analysis as an
from tuner.design.constrained import ConstraintsNotMet, MarginConstraints, choose_lens_tau
from tuner.design.discrete import zoh
from tuner.design.fixed_structure import integral_gain, optimise_lens, scale_gain
from tuner.design.robustness import loop_robustness
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY, perturb

from test_autotune import assert_meets, true_margins

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _model(name: str, num, den, Ts: float, d: int) -> PlantModel:
    return PlantModel(name=name, Ts=Ts, delay_samples=d, num=tuple(num), den=tuple(den),
                      input_unit="A", output_units=("um",), output_names=("position",))


#: a suspended two-mass axis (suspension 14 Hz zeta 0.24, anti-resonance 33 Hz, resonance
#: 54 Hz), Ts 1 ms, delay 3: no tau of the LPP family meets the defaults
TWO_MASS = _model("two-mass", [21950.4, 163337.0, 970316000.0],
                  [1.0, 57.6657, 83897.7, 3308040.0, 592646000.0], 1e-3, 3)
#: a 50 Hz mode, zeta 0.025, Ts 1 ms, delay 3 samples: LPP's best has an unstable member
LATE_RESONANT = _model("late-resonant", [393189.0], [1.0, 15.8554, 99400.3], 1e-3, 3)
#: an unstable mode at 300 rad/s behind 4 ms of delay: no loop with margins exists
UNSTABLE = _model("unstable", [90000.0 * 2.0], [1.0, 0.0, -90000.0], 1e-3, 4)


@pytest.mark.parametrize("model", [TWO_MASS, LATE_RESONANT], ids=lambda m: m.name)
def test_where_lpp_fails_the_fixed_structure_meets_the_constraints(model):
    with pytest.raises(ConstraintsNotMet):
        choose_lens_tau(model)
    fs = optimise_lens(model)
    p = {"Kpz": fs.Kpz, "az": fs.az, "bz": fs.bz, "cz": fs.cz, "dz": 0.0, "ez": 0.0}
    assert_meets(true_margins(model, "lpp", p), tol=0.0)
    assert fs.candidate.feasible and fs.candidate.robust_stable
    assert abs(fs.az) < 1.0 and fs.Kpz > 0 and fs.integral_gain > 0
    # stable on every member of the uncertainty set (closed-loop poles, one by one)
    ctrl = an.lens_controller(fs.Kpz, fs.az, fs.bz, fs.cz)
    for m in DEFAULT_UNCERTAINTY.perturbations(model):
        assert np.max(np.abs(an.closed_loop_poles(zoh(perturb(model, m)), ctrl))) < 1.0
    # the largest gain of its shape: a quarter more misses a constraint or a member
    faster = scale_gain(model, p, fs.shape, 1.25)
    assert not faster.candidate.feasible
    assert faster.integral_gain == pytest.approx(1.25 * fs.integral_gain)


def test_integral_gain_is_the_integrators_residue():
    Kpz, az, bz, cz = 2.0, -0.5, -1.2, 0.4
    ctrl = an.lens_controller(Kpz, az, bz, cz)
    z = 1.0 + 1e-7
    residue = np.polyval(ctrl.num_y, z) / np.polyval(ctrl.den, z) * (z - 1.0)
    assert integral_gain(Kpz, az, bz, cz) == pytest.approx(residue, rel=1e-5)


def test_commissioning_design_falls_back_and_says_why():
    d = design_lpp_pzc(TWO_MASS)
    assert d.info["rule"] == "fixed-structure"
    assert "no tau" in d.info["lpp_family"]
    assert d.info["automatic"]["family"] == "fixed-structure"
    assert not d.info["violations"]
    assert_meets(true_margins(TWO_MASS, "lpp", dict(d.params)), tol=0.0)
    # the feedforward only shapes the reference: the feedback loop is the optimised one
    r = loop_robustness(zoh(TWO_MASS), an.lens_controller(
        *(d.params[k] for k in ("Kpz", "az", "bz", "cz", "dz", "ez"))))
    assert not MarginConstraints().violations(r)


def test_fallback_is_slowed_until_the_move_overshoot_is_within_the_limit():
    d = design_lpp_pzc(LATE_RESONANT)
    assert d.params["dz"] == 0.0 and d.params["ez"] == 0.0      # no feedforward
    move = default_move("lpp-pzc", LATE_RESONANT.Ts)
    first = predicted_move(LATE_RESONANT, "lpp", dict(d.params), move).overshoot_pct
    assert first > 1.0                               # the fastest gain overshoots
    x = design_for_move(LATE_RESONANT, d, move, 1.0, MarginConstraints(),
                        DEFAULT_UNCERTAINTY)
    os = predicted_move(LATE_RESONANT, "lpp", dict(x.params), move).overshoot_pct
    assert os <= 1.0 and x.params["Kpz"] < d.params["Kpz"]
    assert x.info["rule"] == "fixed-structure+overshoot"
    assert x.info["fastest_overshoot_pct"] == pytest.approx(first)
    assert_meets(true_margins(LATE_RESONANT, "lpp", dict(x.params)), tol=0.0)


def test_a_plant_no_loop_can_hold_is_refused_in_one_message():
    with pytest.raises(ConstraintsNotMet) as ei:
        design_lpp_pzc(UNSTABLE)
    msg = str(ei.value)
    assert "\n" not in msg and "GM >= 10 dB" in msg
    assert math.isfinite(UNSTABLE.Ts)


def _plant_file(tmp_path, m: PlantModel):
    import json

    f = tmp_path / "plant.json"
    f.write_text(json.dumps({"schema": "servotwin.plant/1", "name": m.name, "Ts": m.Ts,
                             "delay_samples": m.delay_samples, "num": list(m.num),
                             "den": list(m.den), "input_unit": "A",
                             "output_units": ["um"]}))
    return str(f)


def test_design_lens_command_falls_back_and_emits_the_set(tmp_path, capsys):
    import json

    from tuner.cli import main

    f = _plant_file(tmp_path, TWO_MASS)
    assert main(["design", "lens", "--plant-file", f, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["family"] == "fixed-structure" and not r["violations"]
    assert r["params"]["structure"] == "lpp" and r["params"]["provenance"]["method"] == \
        "lens-fixed-structure"
    assert r["margins"]["gain_margin_db"] >= 10.0 and r["margins"]["ms"] <= 1.7
    # forcing the LPP family: one line, exit 2, naming the best reachable tau
    assert main(["design", "lens", "--plant-file", f, "--family", "lpp"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "best reachable" in err
    # the lens: LPP meets the constraints, so auto is LPP
    assert main(["design", "lens", "--plant", "lens", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["family"] == "lpp" and 4.5e-3 < r["tau"] < 7e-3


def _q(f: float, z: float) -> np.ndarray:
    w = 2 * math.pi * f
    return np.array([1 / w ** 2, 2 * z / w, 1.0])


# a suspended two-mass axis with a delay of 4 at 5 kHz (the bench's two-mass-8)
TWO_MASS_SLOW = _model("two-mass-slow", 4.017 * _q(69.9, 0.047),
                       np.polymul(_q(31.5, 0.21), _q(97.6, 0.027)), 2e-4, 4)


def test_verify_move_is_made_gentler_when_the_automatic_set_overshoots_a_step():
    """A two-mass axis hit by the lens's near step: the fastest set that meets the
    margins overshoots it on the model; the gentler move keeps the distance and slows
    until the predicted overshoot is within the target; the commissioning design's set
    predicts within half the limit on the move it is verified with."""
    from tuner.commissioning.move import design_move_set, gentler_move, move_to_settle
    from tuner.design.uncertainty import DEFAULT_UNCERTAINTY
    from tuner.design.constrained import DEFAULT_CONSTRAINTS
    m = TWO_MASS_SLOW
    step = default_move("lpp-pzc", m.Ts)
    fastest = design_lpp_pzc(m)                       # the margins alone
    long_step = move_to_settle(m, fastest.structure, fastest.params, step)
    os_step = predicted_move(m, fastest.structure, fastest.params, long_step).overshoot_pct
    assert os_step > 1.0
    mv, k = gentler_move(m, fastest, long_step, 0.5)
    assert k < 1.0 and mv.distance == step.distance and mv.acceleration < step.acceleration
    assert predicted_move(m, fastest.structure, fastest.params, mv).overshoot_pct <= 0.5
    same, k1 = gentler_move(m, fastest, mv, 100.0)    # already within: unchanged
    assert same == mv and k1 == 1.0
    limit = 1.0                                       # [%]
    d, mv2 = design_move_set("lpp-pzc", m, step, limit, DEFAULT_CONSTRAINTS,
                             DEFAULT_UNCERTAINTY)
    assert predicted_move(m, d.structure, d.params, mv2).overshoot_pct <= 0.5 * limit
