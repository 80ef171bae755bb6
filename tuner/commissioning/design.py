"""Design on a model: the controller set a commissioning method writes to the drive.

Pure: no bus, no clock.

* :func:`design_lpp_pzc` -- LPP (Urakawa Eqs. 6-14) with tau chosen automatically as
  the smallest tau whose determined poles stay inside ``radius`` (bisection of
  :func:`tuner.design.lpp.stability_bound`), then PZC (Eqs. 15-17) cancelling the
  oscillatory assigned pair.
* :func:`design_pid_pzc` -- the sec. 4.2 digital 2DOF PID by LPP on the model's
  low-frequency asymptote Gp/(s(T0 s+1)) (triple pole ``pole``), then alpha, beta
  cancelling the least damped closed-loop pair of the loop on the whole model (PZC).
* :func:`bootstrap_design` -- a conservative set to close the loop for identification
  when a drive has none.
* :func:`controller` -- the analysis controller of a drive structure's set.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from protocol.errors import ConfigError
from protocol.paramset import ParamSet
from protocol.plant import PlantModel
from tuner.design import analysis as an
from tuner.design.cdm import DEFAULT_GAMMA
from tuner.design.constrained import lowfreq_onemass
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

    def param_set(self, plant: str | None = None) -> ParamSet:
        """The set as the one contract (``servotwin.params/1``): structure, values,
        provenance (method, plant, tau, the design's gain and phase margins)."""
        margins = {k: self.info[k] for k in ("gain_margin_db", "phase_margin_deg")
                   if k in self.info}
        return ParamSet.from_mapping(self.structure, self.params, {
            "method": self.method, "plant": plant, "tau": self.info.get("tau"),
            "margins": margins or None})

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

    @classmethod
    def given(cls, method: str, params: Mapping[str, float]) -> "Design":
        """An expert set used instead of a design (``info = {"override": True}``)."""
        return cls(method, STRUCTURE_OF[method], {k: float(v) for k, v in params.items()},
                   {"override": True}, np.zeros(0, complex), np.zeros(0, complex))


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
    """(Gp, T0) of the low-frequency asymptote Gp/(s(T0 s+1)) of an integrating plant
    (:func:`tuner.design.constrained.lowfreq_onemass`).

    Raises
    ------
    DesignError
        The plant has no single integrator, or the asymptote is not of that form.
    """
    one = lowfreq_onemass(model)
    return one.params["Gp"], one.params["T0"]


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
    one = lowfreq_onemass(model)
    Gp, T0 = one.params["Gp"], one.params["T0"]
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


def bootstrap_design(method: str, declared: PlantModel, radius: float = 0.9,
                     pole: float = -200.0) -> Design:
    """A conservative set from the declared model that closes the loop for
    identification when the drive has none: LPP at three times the smallest tau for
    ``radius``, or the PID at a quarter of ``pole``, both without PZC.

    Raises
    ------
    ConfigError
        ``method`` identifies no model (``pfc-sac``).
    """
    if method == "lpp-pzc":
        tau = 3.0 * design_lpp_pzc(declared, radius).info["tau"]
        return design_lpp_pzc(declared, radius, tau=tau, pzc=False)
    if method == "pid-pzc":
        return design_pid_pzc(declared, pole / 4.0, pzc=False)
    raise ConfigError(f"method {method!r} has no identification set (allowed: lpp-pzc, "
                      "pid-pzc)")
