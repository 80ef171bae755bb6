"""Margin-constrained automatic design: the fastest design a servo engineer signs off.

The automatic choice of the LPP lens controller (its CDM ``tau``) and of the digital
2DOF PID (its triple ``pole``) is the *fastest* design that

1. has no warning (no controller pole outside the unit circle, a positive loop gain, a
   tau the sample rate can represent: :func:`tuner.design.lpp.lens_warnings`,
   :func:`pid_warnings`);
2. meets the :class:`MarginConstraints` on the model (default GM >= 10 dB,
   PM >= 40 deg, Ms <= 1.7, delay margin >= 3 samples);
3. keeps the closed loop stable on every member of the model's
   :class:`~tuner.design.uncertainty.UncertaintySet` (default gain +/-20 %, mode
   frequencies +/-10 %, damping x0.5, one extra sample of delay).

The search walks a log grid from the fast end and bisects the boundary between the last
rejected and the first accepted grid point; the cheap tests (warnings, nominal and
robust stability by eigenvalues) run before the margins. When nothing on the grid
passes, :class:`ConstraintsNotMet` names the candidate that came closest and its
margins.

The *bootstrap* choices (a set to enable a drive before its plant has been identified)
ask more: the margin constraints must hold on the corners of the uncertainty set where
they are worst, not only on the declared model. Rationale: ``docs/robust-design.md``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable, Sequence

import numpy as np

from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from tuner.design import analysis as an
from tuner.design.cdm import DEFAULT_GAMMA, check_gamma
from tuner.design.discrete import DiscretePlant, zoh
from tuner.design.robustness import Robustness, loop_robustness
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY, Perturbation, UncertaintySet, \
    perturb

__all__ = ["MarginConstraints", "DEFAULT_CONSTRAINTS", "Candidate", "ConstrainedChoice",
           "ConstraintsNotMet", "evaluate", "choose_lens_tau", "choose_pid_pole",
           "bootstrap_lens_tau", "bootstrap_pid_pole", "pid_warnings", "lowfreq_onemass"]


# ----------------------------------------------------------------------------- constraints
@dataclass(frozen=True)
class MarginConstraints:
    """What an accepted loop must have.

    Attributes
    ----------
    min_gm_db : float
        Gain margin [dB], in [0, 60]: the loop gain may change by this much, up or down.
    min_pm_deg : float
        Phase margin [deg], in [0, 90).
    max_ms : float
        Peak sensitivity max |1/(1+L)|, in (1, 100] (the modulus margin is 1/max_ms).
    min_delay_margin : float
        Extra loop delay tolerated [samples], in [0, 1000].
    """

    min_gm_db: float = 10.0
    min_pm_deg: float = 40.0
    max_ms: float = 1.7
    min_delay_margin: float = 3.0

    def __post_init__(self) -> None:
        for name, lo, hi, lo_open, hi_open in (("min_gm_db", 0.0, 60.0, False, False),
                                              ("min_pm_deg", 0.0, 90.0, False, True),
                                              ("max_ms", 1.0, 100.0, True, False),
                                              ("min_delay_margin", 0.0, 1000.0, False,
                                               False)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
                raise ConfigError(f"{name} (={v!r}) must be a number in {rng}")

    def violations(self, r: Robustness) -> tuple[str, ...]:
        """The constraints ``r`` misses, one phrase each (empty: all met)."""
        out = []
        if not r.stable:
            out.append(f"closed loop unstable (max |pole| {r.max_pole_radius:.4g})")
            return tuple(out)
        if abs(r.gain_margin_db) < self.min_gm_db:
            out.append(f"GM {r.gain_margin_db:.2f} dB < {self.min_gm_db:g} dB")
        if abs(r.phase_margin_deg) < self.min_pm_deg:
            out.append(f"PM {r.phase_margin_deg:.1f} deg < {self.min_pm_deg:g} deg")
        if r.ms > self.max_ms:
            out.append(f"Ms {r.ms:.3f} > {self.max_ms:g}")
        if r.delay_margin_samples < self.min_delay_margin:
            out.append(f"delay margin {r.delay_margin_samples:.2f} < "
                       f"{self.min_delay_margin:g} samples")
        return tuple(out)

    def slack(self, r: Robustness) -> float:
        """min over the constraints of (achieved / required), Ms inverted; >= 1: met.
        0 for an unstable loop."""
        if not r.stable:
            return 0.0
        parts = [self.max_ms / r.ms]
        if self.min_gm_db > 0:
            parts.append(abs(r.gain_margin_db) / self.min_gm_db)
        if self.min_pm_deg > 0:
            parts.append(abs(r.phase_margin_deg) / self.min_pm_deg)
        if self.min_delay_margin > 0:
            parts.append(r.delay_margin_samples / self.min_delay_margin)
        return float(min(parts))

    def describe(self) -> str:
        return (f"GM >= {self.min_gm_db:g} dB, PM >= {self.min_pm_deg:g} deg, "
                f"Ms <= {self.max_ms:g}, delay margin >= {self.min_delay_margin:g} samples")

    def as_dict(self) -> dict[str, float]:
        return {"min_gm_db": self.min_gm_db, "min_pm_deg": self.min_pm_deg,
                "max_ms": self.max_ms, "min_delay_margin": self.min_delay_margin}


DEFAULT_CONSTRAINTS = MarginConstraints()


# ----------------------------------------------------------------------------- evaluation
@dataclass(frozen=True)
class Candidate:
    """One design judged against the constraints.

    Attributes
    ----------
    value : float
        The design parameter (tau [s] or the PID pole [rad/s], negative).
    robustness : Robustness or None
        Figures on the model (None when an earlier test already rejected it).
    warnings : tuple of str
    violations : tuple of str
        What it misses (margins, robust stability, warnings), empty when accepted.
    robust_stable : bool or None
        Stable on every member of the uncertainty set (None: not tested).
    worst_case : str
        The uncertainty member with the largest closed-loop pole radius (or, for a
        bootstrap, the smallest slack), with that figure.
    """

    value: float
    robustness: Robustness | None
    warnings: tuple[str, ...]
    violations: tuple[str, ...]
    robust_stable: bool | None
    worst_case: str = ""
    score: float = 0.0

    @property
    def feasible(self) -> bool:
        return not self.violations

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "feasible": self.feasible,
                "violations": list(self.violations), "warnings": list(self.warnings),
                "robust_stable": self.robust_stable, "worst_case": self.worst_case,
                "margins": None if self.robustness is None else self.robustness.as_dict()}


class ConstraintsNotMet(DesignError):
    """No design on the searched range meets the constraints; ``best`` came closest."""

    def __init__(self, message: str, best: Candidate | None) -> None:
        super().__init__(message)
        self.best = best


class _MemberSet:
    """The perturbed plants of an uncertainty set, stacked by shape so that the
    closed-loop poles of one controller on all of them are one batched eigenvalue call
    (the loop of :func:`tuner.design.analysis.loop_system`, written for a stack)."""

    def __init__(self, model: PlantModel, uncertainty: UncertaintySet) -> None:
        self.members: list[tuple[Perturbation, DiscretePlant]] = []
        for p in uncertainty.perturbations(model):
            if not p.nominal:
                self.members.append((p, zoh(perturb(model, p))))
        groups: dict[tuple[int, int], list[int]] = {}
        for i, (_, pl) in enumerate(self.members):
            groups.setdefault((pl.Ad.shape[0], pl.delay), []).append(i)
        self.groups = [(n, nd, idx, np.stack([self.members[i][1].Ad for i in idx]),
                        np.stack([self.members[i][1].Bd[:, 0] for i in idx]),
                        np.stack([self.members[i][1].C[0] for i in idx]))
                       for (n, nd), idx in groups.items()]

    def radii(self, ctrl: an.DiscreteController) -> np.ndarray:
        """max |closed-loop pole| on every member (in the order of ``members``)."""
        Ac, Bc, Cc, Dc = an._observer_form(ctrl)
        m = Ac.shape[0]
        out = np.empty(len(self.members))
        for n, nd, idx, Ad, Bd, C in self.groups:
            k, N = len(idx), n + nd + m
            A = np.zeros((k, N, N))
            ix, ic = slice(0, n), slice(n + nd, N)
            A[:, ix, ix] = Ad
            ux = np.zeros((k, N))                        # u_c = ux . state
            ux[:, ix] = Dc[1] * C
            ux[:, ic] = Cc[0]
            if nd:
                A[:, ix, n + nd - 1] = Bd
                A[:, n, :] = ux
                for i in range(1, nd):
                    A[:, n + i, n + i - 1] = 1.0
            else:
                A[:, ix, :] += Bd[:, :, None] * ux[:, None, :]
            A[:, ic, ix] += Bc[None, :, 1, None] * C[:, None, :]
            A[:, ic, ic] += Ac[None]
            out[idx] = np.max(np.abs(np.linalg.eigvals(A)), axis=1)
        return out


@lru_cache(maxsize=16)
def _member_set(model: PlantModel, uncertainty: UncertaintySet) -> _MemberSet:
    return _MemberSet(model, uncertainty)


def evaluate(model: PlantModel, ctrl: an.DiscreteController, value: float,
             warnings: Sequence[str], constraints: MarginConstraints,
             uncertainty: UncertaintySet, corners: bool = False,
             plant: DiscretePlant | None = None) -> Candidate:
    """Judge one controller on ``model`` (cheap tests first, see the module docstring).

    ``corners``: also require the margin constraints on the corners of the uncertainty
    set (the bootstrap rule) instead of stability alone.
    """
    if warnings:
        return Candidate(value, None, tuple(warnings), tuple(warnings), None, score=-1.0)
    plant = zoh(model) if plant is None else plant
    poles = an.loop_system(plant, ctrl).poles
    rmax = float(np.max(np.abs(poles))) if poles.size else 0.0
    if rmax >= 1.0:
        return Candidate(value, None, (), (f"closed loop unstable on the model (max |pole| "
                                           f"{rmax:.4g})",), None, score=-1.0 + 1.0 / rmax)
    ms = _member_set(model, uncertainty)
    members = ms.members
    radii = ms.radii(ctrl) if members else np.zeros(0)
    n_unstable = int(np.sum(~(radii < 1.0)))
    if radii.size and float(np.max(radii)) > rmax:
        j = int(np.argmax(radii))
        wc = f"{members[j][0].label()}: max |pole| {radii[j]:.4f}"
    else:
        wc = f"nominal: max |pole| {rmax:.4f}"
    if n_unstable:
        return Candidate(value, None, (), (f"unstable on {n_unstable} of {len(members)} "
                                           f"uncertainty members (worst {wc})",), False, wc,
                         score=-1.0 / (1 + n_unstable))
    rob = loop_robustness(plant, ctrl)
    viol = list(constraints.violations(rob))
    score = constraints.slack(rob)
    if not viol and corners:
        for p, pl in members:
            if not _corner(p, uncertainty):
                continue
            rc = loop_robustness(pl, ctrl)
            v = constraints.violations(rc)
            s = constraints.slack(rc)
            if s < score:
                score, wc = s, f"{p.label()}: slack {s:.3f}"
            if v:
                viol.append(f"on {p.label()}: " + "; ".join(v))
                break
    return Candidate(value, rob, (), tuple(viol), True, wc, score=score)


def _corner(p: Perturbation, u: UncertaintySet) -> bool:
    """The members where the margins are worst: the lightly damped, late corner at each
    gain and frequency extreme."""
    return p.damping == u.damping and p.extra_delay == u.extra_delay \
        and p.gain != 1.0 and p.frequency != 1.0


# ----------------------------------------------------------------------------- search
@dataclass(frozen=True)
class ConstrainedChoice:
    """The outcome of a constrained search.

    Attributes
    ----------
    value : float
        The chosen tau [s] or pole [rad/s].
    candidate : Candidate
        Its evaluation (margins on the model, worst uncertainty member).
    design : Any
        The design object (:class:`~tuner.design.lpp.LensDesign` or
        :class:`~tuner.design.lpp.DigitalPid`).
    constraints : MarginConstraints
    uncertainty : UncertaintySet
    searched : (float, float)
        The range of the search.
    evaluations : int
        Candidates evaluated.
    seconds : float
        Wall time of the search [s] (informational).
    bootstrap : bool
        Chosen by the bootstrap rule (margins on the worst corners as well).
    """

    value: float
    candidate: Candidate
    design: Any = field(repr=False)
    constraints: MarginConstraints
    uncertainty: UncertaintySet
    searched: tuple[float, float]
    evaluations: int
    seconds: float
    bootstrap: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "constraints": self.constraints.as_dict(),
                "uncertainty": {"gain": self.uncertainty.gain,
                                "frequency": self.uncertainty.frequency,
                                "damping": self.uncertainty.damping,
                                "extra_delay": self.uncertainty.extra_delay},
                "worst_case": self.candidate.worst_case, "searched": list(self.searched),
                "evaluations": self.evaluations, "bootstrap": self.bootstrap}


def _search(judge: Callable[[float], Candidate], grid: np.ndarray, what: str,
            unit: Callable[[float], str], constraints: MarginConstraints,
            rtol: float = 2e-3) -> tuple[Candidate, int]:
    """First feasible grid point (grid ordered fastest first), then bisection towards
    the previous, rejected one."""
    best: Candidate | None = None
    n = 0
    prev = None
    for v in grid:
        c = judge(float(v))
        n += 1
        if c.feasible:
            if prev is not None:
                a, b = prev, float(v)            # a rejected, b accepted
                while abs(b - a) > rtol * abs(b):
                    m = math.copysign(math.sqrt(a * b), b)
                    cm = judge(m)
                    n += 1
                    if cm.feasible:
                        b, c = m, cm
                    else:
                        a = m
            return c, n
        if best is None or c.score > best.score:
            best = c
        prev = float(v)
    lo, hi = min(grid), max(grid)
    msg = f"no {what} in [{unit(lo)}, {unit(hi)}] meets {constraints.describe()} " \
          "with stability over the uncertainty set"
    if best is not None:
        msg += f"; best reachable: {what} = {unit(best.value)}"
        if best.robustness is not None:
            r = best.robustness
            msg += (f" with GM {r.gain_margin_db:.2f} dB, PM {r.phase_margin_deg:.1f} deg, "
                    f"Ms {r.ms:.3f}, delay margin {r.delay_margin_samples:.2f} samples")
        msg += f" ({'; '.join(best.violations)})"
    raise ConstraintsNotMet(msg, best)


def _lens_grid(st: Any, per_decade: int) -> tuple[np.ndarray, tuple[float, float]]:
    lo, hi = st.tau_range()
    n = max(2, int(math.ceil(per_decade * math.log10(hi / lo))) + 1)
    return np.geomspace(lo, hi, n), (lo, hi)


def _choose_lens(model: PlantModel, constraints: MarginConstraints,
                 uncertainty: UncertaintySet, gamma: Sequence[float], corners: bool,
                 per_decade: int) -> ConstrainedChoice:
    from tuner.design.lpp import lens_structure

    t0 = time.perf_counter()
    st = lens_structure(model, gamma)
    grid, rng = _lens_grid(st, per_decade)
    plant = st.plant

    def judge(tau: float) -> Candidate:
        try:
            d = st.design(tau)
        except DesignError as err:
            return Candidate(tau, None, (), (str(err),), None, score=-2.0)
        ctrl = an.lens_controller(d.Kpz, d.az, d.bz, d.cz)
        return evaluate(model, ctrl, tau, st.warnings(d), constraints, uncertainty,
                        corners, plant)

    c, n = _search(judge, grid, "tau", lambda v: f"{v * 1e3:.4g} ms", constraints)
    return ConstrainedChoice(value=c.value, candidate=c, design=st.design(c.value),
                             constraints=constraints, uncertainty=uncertainty,
                             searched=rng, evaluations=n,
                             seconds=time.perf_counter() - t0, bootstrap=corners)


def choose_lens_tau(model: PlantModel, constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                    uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY,
                    gamma: Sequence[float] = DEFAULT_GAMMA, per_decade: int = 12
                    ) -> ConstrainedChoice:
    """The smallest tau of the LPP lens design that meets ``constraints`` on ``model``
    and stays stable over ``uncertainty`` (module docstring).

    Raises
    ------
    ConstraintsNotMet
        Nothing on the searched range passes; the message names the best candidate.
    """
    return _choose_lens(model, constraints, uncertainty, check_gamma(gamma), False,
                        per_decade)


def bootstrap_lens_tau(model: PlantModel, constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                       uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY,
                       gamma: Sequence[float] = DEFAULT_GAMMA, per_decade: int = 12
                       ) -> ConstrainedChoice:
    """The bootstrap tau: as :func:`choose_lens_tau`, and the margin constraints also
    hold on the worst corners of ``uncertainty`` (a set that stays sound when the
    declared ``model`` is off by the uncertainty)."""
    return _choose_lens(model, constraints, uncertainty, check_gamma(gamma), True,
                        per_decade)


# ----------------------------------------------------------------------------- PID
def pid_warnings(Kp: float, Ki: float, Kd: float) -> tuple[str, ...]:
    """Warnings for a 2DOF PID set: a gain <= 0 (Kp) or < 0 (Ki, Kd)."""
    out = []
    if not Kp > 0.0:
        out.append(f"Kp = {Kp:.4g} <= 0: the loop gain has the wrong sign")
    if Ki < 0.0:
        out.append(f"Ki = {Ki:.4g} < 0: the integral action pushes away from the reference")
    if Kd < 0.0:
        out.append(f"Kd = {Kd:.4g} < 0: the derivative action removes damping")
    return tuple(out)


def lowfreq_onemass(model: PlantModel) -> PlantModel:
    """The low-frequency asymptote Gp/(s (T0 s + 1)) of an integrating plant, at the
    model's Ts and delay (the design model of the sec. 4.2 PID).

    From s G(s) = N(s)/D1(s): Gp = N(0)/D1(0), and 1/(s G) = (T0 s + 1)/Gp to first
    order gives T0 = Gp d/ds[D1/N](0).

    Raises
    ------
    DesignError
        No single integrator, or an asymptote that is not of that form.
    """
    num, den = model.tf(0)
    num = np.trim_zeros(np.asarray(num, float), "f")
    den = np.trim_zeros(np.asarray(den, float), "f")
    scale = float(np.max(np.abs(den)))
    if den.size < 2 or abs(den[-1]) > 1e-9 * scale or abs(den[-2]) <= 1e-12 * scale:
        raise DesignError(f"plant {model.name!r} must have exactly one integrator for the "
                          f"2DOF PID design (denominator {den.tolist()})")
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
    return PlantModel(name=f"{model.name}-lowfreq", Ts=model.Ts,
                      delay_samples=model.delay_samples, num=(Gp,), den=(T0, 1.0, 0.0),
                      input_unit=model.input_unit, output_units=model.output_units[:1],
                      output_names=model.output_names[:1],
                      params={"Gp": Gp, "T0": T0})


def _choose_pid(model: PlantModel, design_model: PlantModel | None,
                constraints: MarginConstraints, uncertainty: UncertaintySet, corners: bool,
                per_decade: int) -> ConstrainedChoice:
    from tuner.design.lpp import design_digital_pid

    t0 = time.perf_counter()
    one = design_model if design_model is not None else lowfreq_onemass(model)
    T = model.Ts
    hi = 2.0 / T                          # the triple pole at z = exp(-2)
    lo = hi * 1e-4
    n = max(2, int(math.ceil(per_decade * 4)) + 1)
    grid = -np.geomspace(hi, lo, n)       # fastest first
    plant = zoh(model)

    def judge(pole: float) -> Candidate:
        try:
            d = design_digital_pid(one, pole, T, model.delay_samples)
        except DesignError as err:
            return Candidate(pole, None, (), (str(err),), None, score=-2.0)
        ctrl = an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, T)
        return evaluate(model, ctrl, pole, pid_warnings(d.Kp, d.Ki, d.Kd), constraints,
                        uncertainty, corners, plant)

    c, k = _search(judge, grid, "PID pole", lambda v: f"{v:.4g} rad/s", constraints)
    return ConstrainedChoice(value=c.value, candidate=c,
                             design=design_digital_pid(one, c.value, T,
                                                       model.delay_samples),
                             constraints=constraints, uncertainty=uncertainty,
                             searched=(-hi, -lo), evaluations=k,
                             seconds=time.perf_counter() - t0, bootstrap=corners)


def choose_pid_pole(model: PlantModel, constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                    uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY,
                    design_model: PlantModel | None = None, per_decade: int = 12
                    ) -> ConstrainedChoice:
    """The fastest triple pole of the sec. 4.2 digital PID (gains by LPP on
    ``design_model``, default :func:`lowfreq_onemass` of ``model``) whose loop on
    ``model`` meets ``constraints`` and stays stable over ``uncertainty``.

    Raises
    ------
    ConstraintsNotMet
        Nothing on the searched range passes; the message names the best candidate.
    DesignError
        ``model`` has no one-mass low-frequency asymptote.
    """
    return _choose_pid(model, design_model, constraints, uncertainty, False, per_decade)


def bootstrap_pid_pole(model: PlantModel, constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                       uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY,
                       design_model: PlantModel | None = None, per_decade: int = 12
                       ) -> ConstrainedChoice:
    """The bootstrap PID pole: as :func:`choose_pid_pole`, with the margin constraints
    also on the worst corners of ``uncertainty``."""
    return _choose_pid(model, design_model, constraints, uncertainty, True, per_decade)
