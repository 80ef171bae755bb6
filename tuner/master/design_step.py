"""Pure parts of commissioning: design on a model, prediction, move metrics, verdict.

No bus, no clock. :mod:`tuner.master.commission` calls these between its I/O steps.

* :func:`design_lpp_pzc` -- LPP (Urakawa Eqs. 6-14) with tau chosen automatically as
  the smallest tau whose determined poles stay inside ``radius`` (bisection of
  :func:`tuner.design.lpp.stability_bound`), then PZC (Eqs. 15-17) cancelling the
  oscillatory assigned pair.
* :func:`design_pid_pzc` -- the sec. 4.2 digital 2DOF PID by LPP on the model's
  low-frequency asymptote Gp/(s(T0 s+1)) (triple pole ``pole``), then alpha, beta
  cancelling the least damped closed-loop pair of the loop on the whole model (PZC).
* :func:`predict` -- the designed loop's response on the model to a reference.
* :func:`move_metrics` / :func:`verdict` -- overshoot, settling time, residual
  vibration of the last output (the arm angle), tracking error; pass/fail.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from protocol.schemas import VerifyThresholds
from tuner.design import analysis as an
from tuner.design.cdm import DEFAULT_GAMMA
from tuner.design.discrete import zoh
from tuner.design.lpp import design_digital_pid, lens_structure, stability_bound
from tuner.design.pzc import digital_pzc

METHODS = ("lpp-pzc", "pid-pzc", "pfc-sac")
STRUCTURE_OF = {"lpp-pzc": "lpp", "pid-pzc": "pid", "pfc-sac": "sac"}


@dataclass(frozen=True)
class Design:
    """A designed controller set.

    Attributes
    ----------
    method : str
    structure : str
        Drive structure the set is for (``lpp``, ``pid``).
    params : Mapping[str, float]
        Parameter name -> value (the drive's names).
    info : Mapping[str, Any]
        Design figures (tau, determined poles, zeros, margins, ...), JSON-able.
    poles, zeros : numpy.ndarray
        z-plane closed-loop poles and reference zeros on the design model.
    """

    method: str
    structure: str
    params: Mapping[str, float]
    info: Mapping[str, Any]
    poles: np.ndarray = field(repr=False)
    zeros: np.ndarray = field(repr=False)

    def values(self, names: Sequence[str]) -> tuple[float, ...]:
        """The set in the drive's order ``names``.

        Raises
        ------
        ConfigError
            The drive's parameter names do not match the design.
        """
        if set(names) != set(self.params):
            raise ConfigError(f"drive parameters {list(names)} do not match the "
                              f"{self.method} design {list(self.params)}")
        return tuple(float(self.params[n]) for n in names)


def controller(structure: str, params: Mapping[str, float], Ts: float
               ) -> an.DiscreteController:
    """The analysis controller of a drive structure's parameter set."""
    p = {k: float(v) for k, v in params.items()}
    if structure == "lpp":
        return an.lens_controller(p["Kpz"], p["az"], p["bz"], p["cz"], p["dz"], p["ez"])
    if structure == "pid":
        return an.pid_controller(p["Kp"], p["Ki"], p["Kd"], p["alpha"], p["beta"], Ts)
    raise ConfigError(f"structure (={structure!r}) has no linear prediction here "
                      "(allowed: lpp, pid)")


def design_lpp_pzc(model: PlantModel, radius: float = 0.9, tau: float | None = None,
                   gamma: Sequence[float] = DEFAULT_GAMMA, pzc: bool = True) -> Design:
    """LPP + PZC for the Fig. 6 structure on ``model`` (Ts and delay of the drive).

    Parameters
    ----------
    model : PlantModel
        Plant with the drive's Ts and delay (feedback = output 0).
    radius : float
        Determined poles must stay inside this radius, (0, 1].
    tau : float, optional
        CDM equivalent time constant [s]; default: the smallest tau for ``radius``.
    pzc : bool
        With the feedforward of Eqs. 16/17 (False: dz = ez = 0).
    """
    st = lens_structure(model, gamma)
    bound = None
    if tau is None:
        bound = stability_bound(st, radius)
        tau = bound.tau_bound
    d = st.design(tau)
    dz = ez = 0.0
    zeros = np.zeros(0, dtype=complex)
    if pzc:
        z = digital_pzc(d)
        dz, ez, zeros = z.dz, z.ez, z.zeros
    params = {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz, "dz": dz, "ez": ez}
    plant = zoh(model)
    ctrl = controller("lpp", params, plant.Ts)
    poles = an.closed_loop_poles(plant, ctrl)
    mg = an.margins(plant, ctrl)
    info = {"tau": tau, "radius": radius, "tau_bound": None if bound is None else
            bound.tau_bound, "gamma": list(d.gamma), "assigned_poles": d.assigned_poles,
            "determined_poles": d.determined_poles,
            "max_determined_radius": d.max_determined_radius, "pzc_zeros": zeros,
            "dz_scaled": d.Kpz * dz, "ez_scaled": d.Kpz * ez,
            "gain_margin_db": mg.gain_margin_db, "phase_margin_deg": mg.phase_margin_deg,
            "max_pole_radius": float(np.max(np.abs(poles)))}
    return Design("lpp-pzc", "lpp", params, info, poles, an.reference_zeros(plant, ctrl))


def onemass_reduction(model: PlantModel) -> tuple[float, float]:
    """(Gp, T0) of the low-frequency asymptote Gp/(s(T0 s+1)) of an integrating plant.

    From s G(s) = N(s)/D1(s): Gp = N(0)/D1(0) and 1/(s G) = (T0 s + 1)/Gp to first
    order, so T0 = Gp d/ds[D1/N](0).

    Raises
    ------
    DesignError
        The plant has no single integrator, or the asymptote is not of that form.
    """
    num, den = model.tf(0)
    num = np.trim_zeros(np.asarray(num, float), "f")
    den = np.trim_zeros(np.asarray(den, float), "f")
    scale = float(np.max(np.abs(den)))
    if den.size < 2 or abs(den[-1]) > 1e-9 * scale or abs(den[-2]) <= 1e-12 * scale:
        raise DesignError(f"plant {model.name!r} must have exactly one integrator for the "
                          "2DOF PID design (denominator "
                          f"{den.tolist()})")
    D1 = den[:-1]
    n0, d0 = float(num[-1]), float(D1[-1])
    n1 = float(num[-2]) if num.size > 1 else 0.0
    d1 = float(D1[-2]) if D1.size > 1 else 0.0
    if n0 == 0.0:
        raise DesignError(f"plant {model.name!r} has a zero at s = 0")
    Gp = n0 / d0
    T0 = Gp * (d1 * n0 - d0 * n1) / (n0 * n0)
    if not (math.isfinite(Gp) and math.isfinite(T0)) or Gp <= 0 or T0 <= 0:
        raise DesignError(f"plant {model.name!r}: low-frequency asymptote Gp = {Gp:g}, "
                          f"T0 = {T0:g} s is not Gp/(s(T0 s+1)) with Gp, T0 > 0")
    return Gp, T0


def design_pid_pzc(model: PlantModel, pole: float = -200.0, pzc: bool = True) -> Design:
    """2DOF digital PID (sec. 4.2) + PZC on ``model`` (feedback = output 0).

    Parameters
    ----------
    model : PlantModel
        Integrating plant at the drive's Ts and delay (e.g. the two-mass arm).
    pole : float
        Continuous triple pole of the one-mass design [rad/s].
    pzc : bool
        Cancel the least damped closed-loop pair (else the double zero on the pole).
    """
    Gp, T0 = onemass_reduction(model)
    one = PlantModel(name=f"{model.name}-lowfreq", Ts=model.Ts,
                     delay_samples=model.delay_samples, num=(Gp,), den=(T0, 1.0, 0.0),
                     input_unit=model.input_unit, output_units=model.output_units[:1],
                     output_names=model.output_names[:1])
    base = design_digital_pid(one, pole)
    T = base.Ts
    plant = zoh(model)
    cl = an.closed_loop_poles(plant, an.pid_controller(base.Kp, base.Ki, base.Kd,
                                                        base.alpha, base.beta, T))
    osc = an.oscillating_pair(cl, T)
    dp = design_digital_pid(one, pole, zeros=osc) if pzc else base
    params = {"Kp": dp.Kp, "Ki": dp.Ki, "Kd": dp.Kd, "alpha": dp.alpha, "beta": dp.beta}
    ctrl = controller("pid", params, T)
    mg = an.margins(plant, ctrl)
    info = {"pole": -abs(pole), "Gp": Gp, "T0": T0, "oscillating_pole": osc,
            "zeros": dp.zeros, "multiple_alpha_beta": [base.alpha, base.beta],
            "assigned_poles": dp.assigned_poles, "determined_poles": dp.determined_poles,
            "gain_margin_db": mg.gain_margin_db, "phase_margin_deg": mg.phase_margin_deg,
            "max_pole_radius": float(np.max(np.abs(cl)))}
    return Design("pid-pzc", "pid", params, info, cl, an.reference_zeros(plant, ctrl))


# ----------------------------------------------------------------- moves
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
            v = getattr(self, n)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"move {n} (={v!r}) must be finite and > 0")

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
                 y_last: np.ndarray | None = None) -> MoveMetrics:
    """Metrics of a move record (``t`` from the move start; r, y absolute)."""
    t = np.asarray(t, float)
    r = np.asarray(r, float)
    y = np.asarray(y, float)
    x0 = float(r[0])
    target = x0 + move.distance
    sm = an.step_metrics(t, np.r_[x0, y[1:]], target)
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


