"""Commissioning of the velocity loop (``tuner commission --loop velocity``, method
``velocity-pi``): the pure parts (design with margins, the predicted step of a recorded
demand, the verdict, the options) and the workflow on in-process drives: accepted with
the measured step on the prediction, rejected (previous set committed back) on a wrong
model, refused where the drive closes no velocity loop, the CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError
from protocol.schemas import VerifyThresholds
from tuner.cli import main
from tuner.commissioning.options import CommissionOptions, default_thresholds
from tuner.commissioning.velocity import (WINDOW, design_velocity_loop, meets,
                                          velocity_loop_margins, velocity_step_record,
                                          velocity_verdict)
from tuner.design.constrained import DEFAULT_CONSTRAINTS, MarginConstraints
from tuner.design.velocity_pi import design_velocity_pi, velocity_step

from support import arm_pid_params, arm_velocity_params
from test_master_inprocess import Bench, lens_node

ONEMASS = get_model("arm-onemass")


# ------------------------------------------------------------------ pure parts
def test_the_automatic_tau_is_the_fastest_that_meets_overshoot_poles_and_margins():
    d = design_velocity_loop(ONEMASS)
    info = d.info
    m = info["loop_margins"]
    assert meets(m, DEFAULT_CONSTRAINTS) and info["predicted_overshoot_pct"] <= 5.0
    assert info["max_pole_radius"] <= 0.999
    # the PI zero on the velocity pole, Kp for the chosen tau (docs/velocity-loop.md)
    assert d.params["Ki"] == pytest.approx(1.0 / ONEMASS.params["T0"])
    assert d.params["Kp"] == pytest.approx(
        ONEMASS.params["T0"] / (ONEMASS.params["Gp"] * info["tau"]))
    # stricter margins: a slower loop, which meets them
    strict = MarginConstraints(min_gm_db=25.0, min_pm_deg=60.0, max_ms=1.7,
                               min_delay_margin=3.0)
    slow = design_velocity_loop(ONEMASS, constraints=strict)
    assert slow.info["tau"] > info["tau"] and meets(slow.info["loop_margins"], strict)
    # the two-mass arm: its resonance counts (the asymptote's tau would be the same)
    arm = design_velocity_loop(get_model("arm"))
    assert arm.info["tau"] > info["tau"] and meets(arm.info["loop_margins"],
                                                   DEFAULT_CONSTRAINTS)


def test_the_velocity_loop_margins_fall_with_the_loop_gain():
    p = design_velocity_pi(ONEMASS, 0.01).params
    m1 = velocity_loop_margins(ONEMASS, p["Kp"], p["Ki"])
    m2 = velocity_loop_margins(ONEMASS, 2.0 * p["Kp"], p["Ki"])
    assert m2["gain_margin_db"] == pytest.approx(m1["gain_margin_db"] - 20 * np.log10(2),
                                                 abs=0.05)
    assert m2["phase_margin_deg"] < m1["phase_margin_deg"] and m2["ms"] > m1["ms"]


def test_a_recorded_ramp_of_the_demand_is_predicted_as_recorded():
    p = arm_velocity_params(0.01)
    n = 300
    demand = np.r_[np.zeros(5), 10.0, 20.0, np.full(n - 7, 25.0)]
    _, unit = velocity_step(ONEMASS, p["Kp"], p["Ki"], n)
    inc = np.diff(demand[5:], prepend=0.0)
    measured = np.r_[np.zeros(5), np.convolve(inc, unit)[:n - 5]]
    rec = velocity_step_record("after", ONEMASS, p, measured, demand, ONEMASS.Ts)
    assert rec.step == 25.0 and rec.prediction_error < 1e-12
    assert rec.overshoot_pct == pytest.approx(rec.predicted_overshoot_pct, abs=1e-9)
    assert 0 < rec.settling_s < n * ONEMASS.Ts
    assert all(c.passed for c in velocity_verdict(rec, default_thresholds("velocity-pi")))
    # 10 % more at the end of the record: no longer settled within the window, and the
    # prediction error and overshoot show it
    bad = measured * np.r_[np.ones(200), np.full(n - 200, 1.0 + 5 * WINDOW)]
    rec = velocity_step_record("after", ONEMASS, p, bad, demand, ONEMASS.Ts)
    checks = {c.name: c for c in velocity_verdict(rec, VerifyThresholds(
        max_overshoot_pct=5.0, max_prediction_error=0.01))}
    assert not checks["settling"].passed and not checks["overshoot"].passed
    assert not checks["prediction_error"].passed
    with pytest.raises(ConfigError, match="no step"):
        velocity_step_record("after", ONEMASS, p, measured, np.zeros(n), ONEMASS.Ts)


@pytest.mark.parametrize("kw, text", [
    ({"loop": "torque"}, "loop (='torque') must be 'position' or 'velocity'"),
    ({"loop": "velocity", "method": "pid-pzc"}, "the velocity loop takes 'velocity-pi'"),
    ({"method": "velocity-pi"}, "give loop 'velocity'"),
    ({"loop": "velocity", "model": "identify"}, "not supported for the velocity loop"),
    ({"loop": "velocity", "velocity_step": 0.0}, "velocity_step (=0.0) must be"),
])
def test_bad_velocity_options(kw, text):
    with pytest.raises(ConfigError) as ei:
        CommissionOptions(**kw)
    assert text in str(ei.value)


def test_the_velocity_loop_defaults_to_velocity_pi():
    assert CommissionOptions(loop="velocity").method == "velocity-pi"


# ------------------------------------------------------------------ on the bus
@pytest.fixture
def benches():
    """Factory of in-process drives on a fresh virtual channel with a tuner network."""
    made = []

    def make(nodes):
        made.append(Bench(nodes))
        return made[-1]
    yield make
    for b in made:
        b.close()


@pytest.fixture
def arm_bench(benches):
    from drive_emulator.node.device import DriveNode, NodeConfig
    from drive_emulator.node.drive_port import servo_drive_factory
    from drive_emulator.node.store import MemoryStore
    from drive_emulator.sim.drive import DriveConfig

    def make(plant="arm-onemass", params=None, velocity_params=None, **drive_kw):
        cfg = DriveConfig(plant=plant, structure="pid", params=params,
                          velocity_params=velocity_params, cycle_ratio=10, **drive_kw)
        node = DriveNode(NodeConfig(6, increments_per_unit=1e5),
                         servo_drive_factory(cfg), MemoryStore())
        return benches([node]), node
    return make


def _active_velocity_set(node) -> list[float]:
    n = node.values[(0x2113, 3)]
    return [node.values[(0x2114, i)] for i in range(1, n + 1)]


@pytest.mark.bus
def test_velocity_loop_accepted_with_the_measured_step_on_the_prediction(arm_bench,
                                                                        tmp_path):
    from tuner.master.commission import commission
    from tuner.report.commission_report import write_report

    prev = arm_velocity_params(0.03)
    b, node = arm_bench(params=arm_pid_params(), velocity_params=prev,
                        noise_std=2e-6, encoder_resolution=1e-5)
    res = commission(b.net, 6, CommissionOptions(loop="velocity"))
    assert res.status == "accepted", res.reason
    assert res.method == "velocity-pi" and res.loop.structure == "velocity-pi"
    d = res.design
    assert _active_velocity_set(node) == pytest.approx([d.params["Kp"], d.params["Ki"]])
    assert res.active.set_id == res.committed.set_id != res.previous.set_id
    before, after = res.velocity_before, res.velocity_after
    # the noise floor raised the step to 1000 x max(sigma, encoder step) / Ts
    assert after.step >= 1000 * 1e-5 / 5e-4 * 0.99
    # the drive runs the model's loop: the measured step is the predicted one up to the
    # noise; the new set settles faster than the previous one, as predicted
    assert after.prediction_error < 0.01 and before.prediction_error < 0.01
    assert abs(after.settling_s - after.predicted_settling_s) <= 2 * after.Ts
    assert after.settling_s < before.settling_s / 3
    assert after.overshoot_pct < 1.0
    assert all(c.passed for c in res.checks) and len(res.checks) == 3
    m = d.info["loop_margins"]
    assert m["gain_margin_db"] >= 10 and m["phase_margin_deg"] >= 40
    out = res.to_dict()
    assert out["velocity_after"]["step"] == after.step
    json.dumps(out, default=str)
    write_report(tmp_path, [res])
    summary = (tmp_path / "summary.md").read_text()
    assert "after (velocity step" in summary and "velocity loop margins" in summary


@pytest.mark.bus
def test_velocity_loop_on_a_wrong_model_is_rejected_and_rolled_back(arm_bench):
    from tuner.master.commission import commission

    prev = arm_velocity_params(0.03)
    b, node = arm_bench(params=arm_pid_params(), velocity_params=prev)
    wrong = get_model("arm-onemass", Gp=ONEMASS.params["Gp"] / 4)   # Kp 4 x too high
    res = commission(b.net, 6, CommissionOptions(loop="velocity", model=wrong))
    assert res.status == "rejected", res.reason
    failed = {c.name for c in res.checks if not c.passed}
    assert "overshoot" in failed and "previous set restored" in res.reason
    assert res.velocity_after.overshoot_pct > 20.0
    assert _active_velocity_set(node) == pytest.approx([prev["Kp"], prev["Ki"]])


@pytest.mark.bus
def test_a_drive_without_a_velocity_loop_is_refused_in_one_line(benches):
    from tuner.master.commission import commission

    b = benches([lens_node()])
    res = commission(b.net, 5, CommissionOptions(loop="velocity"))
    assert res.status == "failed" and "closes no velocity loop" in res.reason
    assert res.committed is None


@pytest.mark.bus
def test_velocity_loop_cli(arm_bench, capsys):
    b, node = arm_bench(plant="arm", params=None)
    bus = ["--interface", "virtual", "--channel", b.channel]
    # no position set yet: the drive enables only with one
    assert main(["commission", "--node", "6", "--loop", "velocity", "--json"] + bus) == 1
    d = json.loads(capsys.readouterr().out)
    assert d["status"] == "failed" and "no position loop set" in d["reason"]
    # position loop first, then the velocity loop (the README's two lines)
    assert main(["commission", "--node", "6", "--model", "declared", "--no-store"]
                + bus) == 0
    capsys.readouterr()
    assert main(["commission", "--node", "6", "--loop", "velocity", "--model", "declared"]
                + bus) == 0
    out = capsys.readouterr().out
    assert "ACCEPTED" in out and "velocity-pi set" in out and "velocity loop margins" in out
    assert main(["commission", "--node", "6", "--loop", "velocity", "--method",
                 "pid-pzc"] + bus) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "velocity-pi" in err
