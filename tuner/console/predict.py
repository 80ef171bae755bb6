"""The tune page's "predict": the set a tune request would write, its predicted step
response and margins, before anything is written (pure: no session, no bus).

The design is the commissioning workflow's own (:func:`tuner.commissioning.move.design_move_set`
on the options :func:`tuner.commissioning.options.options_from_request` makes of the
request), on the model the request names: the drive's declared model (from its
``params`` reply), an inline model, or -- for ``identify`` -- the model of the drive's
last identification (the ``ident`` query), if there is one. The job itself designs on
the model it then identifies, so that prediction is a preview, and the page says so.
"""
from __future__ import annotations

from dataclasses import asdict
from typing import Any, Mapping

import numpy as np

from protocol.errors import ConfigError, DesignError
from protocol.paramset import ParamSet
from protocol.plant import PlantModel
from protocol.schemas import TUNE_REQUEST, TuneRequest, jsonable
from tuner.commissioning.design import backed_off, method_for_drive
from tuner.commissioning.move import design_move_set, predict, predicted_move
from tuner.commissioning.options import default_move, default_thresholds, \
    options_from_request
from tuner.console.model import response_plot


def _declared(params: Mapping[str, Any]) -> PlantModel | None:
    m = params.get("declared_model")
    if not isinstance(m, Mapping):
        return None
    try:
        return PlantModel.from_dict(m)
    except (ConfigError, TypeError, ValueError):
        return None


def _previous(params: Mapping[str, Any]) -> dict[str, float] | None:
    doc = (params.get("active_set") or {}).get("params")
    if not isinstance(doc, Mapping):
        return None
    try:
        return ParamSet.from_dict(doc).as_mapping()
    except (ConfigError, KeyError, TypeError, ValueError):
        return None


def predict_request(params: Mapping[str, Any], body: Mapping[str, Any],
                    identified: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What the tune request ``body`` would design on the drive whose ``params`` reply
    is ``params`` (``identified``: the ``ident`` reply's identification, for ``model:
    identify``).

    Returns ``{"method", "structure", "model_source", "model", "params", "tau"/"pole",
    "rule", "margins", "violations", "warnings", "predicted": {overshoot_pct,
    settling_time, ...}, "predicted_before": ..., "response": {"t", "r", "y",
    "before"}, "request": <the request to send>}``.

    Raises
    ------
    SchemaError
        A bad request (named field).
    ConfigError
        The method does not fit the drive, no model to predict on, pfc-sac.
    DesignError
        No set meets the constraints on the model.
    """
    b = {k: v for k, v in body.items() if k != "schema" and v is not None}
    requested = b.pop("method", None) or None
    req = TuneRequest.from_dict({"schema": TUNE_REQUEST, "method": requested or "lpp-pzc",
                                 **b})
    loop = params.get("loop") or {}
    structure = loop.get("structure_name")
    if not isinstance(structure, str):
        raise ConfigError("the drive's params name no controller structure (0x2010:3)")
    declared = _declared(params)
    node = int(str(params.get("drive", "x-0")).rpartition("-")[2] or 0)
    method = method_for_drive(node, structure, declared, requested)
    if method == "pfc-sac":
        raise ConfigError("predict shows the move methods (lpp-pzc, pid-pzc); a pfc-sac "
                          "job predicts and measures its square wave itself")
    identified_model = False
    if isinstance(req.model, Mapping):
        model = PlantModel.from_dict(req.model)
        src = "inline model"
    elif req.model == "declared":
        if declared is None:
            raise ConfigError("the drive declares no plant model (0x2002): choose model "
                              "'identify' or an inline model")
        model, src = declared, "declared (0x2002)"
    else:
        m = (identified or {}).get("model")
        if not isinstance(m, Mapping):
            raise ConfigError("model 'identify': the job measures the model first; there "
                              "is no earlier identification of this drive to predict on "
                              "(predict with 'declared', or tune and see the result)")
        model = PlantModel.from_dict(m)
        src, identified_model = f"last identification (job {identified.get('job')})" \
            if identified else "last identification", True
    Ts = loop.get("Ts")
    if isinstance(Ts, (int, float)) and Ts > 0 and abs(model.Ts - Ts) > 1e-12:
        model = model.with_timing(Ts=float(Ts))
    opts = options_from_request(TuneRequest.from_dict({**req.to_dict(), "method": method}))
    th = opts.verify or default_thresholds(method)
    c = backed_off(opts.constraints) if identified_model else opts.constraints
    move = default_move(method, model.Ts)
    d, move = design_move_set(method, model, move, th.max_overshoot_pct, c,
                              opts.uncertainty, radius=opts.radius, tau=opts.tau,
                              pole=opts.pole)
    r = move.reference(model.Ts)
    t = np.arange(r.size) * model.Ts
    y = predict(model, d.structure, d.params, r)
    series: dict[str, Any] = {"r": r.tolist(), "y": y[0].tolist()}
    if y.shape[0] > 1:
        series["y_last"] = y[-1].tolist()
    prev = _previous(params)
    before = None
    if prev is not None and set(prev) == set(d.params):
        try:
            before = asdict(predicted_move(model, d.structure, prev, move))
            series["before"] = predict(model, d.structure, prev, r)[0].tolist()
        except DesignError as err:
            before = {"error": str(err)}
    out = {"method": method, "structure": d.structure, "model_source": src,
           "model": model.name, "params": dict(d.params),
           **{k: d.info[k] for k in ("tau", "pole", "rule", "margins", "violations",
                                     "warnings") if k in d.info},
           "predicted": asdict(predicted_move(model, d.structure, d.params, move)),
           "predicted_before": before,
           "move": {"distance": move.distance, "duration": move.duration},
           "thresholds": asdict(th),
           "response": response_plot(t.tolist(), series),
           "request": {**req.to_dict(), "method": method}}
    return dict(jsonable(out))
