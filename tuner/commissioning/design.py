"""Design on a model: the controller set a commissioning method writes to the drive.

Pure: no bus, no clock.

* :func:`design_lpp_pzc` -- LPP (Urakawa Eqs. 6-14) with tau chosen automatically as
  the fastest tau meeting the margin constraints on the model and stable over its
  uncertainty set (:func:`tuner.design.constrained.choose_lens_tau`; ``radius``: the
  older rule, the smallest tau whose determined poles stay inside it; ``tau``: given),
  then PZC (Eqs. 15-17) cancelling the oscillatory assigned pair. When no tau of the
  LPP family meets the constraints, the lens structure is optimised directly for the
  largest integral gain that does (:func:`tuner.design.fixed_structure.optimise_lens`,
  :func:`fixed_structure_design`).
* :func:`design_pid_pzc` -- the sec. 4.2 digital 2DOF PID by LPP on the model's
  low-frequency asymptote Gp/(s(T0 s+1)) (triple pole ``pole``, automatic by the same
  constraints: :func:`tuner.design.constrained.choose_pid_pole`), then alpha, beta
  cancelling the least damped closed-loop pair of the loop on the whole model (PZC).
* :func:`bootstrap_design` -- the set that closes the loop for identification when a
  drive has none: the same constraints on the declared model, met on the worst corners
  of its uncertainty set (:func:`tuner.design.constrained.bootstrap_lens_tau`).

Every design carries its robustness figures on the model (``info["margins"]``,
:func:`tuner.design.robustness.loop_robustness`) and the constraints it was judged by.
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
from tuner.design.constrained import DEFAULT_CONSTRAINTS, ConstraintsNotMet, \
    MarginConstraints, \
    bootstrap_lens_tau, bootstrap_pid_pole, choose_lens_tau, choose_pid_pole, \
    lowfreq_onemass
from tuner.design.discrete import DiscretePlant, zoh
from tuner.design.fixed_structure import FixedStructureDesign, optimise_lens
from tuner.design.lpp import design_digital_pid, lens_structure, stability_bound
from tuner.design.pzc import digital_pzc
from tuner.design.robustness import loop_robustness
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY, UncertaintySet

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


_HOW = ("restart the drive with that structure (drive-emulator --node ID:PLANT --structure "
        "{st}, or \"structure\": \"{st}\" in its config file)")


def _integrating(model: PlantModel) -> bool:
    den = np.trim_zeros(np.asarray(model.tf(0)[1], float), "f")
    return bool(den.size) and abs(den[-1]) <= 1e-12 * float(np.max(np.abs(den)))


def method_for_drive(node_id: int, structure: str, declared: PlantModel | None,
                     requested: str | None = None) -> str:
    """The commissioning method for a drive's controller structure and declared plant,
    or one line saying which structure to set and how.

    ``lpp`` (the lens structure: a stable plant) takes ``lpp-pzc``, ``pid`` takes
    ``pid-pzc``, ``sac`` takes ``pfc-sac``; an integrating declared plant under ``lpp``
    is refused (its design has no stable interval of tau): set ``pid``.

    Raises
    ------
    ConfigError
        No method fits; the message names the structure to set and how.
    """
    by_structure = {v: k for k, v in STRUCTURE_OF.items()}
    if requested is not None and STRUCTURE_OF[requested] != structure:
        want = STRUCTURE_OF[requested]
        raise ConfigError(f"method {requested!r} designs a {want!r} set but drive "
                          f"{node_id} runs {structure!r}: " + _HOW.format(st=want))
    method = requested or by_structure.get(structure)
    if method is None:
        raise ConfigError(f"drive {node_id} runs controller structure {structure!r}; no "
                          f"commissioning method for it (allowed: {sorted(by_structure)})")
    if method == "lpp-pzc" and declared is not None and _integrating(declared):
        raise ConfigError(f"drive {node_id} runs the lens structure 'lpp' on the "
                          f"integrating plant {declared.name!r}, which it cannot stabilise "
                          "with margins: use the 2DOF PID, " + _HOW.format(st="pid") +
                          ", then commission with --method pid-pzc")
    return method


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


#: what the automatic design asks beyond the constraints on an identified model, so that
#: the true plant still meets them despite the fit's error (docs/autotune.md)
IDENTIFIED_BACKOFF = {"gm_db": 0.5, "pm_deg": 2.0, "ms_rel": 0.03, "delay_rel": 0.05}


def backed_off(c: MarginConstraints, backoff: Mapping[str, float] = IDENTIFIED_BACKOFF
               ) -> MarginConstraints:
    """``c`` tightened by ``backoff`` (the design constraints on an identified model)."""
    return MarginConstraints(min_gm_db=min(60.0, c.min_gm_db + backoff["gm_db"]),
                             min_pm_deg=min(89.0, c.min_pm_deg + backoff["pm_deg"]),
                             max_ms=max(1.0 + 1e-6, c.max_ms * (1 - backoff["ms_rel"])),
                             min_delay_margin=c.min_delay_margin * (1 + backoff["delay_rel"]))


def _robust_info(plant: DiscretePlant, ctrl: an.DiscreteController,
                 constraints: MarginConstraints) -> dict[str, Any]:
    """The ``margins`` of a loop on the model and the constraints it misses."""
    rob = loop_robustness(plant, ctrl)
    return {"margins": rob.as_dict(), "constraints": constraints.as_dict(),
            "violations": list(constraints.violations(rob)),
            "gain_margin_db": rob.gain_margin_db, "phase_margin_deg": rob.phase_margin_deg}


def design_lpp_pzc(model: PlantModel, radius: float | None = None, tau: float | None = None,
                   gamma: Sequence[float] = DEFAULT_GAMMA, pzc: bool = True,
                   constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                   uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY,
                   bootstrap: bool = False) -> Design:
    """LPP + PZC for the Fig. 6 structure on ``model`` (Ts and delay of the drive).

    Parameters
    ----------
    model : PlantModel
        Plant with the drive's Ts and delay (feedback = output 0).
    radius : float, optional
        The radius rule instead of the margins: the smallest tau whose determined poles
        stay inside this radius, (0, 1].
    tau : float, optional
        CDM equivalent time constant [s] (an override: no search).
    pzc : bool
        With the feedforward of Eqs. 16/17 (False: dz = ez = 0).
    constraints, uncertainty
        What the automatic tau must meet (neither ``tau`` nor ``radius`` given).
    bootstrap : bool
        The automatic tau by the bootstrap rule (the constraints on the worst corners of
        ``uncertainty`` as well).

    Raises
    ------
    ConstraintsNotMet
        No tau meets the constraints (the message names the best reachable margins).
    """
    st = lens_structure(model, gamma)
    rule: dict[str, Any]
    if tau is not None:
        rule = {"rule": "tau"}
    elif radius is not None:
        bound = stability_bound(st, radius)
        tau = bound.tau_bound
        rule = {"rule": "radius", "tau_bound": bound.tau_bound}
    else:
        pick = bootstrap_lens_tau if bootstrap else choose_lens_tau
        try:
            ch = pick(model, constraints, uncertainty, gamma=tuple(gamma))
        except ConstraintsNotMet as err:
            fs = optimise_lens(model, constraints, uncertainty, corners=bootstrap)
            return fixed_structure_design(model, fs, constraints, str(err))
        tau = ch.value
        rule = {"rule": "margins", "automatic": ch.as_dict()}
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
    info = {"tau": tau, "radius": radius, **rule, "gamma": list(d.gamma),
            "assigned_poles": d.assigned_poles,
            "determined_poles": d.determined_poles,
            "max_determined_radius": d.max_determined_radius, "pzc_zeros": zeros,
            "dz_scaled": d.Kpz * dz, "ez_scaled": d.Kpz * ez,
            "warnings": list(st.warnings(d)),
            **_robust_info(plant, ctrl, constraints),
            "max_pole_radius": float(np.max(np.abs(poles)))}
    return Design("lpp-pzc", "lpp", params, info, poles, an.reference_zeros(plant, ctrl))


def fixed_structure_design(model: PlantModel, fs: FixedStructureDesign,
                           constraints: MarginConstraints, why: str = "") -> Design:
    """The ``lpp-pzc`` set of a fixed-structure optimisation (the fallback when no tau of
    the LPP family meets the constraints): the optimised Kpz, az, bz, cz and no
    feedforward (dz = ez = 0). PZC cancels the oscillatory pair of a CDM target; the
    fallback has none, and cancelling its least damped closed-loop pair instead gave
    feedforward gains of -6 and a predicted 89 % overshoot on a plant whose 1DOF loop
    overshoots 10 % (docs/robust-design.md)."""
    plant = zoh(model)
    params = {"Kpz": fs.Kpz, "az": fs.az, "bz": fs.bz, "cz": fs.cz, "dz": 0.0, "ez": 0.0}
    ctrl = controller("lpp", params, plant.Ts)
    poles = an.closed_loop_poles(plant, ctrl)
    info = {"tau": None, "rule": "fixed-structure", "automatic": fs.as_dict(),
            "lpp_family": why, "pzc_zeros": np.zeros(0, dtype=complex), "dz_scaled": 0.0,
            "ez_scaled": 0.0, "warnings": [],
            **_robust_info(plant, ctrl, constraints),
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


def design_pid_pzc(model: PlantModel, pole: float | None = None, pzc: bool = True,
                   constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                   uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY,
                   bootstrap: bool = False) -> Design:
    """2DOF digital PID (sec. 4.2) + PZC on ``model`` (feedback = output 0).

    Parameters
    ----------
    model : PlantModel
        Integrating plant at the drive's Ts and delay (e.g. the two-mass arm).
    pole : float, optional
        Continuous triple pole of the one-mass design [rad/s] (an override); default
        the fastest pole meeting ``constraints`` over ``uncertainty``.
    pzc : bool
        Cancel the least damped closed-loop pair (else the double zero on the pole).
    bootstrap : bool
        The automatic pole by the bootstrap rule.

    Raises
    ------
    ConstraintsNotMet
        No pole meets the constraints.
    """
    one = lowfreq_onemass(model)
    Gp, T0 = one.params["Gp"], one.params["T0"]
    rule: dict[str, Any] = {"rule": "pole"}
    if pole is None:
        pick = bootstrap_pid_pole if bootstrap else choose_pid_pole
        ch = pick(model, constraints, uncertainty, design_model=one)
        pole = ch.value
        rule = {"rule": "margins", "automatic": ch.as_dict()}
    base = design_digital_pid(one, pole)
    T = base.Ts
    plant = zoh(model)
    cl = an.closed_loop_poles(plant, an.pid_controller(base.Kp, base.Ki, base.Kd,
                                                        base.alpha, base.beta, T))
    osc = an.oscillating_pair(cl, T)
    dp = design_digital_pid(one, pole, zeros=osc) if pzc else base
    params = {"Kp": dp.Kp, "Ki": dp.Ki, "Kd": dp.Kd, "alpha": dp.alpha, "beta": dp.beta}
    ctrl = controller("pid", params, T)
    info = {"pole": -abs(pole), **rule, "Gp": Gp, "T0": T0, "oscillating_pole": osc,
            "zeros": dp.zeros, "multiple_alpha_beta": [base.alpha, base.beta],
            "assigned_poles": dp.assigned_poles, "determined_poles": dp.determined_poles,
            **_robust_info(plant, ctrl, constraints),
            "max_pole_radius": float(np.max(np.abs(cl)))}
    return Design("pid-pzc", "pid", params, info, cl, an.reference_zeros(plant, ctrl))


def bootstrap_design(method: str, declared: PlantModel,
                     constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                     uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY) -> Design:
    """The set that closes the loop for identification when the drive has none: the
    margin constraints on the declared model, held on the worst corners of its
    uncertainty set (the declared model may be off by that much), without PZC.

    Raises
    ------
    ConfigError
        ``method`` identifies no model (``pfc-sac``).
    ConstraintsNotMet
        No set meets the constraints even on the declared model alone (when the
        corners are out of reach, the set meets them on the declared model and is
        stable over the uncertainty set; ``info["bootstrap_fallback"]`` says why).
    """
    if method not in ("lpp-pzc", "pid-pzc"):
        raise ConfigError(f"method {method!r} has no identification set (allowed: lpp-pzc, "
                          "pid-pzc)")
    fn = design_lpp_pzc if method == "lpp-pzc" else design_pid_pzc
    try:
        return fn(declared, pzc=False, constraints=constraints, uncertainty=uncertainty,
                  bootstrap=True)
    except ConstraintsNotMet as err:
        # the corners out of reach: the design rule itself (the constraints on the
        # declared model, stable over every member of its uncertainty set)
        d = fn(declared, pzc=False, constraints=constraints, uncertainty=uncertainty)
        return Design(d.method, d.structure, d.params,
                      {**d.info, "bootstrap_fallback": f"corners not reachable: {err}"},
                      d.poles, d.zeros)
