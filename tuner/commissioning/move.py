"""The verification move: its reference, its figures, the prediction and the verdict.

Pure: no bus, no clock.

* :class:`MoveSpec` -- a profile-position trapezoid (distance, velocity, acceleration).
* :func:`predict` -- the designed loop's response on the model to a reference.
* :func:`move_metrics` / :func:`verdict` -- overshoot, settling time, residual
  vibration of the last output (the arm angle), tracking error; pass/fail.
* :func:`predicted_move` -- the figures a set predicts on the model for a move;
  :func:`move_record` -- a recorded move with its prediction and figures.
* :func:`peak_command` / :func:`within_torque` -- the predicted peak command of a move,
  and the move slowed until it stays inside the drive's torque limit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping

import numpy as np

from protocol.errors import ConfigError, DesignError, require_positive
from protocol.plant import PlantModel
from protocol.schemas import VerifyThresholds
from tuner.commissioning.checks import Check, vibration_ratio_check
from tuner.commissioning.design import Design, controller, design_lpp_pzc, design_pid_pzc, \
    fixed_structure_design
from tuner.design.constrained import MarginConstraints, evaluate
from tuner.design.uncertainty import UncertaintySet
from tuner.design import analysis as an
from tuner.design.discrete import zoh
from tuner.design.fixed_structure import scale_gain


@dataclass(frozen=True)
class MoveSpec:
    """A profile-position move for prediction and verification.

    Attributes
    ----------
    distance : float
        [plant output unit].
    velocity, acceleration : float
        Profile velocity [unit/s] and acceleration [unit/s^2].
    duration : float
        Record length from the move start [s].
    settle_after : float
        Residual vibration is taken from the move end + this [s].
    """

    distance: float
    velocity: float
    acceleration: float
    duration: float
    settle_after: float = 0.02

    def __post_init__(self) -> None:
        for n in ("distance", "velocity", "acceleration", "duration"):
            require_positive(f"move {n}", getattr(self, n))

    @property
    def move_time(self) -> float:
        """Duration of the trapezoid (triangle when v is not reached) [s]."""
        L, v, a = self.distance, self.velocity, self.acceleration
        ta = v / a
        if a * ta * ta >= L:
            return 2.0 * math.sqrt(L / a)
        return 2 * ta + (L - a * ta * ta) / v

    def reference(self, Ts: float) -> np.ndarray:
        """Trapezoid sampled at Ts over ``duration`` (starts at 0)."""
        r, _ = an.trapezoid(self.distance, self.velocity, self.acceleration, Ts,
                            t_end=self.duration)
        return r


@dataclass(frozen=True)
class MoveMetrics:
    """Figures of one move (measured or predicted).

    Attributes
    ----------
    overshoot_pct : float
        Of the feedback output, relative to the distance [%].
    settling_time : float
        2 % band, from the move start [s] (nan: never).
    residual_vibration : float
        Peak-to-peak of the last output (arm angle; the feedback for one output)
        after the move end + ``settle_after`` [output unit].
    max_tracking_error : float
        max |r - y| of the feedback [output unit].
    rms_tracking_error : float
    """

    overshoot_pct: float
    settling_time: float
    residual_vibration: float
    max_tracking_error: float
    rms_tracking_error: float


def move_metrics(t: np.ndarray, r: np.ndarray, y: np.ndarray, move: MoveSpec,
                 y_last: np.ndarray | None = None, band: float = 0.02) -> MoveMetrics:
    """Metrics of a move record (``t`` from the move start; r, y absolute); settling
    within ``band`` of the distance."""
    t = np.asarray(t, float)
    r = np.asarray(r, float)
    y = np.asarray(y, float)
    x0 = float(r[0])
    target = x0 + move.distance
    sm = an.step_metrics(t, np.r_[x0, y[1:]], target, band=band)
    last = y if y_last is None else np.asarray(y_last, float)
    last_target = last[0] + move.distance if y_last is not None else target
    t_after = min(move.move_time + move.settle_after, float(t[-1]))
    rv = an.residual_vibration(t, last, last_target, t_after)
    e = r - y
    return MoveMetrics(overshoot_pct=sm.overshoot_pct, settling_time=sm.settling_time,
                       residual_vibration=rv, max_tracking_error=float(np.max(np.abs(e))),
                       rms_tracking_error=float(np.sqrt(np.mean(e * e))))


def predict(model: PlantModel, structure: str, params: Mapping[str, float], r: np.ndarray
            ) -> np.ndarray:
    """Outputs (n_out x N) of the loop on ``model`` for the reference ``r`` (absolute:
    the loop starts at rest at r[0])."""
    plant = zoh(model)
    r = np.asarray(r, float)
    x0 = float(r[0])
    res = an.simulate_loop(plant, controller(structure, params, plant.Ts), r - x0)
    if not np.all(np.isfinite(res.y)):
        raise DesignError("the predicted response diverges (unstable loop on the model)")
    return res.y + x0


def with_profile(move: MoveSpec, velocity: float, acceleration: float) -> MoveSpec:
    """``move`` (the same distance) with this velocity and acceleration, its record
    lengthened (or shortened) by the change of the move time."""
    m = replace(move, velocity=velocity, acceleration=acceleration)
    return replace(m, duration=move.duration + m.move_time - move.move_time)


def slowed_move(move: MoveSpec, k: float) -> MoveSpec:
    """``move`` with its acceleration x ``k`` and velocity x sqrt(k) (the same distance;
    a trapezoid's times grow alike), its record lengthened by the longer move time."""
    return with_profile(move, move.velocity * math.sqrt(k), move.acceleration * k)


def peak_command(model: PlantModel, structure: str, params: Mapping[str, float],
                 move: MoveSpec) -> float:
    """max |command| the set ``params`` predicts on ``model`` for ``move`` from rest
    [plant input unit] (the controller output, where the drive's torque limit acts).

    Raises
    ------
    DesignError
        The loop diverges on the model.
    """
    plant = zoh(model)
    res = an.simulate_loop(plant, controller(structure, params, plant.Ts),
                           move.reference(model.Ts))
    if not np.all(np.isfinite(res.u)):
        raise DesignError("the predicted response diverges (unstable loop on the model)")
    return float(np.max(np.abs(res.u)))


#: the share of the torque limit a verify move may use on the model (the rest is left
#: for the model's error and the noise, so the drive does not saturate where the
#: prediction assumes a linear loop)
TORQUE_HEADROOM = 0.8


def within_torque(model: PlantModel, structure: str, sets: list[Mapping[str, float]],
                  move: MoveSpec, limit: float, headroom: float = TORQUE_HEADROOM,
                  max_steps: int = 24) -> tuple[MoveSpec, float, float]:
    """``move`` slowed until every set of ``sets`` (that is stable on the model) predicts
    a peak command <= ``headroom`` x ``limit``: the distance stays (it was chosen from the
    noise floor), acceleration x 0.7 and velocity x sqrt(0.7) per step, the record
    lengthened by the longer move time.

    Returns
    -------
    (move, peak, factor) : the move, its largest predicted peak command [input unit] and
    the factor its acceleration was multiplied by (1: unchanged).

    Raises
    ------
    ConfigError
        Still above after ``max_steps`` steps (acceleration / 5000): the line names the
        peak and the limit.
    """
    lim = require_positive("torque limit", limit)

    def peak(m: MoveSpec) -> float:
        out = 0.0
        for p in sets:
            try:
                out = max(out, peak_command(model, structure, p, m))
            except DesignError:
                continue                 # a set the model says diverges: judged elsewhere
        return out

    k, m, pk = 1.0, move, peak(move)
    for _ in range(max_steps):
        if pk <= headroom * lim:
            return m, pk, k
        k *= 0.7
        m = slowed_move(move, k)
        pk = peak(m)
    if pk <= headroom * lim:
        return m, pk, k
    raise ConfigError(f"verify move of {move.distance:g} units needs a peak command of "
                      f"{pk:.4g} on the model even at {k:.2g} x its acceleration, above "
                      f"{headroom:g} x the torque limit {lim:.4g} (0x6072 x 0x6076, or "
                      "--torque-limit): give a shorter move or a larger limit")


def noise_tolerance_pct(tolerance: float, distance: float) -> float:
    """A noise tolerance [output unit] (:meth:`NoiseFloor.tolerance`) as a percentage
    of the move ``distance``."""
    return 100.0 * tolerance / abs(distance)


def scaled_move(move: MoveSpec, distance: float) -> MoveSpec:
    """``move`` scaled to ``distance`` with the same time profile (velocity and
    acceleration scaled alike, so a linear loop's figures in % are unchanged)."""
    k = distance / move.distance
    return replace(move, distance=distance, velocity=move.velocity * k,
                   acceleration=move.acceleration * k)


def verdict(measured: MoveMetrics, prediction_error: float, th: VerifyThresholds,
            before: MoveMetrics | None = None, noise_pct: float = 0.0
            ) -> tuple[Check, ...]:
    """The pass/fail checks of a verification move; the overshoot limit is
    max(limit, ``noise_pct``), the noise tolerance of the measured feedback as a
    percentage of the move."""
    os_lim = max(th.max_overshoot_pct, noise_pct)
    why = f", noise tolerance {noise_pct:.3g} %" if noise_pct > th.max_overshoot_pct else ""
    out = [Check("overshoot", measured.overshoot_pct, os_lim,
                 measured.overshoot_pct <= os_lim * (1 + 1e-9),
                 f"overshoot {measured.overshoot_pct:.3f} % (limit "
                 f"{th.max_overshoot_pct:g} %{why})"),
           Check("prediction", prediction_error, th.max_prediction_error,
                 prediction_error <= th.max_prediction_error,
                 f"measured vs predicted relative RMS {prediction_error:.4f} (limit "
                 f"{th.max_prediction_error:g})")]
    if th.max_settling_s is not None:
        ts = measured.settling_time
        ok = math.isfinite(ts) and ts <= th.max_settling_s
        out.append(Check("settling", ts, th.max_settling_s, ok,
                         f"settling time {ts * 1e3:.2f} ms (limit "
                         f"{th.max_settling_s * 1e3:g} ms)"))
    if th.min_vibration_ratio is not None and before is not None:
        out.append(vibration_ratio_check("residual vibration", before.residual_vibration,
                                         measured.residual_vibration,
                                         th.min_vibration_ratio, ".3g"))
    return tuple(out)


def prediction_error(measured: np.ndarray, predicted: np.ndarray, distance: float) -> float:
    """RMS of measured - predicted, relative to the move distance."""
    d = np.asarray(measured, float) - np.asarray(predicted, float)
    return float(np.sqrt(np.mean(d * d)) / abs(distance))


def predicted_move(model: PlantModel, structure: str, params: Mapping[str, float],
                   move: MoveSpec) -> MoveMetrics:
    """The figures of ``move`` as the set ``params`` predicts them on ``model``.

    Raises
    ------
    DesignError
        The loop diverges on the model.
    """
    r = move.reference(model.Ts)
    t = np.arange(r.size) * model.Ts
    y = predict(model, structure, params, r)
    return move_metrics(t, r, y[0], move, y[-1] if y.shape[0] > 1 else None)


@dataclass(frozen=True, eq=False)
class MoveRecord:
    """A move run on the drive, its prediction and its figures.

    Attributes
    ----------
    label : str
        ``before`` (previous set) or ``after`` (new set).
    t : numpy.ndarray
        Time from the move start [s].
    r, y : numpy.ndarray
        Recorded reference and feedback [unit].
    y_last : numpy.ndarray or None
        Recorded last plant output (arm angle) when the plant has several.
    predicted : numpy.ndarray
        Predicted outputs on the design model for the recorded reference (n_out x N).
    metrics, predicted_metrics : MoveMetrics
    prediction_error : float
        RMS(measured - predicted) / distance.
    """

    label: str
    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    y_last: np.ndarray | None
    predicted: np.ndarray
    metrics: MoveMetrics
    predicted_metrics: MoveMetrics
    prediction_error: float


def move_record(label: str, Ts: float, r: np.ndarray, y: np.ndarray,
                y_last: np.ndarray | None, model: PlantModel, structure: str,
                params: Mapping[str, float], move: MoveSpec, band: float = 0.02
                ) -> MoveRecord:
    """A recorded move (reference ``r``, feedback ``y``, last output ``y_last``, sampled
    at ``Ts`` from the move start) against what ``params`` predicts on ``model`` for the
    same recorded reference; the measured settling within ``band``."""
    t = np.arange(r.size) * Ts
    # the recorded move in plant units from the recorded start (demand is rounded)
    used = replace(move, distance=float(r[-1] - r[0])) if r[-1] != r[0] else move
    yp = predict(model, structure, params, r)
    m = move_metrics(t, r, y, used, y_last, band)
    # an identified model has the feedback only: its residual vibration is then
    # that of the feedback, not of the arm angle
    pm = move_metrics(t, r, yp[0], used,
                      yp[-1] if y_last is not None and yp.shape[0] > 1 else None)
    err = prediction_error(y, yp[0], used.distance)
    if y_last is not None and yp.shape[0] > 1:
        err = max(err, prediction_error(y_last, yp[-1], used.distance))
    return MoveRecord(label, t, r, y, y_last, yp, m, pm, err)


def design_for_move(model: PlantModel, d: Design, move: MoveSpec, max_overshoot_pct: float,
                    constraints: MarginConstraints, uncertainty: UncertaintySet,
                    step: float = 1.15, tries: int = 24) -> Design:
    """The automatic lens design slowed down until the verify move's predicted
    overshoot is within ``max_overshoot_pct``: tau grows by ``step`` per try while the
    margins and the stability over ``uncertainty`` still hold (a plant with more modes
    than the structure cancels keeps an overshoot at the fastest tau the margins
    allow). ``d`` itself when it already meets the limit or nothing slower does.
    """
    if d.structure != "lpp" or d.info.get("rule") not in ("margins", "fixed-structure"):
        return d
    r = move.reference(model.Ts)

    def overshoot(x: Design) -> float:
        # on a record that sees the response settle: a slow suspension mode overshoots
        # after the default record ends
        try:
            return predicted_move(model, x.structure, x.params,
                                  move_to_settle(model, x.structure, x.params, move)
                                  ).overshoot_pct
        except DesignError:
            return math.inf

    first = overshoot(d)
    if first <= max_overshoot_pct or r.size < 2:
        return d
    if d.info["rule"] == "fixed-structure":
        return _slower_gain(model, d, overshoot, first, max_overshoot_pct, constraints,
                            uncertainty, step, tries)
    tau = float(d.info["tau"])
    for k in range(1, tries + 1):
        t = tau * step ** k
        x = design_lpp_pzc(model, tau=t, constraints=constraints, uncertainty=uncertainty)
        if x.info["violations"] or x.info["warnings"]:
            continue
        cand = evaluate(model, controller("lpp", x.params, model.Ts), t, (), constraints,
                        uncertainty)
        if not cand.feasible:
            continue
        os = overshoot(x)
        if os <= max_overshoot_pct:
            return Design(x.method, x.structure, x.params,
                          {**x.info, "rule": "margins+overshoot",
                           "automatic": d.info.get("automatic"), "fastest_tau": tau,
                           "fastest_overshoot_pct": first}, x.poles, x.zeros)
    return d


def _slower_gain(model: PlantModel, d: Design, overshoot: Callable[[Design], float],
                 first: float, max_overshoot_pct: float, constraints: MarginConstraints,
                 uncertainty: UncertaintySet, step: float, tries: int) -> Design:
    """The fixed-structure set with its gain divided by ``step`` per try (same shape,
    a slower loop) until the predicted overshoot is within the limit."""
    shape = str(d.info["automatic"]["shape"])
    for k in range(1, tries + 1):
        x = scale_gain(model, d.params, shape, step ** -k, constraints, uncertainty)
        if not x.candidate.feasible:
            continue
        y = fixed_structure_design(model, x, constraints, d.info.get("lpp_family", ""))
        os = overshoot(y)
        if os <= max_overshoot_pct:
            return Design(y.method, y.structure, y.params,
                          {**y.info, "rule": "fixed-structure+overshoot",
                           "fastest_gain": d.params["Kpz"], "fastest_overshoot_pct": first},
                          y.poles, y.zeros)
    return d


def move_to_settle(model: PlantModel, structure: str, params: Mapping[str, float],
                   move: MoveSpec, horizon_s: float = 2.0, max_samples: int = 20000
                   ) -> MoveSpec:
    """``move`` with a record long enough to see the predicted response settle (2 %
    band): 1.5 x the predicted settling time, at least ``move.duration``, at most
    ``horizon_s`` and ``max_samples`` samples."""
    H = min(horizon_s, max_samples * model.Ts)
    if move.duration >= H:
        return move
    try:
        m = predicted_move(model, structure, params, replace(move, duration=H))
    except DesignError:
        return move
    ts = m.settling_time if math.isfinite(m.settling_time) else H
    want = min(H, 1.5 * ts)
    return replace(move, duration=want) if want > move.duration else move


#: an automatic set's verify move may use this share of the overshoot limit on the
#: model; the rest is room for the feedback noise and the model's error
GENTLE_SHARE = 0.5
#: the automatic lens rules (the move may be made gentler for them, never for a set the
#: user chose with --tau or --radius)
AUTOMATIC_RULES = ("margins", "margins+overshoot", "fixed-structure",
                   "fixed-structure+overshoot")


def gentler_move(model: PlantModel, d: Design, move: MoveSpec, max_overshoot_pct: float,
                 tries: int = 20) -> tuple[MoveSpec, float]:
    """When the fastest set that meets the margins still overshoots the verify move on
    the model (a plant with more modes than the structure cancels, hit by a near step):
    the move with its acceleration halved (velocity x sqrt(0.5)) per try, the distance
    kept, until the predicted overshoot is within ``max_overshoot_pct`` -- the move an
    engineer verifies such an axis with rather than a step (docs/autotune.md). Returns
    (move, acceleration factor); ``move`` and 1.0 when it already meets the limit or no
    gentler move does."""
    def os_of(m: MoveSpec) -> float:
        try:
            return predicted_move(model, d.structure, d.params, m).overshoot_pct
        except DesignError:
            return math.inf

    if os_of(move) <= max_overshoot_pct:
        return move, 1.0
    k = 1.0
    for _ in range(tries):
        k *= 0.5
        m = slowed_move(move, k)
        if os_of(m) <= max_overshoot_pct:
            return m, k
        if m.duration / model.Ts > 20000:          # no longer a record the drive keeps
            break
    return move, 1.0


def design_move_set(method: str, model: PlantModel, move: MoveSpec, max_overshoot_pct: float,
                    constraints: MarginConstraints, uncertainty: UncertaintySet, *,
                    radius: float | None = None, tau: float | None = None,
                    pole: float | None = None, fit_move: bool = True
                    ) -> tuple[Design, MoveSpec]:
    """The set ``lpp-pzc`` / ``pid-pzc`` design on ``model`` for the verify ``move``, and
    the move record that sees its predicted response settle (``fit_move``): what the
    commissioning workflow writes, and what the web console predicts before anything is
    written (one home for both).

    Raises
    ------
    DesignError, ConfigError
        No set meets the constraints; the method is not a move method.
    """
    if method == "lpp-pzc":
        d = design_lpp_pzc(model, radius, tau, constraints=constraints,
                           uncertainty=uncertainty)
        d = design_for_move(model, d, move, max_overshoot_pct, constraints, uncertainty)
        if fit_move and d.info.get("rule") in AUTOMATIC_RULES:
            move, k = gentler_move(model, d, move_to_settle(model, d.structure, d.params,
                                                            move),
                                   GENTLE_SHARE * max_overshoot_pct)
            if k < 1.0:
                d = replace(d, info={**d.info, "move_acceleration_factor": k})
    elif method == "pid-pzc":
        d = design_pid_pzc(model, pole, constraints=constraints, uncertainty=uncertainty)
    else:
        raise ConfigError(f"method (={method!r}) is not a move method: lpp-pzc or pid-pzc")
    if fit_move:
        move = move_to_settle(model, d.structure, d.params, move)
    return d, move