@dataclass(frozen=True)
class Check:
    name: str
    value: float
    limit: float
    passed: bool
    text: str


def verdict(measured: MoveMetrics, prediction_error: float, th: VerifyThresholds,
            before: MoveMetrics | None = None) -> tuple[Check, ...]:
    """The pass/fail checks of a verification move."""
    out = [Check("overshoot", measured.overshoot_pct, th.max_overshoot_pct,
                 measured.overshoot_pct <= th.max_overshoot_pct,
                 f"overshoot {measured.overshoot_pct:.3f} % (limit "
                 f"{th.max_overshoot_pct:g} %)"),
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


def vibration_ratio_check(what: str, before: float, after: float, limit: float,
                          fmt: str) -> Check:
    """``before / after >= limit`` (a vibration measure improved by at least ``limit``)."""
    ratio = before / max(after, 1e-300)
    return Check("vibration_ratio", ratio, limit, ratio >= limit,
                 f"{what} {before:{fmt}} -> {after:{fmt}} (ratio {ratio:.2f}, limit "
                 f"{limit:g})")


def prediction_error(measured: np.ndarray, predicted: np.ndarray, distance: float) -> float:
    """RMS of measured - predicted, relative to the move distance."""
    d = np.asarray(measured, float) - np.asarray(predicted, float)
    return float(np.sqrt(np.mean(d * d)) / abs(distance))
