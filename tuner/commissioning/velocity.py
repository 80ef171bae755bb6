"""Commissioning of the drive's velocity loop (``--loop velocity``, method ``velocity-pi``):
the design, the predicted velocity step, its figures and the verdict. Pure: no bus.

* :func:`design_velocity_loop` -- the ``velocity-pi`` set of :mod:`tuner.design.velocity_pi`
  (Ki = 1 / T0 on the velocity pole, Kp = T0 / (Gp tau)) on the low-frequency one-mass
  asymptote Gp / (s (T0 s + 1)) of the model, with ``tau`` given or chosen: the
  fastest tau of a grid whose predicted step on the WHOLE model (its ZOH with the
  computation delay, so a two-mass arm's resonance counts) is stable, overshoots no
  more than ``overshoot_pct``, has every pole of the digital loop inside ``radius``
  and whose loop meets the margin constraints (GM, PM, Ms, delay margin) on the model;
* :func:`velocity_step_record` -- a measured velocity step (the drive's recorder,
  velocity and velocity demand per sample) against the predicted one: overshoot,
  settling into the velocity window, prediction error;
* :func:`velocity_loop_margins` -- GM / PM / Ms / delay margin of the digital velocity
  loop on the model (the open loop C(z) V(z), V the ZOH velocity the law measures);
* :func:`velocity_verdict` -- the checks that accept or reject the set.

docs/velocity-loop.md says how the pieces fit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from protocol.schemas import VerifyThresholds
from tuner.commissioning.checks import Check
from tuner.commissioning.design import Design
from tuner.commissioning.measure import frf_margins
from tuner.design.constrained import DEFAULT_CONSTRAINTS, MarginConstraints, lowfreq_onemass
from tuner.design.discrete import zoh
from tuner.design.velocity_pi import design_velocity_pi, velocity_loop_poles, velocity_step

METHOD = "velocity-pi"
#: the automatic tau: the predicted step's overshoot limit [%] and pole radius
AUTO_OVERSHOOT_PCT = 5.0
AUTO_RADIUS = 0.999
#: the velocity window of the verification: |v - step| within this share of the step
WINDOW = 0.02


def _figures(model: PlantModel, Kp: float, Ki: float, tau: float) -> dict[str, Any]:
    poles, Ts, delay = velocity_loop_poles(model, Kp, Ki)
    n = int(math.ceil(12 * tau / Ts)) + 20
    _, v = velocity_step(model, Kp, Ki, n)
    stable = bool(np.all(np.abs(poles) < 1.0))
    return {"max_pole": float(np.max(np.abs(poles))) if poles.size else 0.0,
            "stable": stable, "poles": poles,
            "overshoot_pct": float(max(0.0, v.max() - 1.0) * 100.0) if stable else math.inf,
            "settling_s": settling_time(v, 1.0, WINDOW, Ts) if stable else math.inf}


def meets(margins: dict[str, Any], c: MarginConstraints) -> bool:
    """The margins satisfy the constraints."""
    return bool(margins["gain_margin_db"] >= c.min_gm_db
                and margins["phase_margin_deg"] >= c.min_pm_deg
                and margins["ms"] <= c.max_ms
                and margins["delay_margin_samples"] >= c.min_delay_margin)


def design_velocity_loop(model: PlantModel, tau: float | None = None,
                         overshoot_pct: float = AUTO_OVERSHOOT_PCT,
                         radius: float = AUTO_RADIUS,
                         constraints: MarginConstraints = DEFAULT_CONSTRAINTS) -> Design:
    """The velocity-pi set for ``model`` (module docstring).

    Raises
    ------
    DesignError
        The model has no single integrator (no velocity loop), or no tau of the grid
        meets the limits.
    """
    one = lowfreq_onemass(model)
    Ts = model.Ts
    rule: dict[str, Any]
    if tau is None:
        grid = np.geomspace(4.0 * Ts * (model.delay_samples + 1), 2.0, 80)
        for cand in grid:
            d = design_velocity_pi(one, float(cand))
            f = _figures(model, d.Kp, d.Ki, float(cand))
            if f["stable"] and f["max_pole"] <= radius and f["overshoot_pct"] <= overshoot_pct \
                    and meets(velocity_loop_margins(model, d.Kp, d.Ki), constraints):
                tau = float(cand)
                break
        else:
            raise DesignError(f"no velocity loop time constant in [{grid[0]:.3g}, "
                              f"{grid[-1]:g}] s keeps the predicted step within "
                              f"{overshoot_pct:g} % overshoot, the poles inside "
                              f"{radius:g} and the margins {constraints.as_dict()} on "
                              f"{model.name!r}")
        rule = {"rule": "fastest tau with the predicted step within "
                        f"{overshoot_pct:g} % overshoot, poles inside {radius:g}, "
                        "margins met"}
    else:
        rule = {"rule": "given"}
    d = design_velocity_pi(one, tau)
    f = _figures(model, d.Kp, d.Ki, tau)
    if not f["stable"]:
        raise DesignError(f"velocity-pi with tau {tau:g} s is unstable on {model.name!r}: "
                          f"max |pole| = {f['max_pole']:.4f}")
    info = {"tau": tau, **rule, "Gp": one.params["Gp"], "T0": one.params["T0"],
            "max_pole_radius": f["max_pole"], "predicted_overshoot_pct": f["overshoot_pct"],
            "predicted_settling_s": f["settling_s"]}
    margins = velocity_loop_margins(model, d.Kp, d.Ki)
    info["loop_margins"] = margins
    info["gain_margin_db"] = margins["gain_margin_db"]
    info["phase_margin_deg"] = margins["phase_margin_deg"]
    return Design(METHOD, METHOD, d.params, info, f["poles"], np.zeros(0, complex))


def velocity_loop_margins(model: PlantModel, Kp: float, Ki: float,
                          lines: int = 2000) -> dict[str, Any]:
    """The margins of the digital velocity loop on ``model``: the open loop
    ``L = Kp (1 + Ki T z / (z - 1)) * (z - 1) / (T z) * P(z)`` on ``lines`` log-spaced
    lines up to 0.99 Nyquist, P the ZOH of the model with its computation delay
    (docs/velocity-loop.md). A dict of :class:`~tuner.commissioning.measure.FrfMargins`."""
    p = zoh(model)
    T = p.Ts
    f = np.geomspace(1e-3 / T, 0.495 / T, int(lines))
    z = np.exp(2j * np.pi * f * T)
    P = np.polyval(p.num, z) / np.polyval(p.den, z) * z ** (-int(p.delay))
    V = (z - 1.0) / (T * z) * P
    C = Kp * (1.0 + Ki * T * z / (z - 1.0))
    return frf_margins(f, C * V, T).to_dict()


def settling_time(v: np.ndarray, step: float, window: float, Ts: float) -> float:
    """The time from the start after which ``v`` stays within ``window * |step|`` of
    ``step`` [s] (inf when it does not end inside)."""
    out = np.abs(np.asarray(v, float) - step) > window * abs(step)
    if out.size == 0 or out[-1]:
        return math.inf
    k = np.flatnonzero(out)
    return float((k[-1] + 1) * Ts) if k.size else 0.0


@dataclass(frozen=True)
class VelocityStepRecord:
    """A velocity step on the drive, from the step on (per servo sample).

    Attributes
    ----------
    label : str
        ``before`` (the previous set) or ``after`` (the new one).
    step : float
        The velocity demand [plant unit/s].
    Ts : float
    measured, predicted : numpy.ndarray
        The drive's velocity and the model's for the same demand [plant unit/s].
    overshoot_pct, settling_s, final_error_pct, prediction_error : float
        Overshoot over the step, time into the velocity window (``WINDOW``) for good,
        |v - step| at the end, relative RMS of measured - predicted.
    """

    label: str
    step: float
    Ts: float
    measured: np.ndarray = field(repr=False)
    predicted: np.ndarray = field(repr=False)
    overshoot_pct: float
    settling_s: float
    final_error_pct: float
    prediction_error: float
    predicted_overshoot_pct: float
    predicted_settling_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "step": self.step, "samples": int(self.measured.size),
                "window_pct": WINDOW * 100.0, "overshoot_pct": self.overshoot_pct,
                "settling_s": self.settling_s, "final_error_pct": self.final_error_pct,
                "prediction_error": self.prediction_error,
                "predicted_overshoot_pct": self.predicted_overshoot_pct,
                "predicted_settling_s": self.predicted_settling_s}


def velocity_step_record(label: str, model: PlantModel, params: dict[str, float],
                         velocity: np.ndarray, demand: np.ndarray, Ts: float
                         ) -> VelocityStepRecord:
    """The figures of a recorded step: ``velocity`` and ``demand`` per sample (the
    demand leaves 0 once within the record and ends on the step, a ramp of a few
    samples allowed). The prediction is the model loop's response to the recorded
    demand itself (its increments times the unit step response).

    Raises
    ------
    ConfigError
        The record holds no step of the demand.
    """
    demand = np.asarray(demand, float)
    k = np.flatnonzero(demand != 0.0)
    if k.size == 0 or demand[-1] == 0.0:
        raise ConfigError("the velocity record holds no step of the velocity demand")
    k0 = int(k[0])
    step = float(demand[-1])
    v = np.asarray(velocity, float)[k0:]
    _, unit = velocity_step(model, params["Kp"], params["Ki"], v.size)
    inc = np.diff(demand[k0:], prepend=0.0)
    pred = np.convolve(inc, unit)[:v.size]
    s = abs(step)
    over = float(max(0.0, (v.max() - step) / step if step > 0 else (v.min() - step) / step))
    pover = float(max(0.0, (pred.max() - step) / step if step > 0 else
                      (pred.min() - step) / step))
    return VelocityStepRecord(
        label=label, step=step, Ts=Ts, measured=v, predicted=pred,
        overshoot_pct=over * 100.0, settling_s=settling_time(v, step, WINDOW, Ts),
        final_error_pct=float(abs(v[-1] - step) / s * 100.0),
        prediction_error=float(np.sqrt(np.mean((v - pred) ** 2)) / s),
        predicted_overshoot_pct=pover * 100.0,
        predicted_settling_s=settling_time(pred, step, WINDOW, Ts))


def velocity_noise_pct(sigma: float, step: float, Ts: float, velocity: float) -> float:
    """The overshoot a 3 sigma excursion of the measured velocity's noise shows [%]: the
    backward difference of a position with noise (or encoder step) ``max(sigma, step)``
    has sqrt(2) max(sigma, step) / Ts of it."""
    return 300.0 * math.sqrt(2.0) * max(sigma, step) / Ts / abs(velocity)


def default_settling_s(rec: VelocityStepRecord) -> float:
    """The settling limit when none is given: twice the predicted settling time, at
    least the predicted one plus 10 samples."""
    return max(2.0 * rec.predicted_settling_s, rec.predicted_settling_s + 10 * rec.Ts)


def velocity_verdict(rec: VelocityStepRecord, thresholds: VerifyThresholds,
                     max_settling_s: float | None = None, noise_pct: float = 0.0
                     ) -> list[Check]:
    """Overshoot (its limit plus ``noise_pct``), settling into the velocity window
    (``max_settling_s``, default :func:`default_settling_s`), prediction error."""
    t = thresholds
    if max_settling_s is None:
        max_settling_s = t.max_settling_s if t.max_settling_s is not None \
            else default_settling_s(rec)
    lim = t.max_overshoot_pct + noise_pct
    out = [Check("overshoot", rec.overshoot_pct, lim, rec.overshoot_pct <= lim,
                 f"velocity overshoot {rec.overshoot_pct:.2f} % (limit "
                 f"{t.max_overshoot_pct:g} %" + (f" + {noise_pct:.2g} % noise" if noise_pct
                                                 else "") + ")"),
           Check("settling", rec.settling_s, max_settling_s,
                 rec.settling_s <= max_settling_s,
                 f"velocity within {WINDOW * 100:g} % of the step after "
                 f"{rec.settling_s * 1e3:.2f} ms (limit {max_settling_s * 1e3:.3g} ms)"),
           Check("prediction_error", rec.prediction_error, t.max_prediction_error,
                 rec.prediction_error <= t.max_prediction_error,
                 f"velocity step vs prediction: relative RMS error "
                 f"{rec.prediction_error:.3f} (limit {t.max_prediction_error:g})")]
    return out
