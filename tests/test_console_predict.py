"""The tune page's prediction: the commissioning workflow's own design on the drive's
declared model, with the predicted step response and margins; bad requests and models
refused with one line."""
from __future__ import annotations

import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError
from protocol.schemas import SchemaError
from tuner.design.constrained import DEFAULT_CONSTRAINTS
from tuner.commissioning.move import design_move_set
from tuner.commissioning.options import default_move, default_thresholds
from tuner.console.predict import predict_request
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY


def params(plant="lens", structure="lpp", declared=True):
    m = get_model(plant)
    return {"schema": "servotwin.drive-params/1", "drive": "can0-5",
            "active_set": {"id": 0, "crc32": "0x00000000", "crc_ok": True, "params": None},
            "declared_model": m.to_dict() if declared else None,
            "loop": {"plant": plant, "Ts": m.Ts, "structure_name": structure}}


def test_predict_is_the_workflows_design_on_the_declared_model():
    out = predict_request(params(), {"model": "declared"})
    m = get_model("lens")
    move = default_move("lpp-pzc", m.Ts)
    d, _ = design_move_set("lpp-pzc", m, move,
                           default_thresholds("lpp-pzc").max_overshoot_pct,
                           DEFAULT_CONSTRAINTS, DEFAULT_UNCERTAINTY)
    assert out["method"] == "lpp-pzc" and out["params"] == pytest.approx(dict(d.params))
    mg = out["margins"]
    assert mg["gain_margin_db"] >= DEFAULT_CONSTRAINTS.min_gm_db - 1e-6
    assert mg["phase_margin_deg"] >= DEFAULT_CONSTRAINTS.min_pm_deg - 1e-6
    r = out["response"]
    assert len(r["t"]) == len(r["y"]) == len(r["r"]) > 10
    assert r["y"][-1] == pytest.approx(r["r"][-1], abs=0.02 * abs(r["r"][-1]))
    assert out["request"]["method"] == "lpp-pzc"


def test_a_tighter_constraint_gives_a_slower_set():
    a = predict_request(params(), {"model": "declared"})
    b = predict_request(params(), {"model": "declared", "constraints": {"min_pm_deg": 60}})
    assert b["margins"]["phase_margin_deg"] >= 60 - 1e-6
    assert b["tau"] > a["tau"]


def test_predict_refuses_with_one_line():
    with pytest.raises(SchemaError, match="tau"):
        predict_request(params(), {"model": "declared", "tau": -1})
    with pytest.raises(ConfigError, match="declares no plant model"):
        predict_request(params(declared=False), {"model": "declared"})
    with pytest.raises(ConfigError, match="no earlier identification"):
        predict_request(params(), {"model": "identify"})
    with pytest.raises(ConfigError, match="pid-pzc"):
        predict_request(params(structure="lpp"), {"model": "declared", "method": "pid-pzc"})
