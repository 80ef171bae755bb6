"""Margin-constrained integral-gain optimisation of the lens controller (the fallback
family of the automatic design).

The LPP design of the lens structure ``Kpz (z^2 + bz z + cz) / ((z - 1)(z + az))`` is a
one-parameter family: the CDM target poles scale with ``tau``, and the four controller
parameters follow. On plants with more modes than the structure can place (a suspended
two-mass axis) or with a long computation delay, no ``tau`` of that family meets the
margin constraints, although the structure itself can: a slower loop whose zeros sit
on the plant's own lightly damped poles, or a PI-like loop that stays below the
resonance, meets them with room to spare.

This module searches the structure directly, as the MIGO rule of Astrom and Hagglund
does for a PID ("maximise the integral gain subject to a bound on the peak
sensitivity"), here subject to every constraint of
:class:`~tuner.design.constrained.MarginConstraints` and to stability over the model's
uncertainty set:

1. *shapes*: the zero pair (on each lightly damped plant pole pair -- a notch --, a
   double or single real zero over a log range of frequencies, or both zeros at the
   origin) and the controller pole ``-az`` (a low-pass at a few radii);
2. for each shape, the largest gain ``Kpz`` whose loop meets the constraints on a
   frequency grid and is stable on the model and every uncertainty member (a sweep by
   factors of 2, then bisection);
3. the shape with the largest integral gain ``Kpz (1 + bz + cz) / (1 + az)`` (the
   controller's gain on the integrated error, per sample) wins;
4. the winner is judged exactly (:func:`tuner.design.constrained.evaluate`, Brent-refined
   crossovers) and its gain lowered by 3 % steps until that holds.

Pure: numpy only. Rationale and when it is used: ``docs/robust-design.md``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from protocol.plant import PlantModel
from tuner.design import analysis as an
from tuner.design.constrained import DEFAULT_CONSTRAINTS, Candidate, ConstraintsNotMet, \
    MarginConstraints, _member_set, evaluate
from tuner.design.discrete import DiscretePlant, zoh
from tuner.design.lpp import lens_warnings
from tuner.design.robustness import plant_frequency_response
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY, UncertaintySet

__all__ = ["FixedStructureDesign", "optimise_lens", "scale_gain", "integral_gain"]

#: controller poles -az tried (a low-pass at these z-plane radii)
POLE_RADII = (0.0, 0.5, 0.8, 0.9)
#: real zero frequencies tried, per decade of the range
ZERO_PER_DECADE = 3
N_GRID = 700


@dataclass(frozen=True)
class FixedStructureDesign:
    """The optimised lens controller.

    Attributes
    ----------
    Kpz, az, bz, cz : float
        The lens structure's parameters (as the LPP design names them).
    integral_gain : float
        Kpz (1 + bz + cz) / (1 + az): the controller's gain on the summed error.
    shape : str
        Which zero pair and controller pole won ("notch 137.2 Hz zeta 0.040, pole 0.8").
    candidate : Candidate
        The exact judgement (margins on the model, worst uncertainty member).
    shapes, evaluations : int
        Shapes tried and loops evaluated.
    seconds : float
        Wall time of the search (informational).
    """

    Kpz: float
    az: float
    bz: float
    cz: float
    integral_gain: float
    shape: str
    candidate: Candidate
    shapes: int
    evaluations: int
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        return {"family": "fixed-structure", "shape": self.shape,
                "integral_gain": self.integral_gain, "shapes": self.shapes,
                "evaluations": self.evaluations, "worst_case": self.candidate.worst_case}


def integral_gain(Kpz: float, az: float, bz: float, cz: float) -> float:
    """Kpz (1 + bz + cz) / (1 + az): the residue of the controller's integrator."""
    return Kpz * (1.0 + bz + cz) / (1.0 + az)


def _grid_meets(L: np.ndarray, f: np.ndarray, Ts: float, c: MarginConstraints) -> bool:
    """The constraints on the grid (linear interpolation between grid points): a fast,
    slightly optimistic screen; the winner is judged exactly afterwards."""
    if not np.all(np.isfinite(L)):
        return False
    if float(np.min(np.abs(1.0 + L))) < 1.0 / c.max_ms:
        return False
    gm = 10.0 ** (-c.min_gm_db / 20.0)
    im = np.signbit(L.imag)
    for i in np.nonzero(im[:-1] != im[1:])[0]:
        a, b = L[i], L[i + 1]
        w = a.imag / (a.imag - b.imag)
        x = a + w * (b - a)
        if x.real < 0 and gm < abs(x) < 1.0 / gm:
            return False
    mag = np.abs(L)
    lm = np.signbit(np.log(np.maximum(mag, 1e-300)))
    for i in np.nonzero(lm[:-1] != lm[1:])[0]:
        la, lb = math.log(mag[i]), math.log(mag[i + 1])
        w = la / (la - lb)
        fc = f[i] + w * (f[i + 1] - f[i])
        ph = np.angle(L[i] + w * (L[i + 1] - L[i]))
        pm = math.degrees(ph) + 180.0
        pm = (pm + 180.0) % 360.0 - 180.0
        if abs(pm) < c.min_pm_deg:
            return False
        dm = math.radians(pm) / (2 * math.pi * fc * Ts) if pm > 0 else 0.0
        if dm < c.min_delay_margin:
            return False
    return True


def _shapes(plant: DiscretePlant) -> list[tuple[float, float, str]]:
    """(bz, cz, label) of the zero pairs tried."""
    T = plant.Ts
    p = np.roots(plant.den) if plant.den.size > 1 else np.zeros(0)
    out: list[tuple[float, float, str]] = [(0.0, 0.0, "zeros at 0")]
    modes = []
    for q in p:
        if q.imag > 1e-9 and abs(q) < 1.0:
            s = complex(np.log(q)) / T
            wn, zeta = abs(s), -s.real / abs(s)
            modes.append(wn)
            out.append((float(-2.0 * q.real), float(abs(q) ** 2),
                        f"notch {wn / (2 * math.pi):.4g} Hz zeta {zeta:.3f}"))
    w_hi = 0.5 * math.pi / T
    w_lo = max(2 * math.pi * 0.5, 0.1 * (min(modes) if modes else w_hi / 100.0))
    n = max(2, int(math.ceil(ZERO_PER_DECADE * math.log10(w_hi / w_lo))) + 1)
    for w in np.geomspace(w_lo, w_hi, n):
        r = math.exp(-w * T)
        out.append((-2.0 * r, r * r, f"double zero {w / (2 * math.pi):.4g} Hz"))
        out.append((-r, 0.0, f"zero {w / (2 * math.pi):.4g} Hz"))
    return out


def optimise_lens(model: PlantModel, constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
                  uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY, corners: bool = False
                  ) -> FixedStructureDesign:
    """The lens controller with the largest integral gain that meets ``constraints`` on
    ``model`` and stays stable over ``uncertainty`` (module docstring).

    ``corners``: the exact judgement also asks the constraints on the worst corners of
    ``uncertainty`` (the bootstrap rule).

    Raises
    ------
    ConstraintsNotMet
        No shape meets the constraints at any gain (a plant the structure cannot hold).
    """
    t0 = time.perf_counter()
    plant = zoh(model)
    T = plant.Ts
    f_nyq = 0.5 / T
    f = np.unique(np.concatenate((np.geomspace(f_nyq * 1e-5, f_nyq, N_GRID),
                                  _resonances(plant))))
    z = np.exp(2j * np.pi * f * T)
    P = plant_frequency_response(plant, z) * z ** (-plant.delay)
    members = _member_set(model, uncertainty)
    n_eval = 0

    def stable(kp: float, az: float, bz: float, cz: float, robust: bool) -> bool:
        nonlocal n_eval
        n_eval += 1
        ctrl = an.lens_controller(kp, az, bz, cz)
        poles = an.loop_system(plant, ctrl).poles
        if poles.size and float(np.max(np.abs(poles))) >= 1.0:
            return False
        if robust and members.members:
            return bool(np.all(members.radii(ctrl) < 1.0))
        return True

    best: tuple[float, float, float, float, float, str] | None = None
    shapes = _shapes(plant)
    tried = 0
    for bz, cz, label in shapes:
        num0 = np.polyval([1.0, bz, cz], z)
        for r in POLE_RADII:
            az = -r if r else 0.0
            tried += 1
            L0 = num0 / ((z - 1.0) * (z + az)) * P
            ki0 = integral_gain(1.0, az, bz, cz)
            if not ki0 > 0.0 or not np.all(np.isfinite(L0)):
                continue
            hi_band = np.abs(L0[f > f_nyq * 1e-3])
            if hi_band.size == 0 or not np.max(hi_band) > 0:
                continue
            k = 0.01 / float(np.max(hi_band))

            def ok(kk: float, robust: bool = False) -> bool:
                return _grid_meets(kk * L0, f, T, constraints) and \
                    stable(kk, az, bz, cz, robust)

            if not ok(k, True):
                continue
            lo = k
            hi = math.inf
            for _ in range(60):
                if ok(lo * 2.0):
                    lo *= 2.0
                else:
                    hi = lo * 2.0
                    break
            if math.isfinite(hi):
                for _ in range(12):
                    m = math.sqrt(lo * hi)
                    if ok(m):
                        lo = m
                    else:
                        hi = m
            # robust stability, by bisection below the nominal bound when it fails
            if not stable(lo, az, bz, cz, True):
                a, b = k, lo
                for _ in range(12):
                    m = math.sqrt(a * b)
                    if ok(m, True):
                        a = m
                    else:
                        b = m
                lo = a
            ki = integral_gain(lo, az, bz, cz)
            if best is None or ki > best[0]:
                best = (ki, lo, az, bz, cz, f"{label}, controller pole {r:g}")
    if best is None:
        raise ConstraintsNotMet(
            f"no gain of the lens structure Kpz (z^2+bz z+cz)/((z-1)(z+az)) meets "
            f"{constraints.describe()} with stability over the uncertainty set "
            f"({tried} shapes tried)", None)
    _, kp, az, bz, cz, label = best
    cand = None
    for _ in range(40):
        ctrl = an.lens_controller(kp, az, bz, cz)
        cand = evaluate(model, ctrl, kp, lens_warnings(kp, az), constraints, uncertainty,
                        corners, plant)
        n_eval += 1
        if cand.feasible:
            break
        kp *= 0.97
    assert cand is not None
    if not cand.feasible:
        raise ConstraintsNotMet(
            f"the best lens-structure shape ({label}) misses {constraints.describe()} "
            f"when judged exactly: {'; '.join(cand.violations)}", cand)
    return FixedStructureDesign(Kpz=kp, az=az, bz=bz, cz=cz,
                                integral_gain=integral_gain(kp, az, bz, cz), shape=label,
                                candidate=cand, shapes=tried, evaluations=n_eval,
                                seconds=time.perf_counter() - t0)


def _resonances(plant: DiscretePlant) -> np.ndarray:
    """The plant's mode frequencies with close neighbours (a narrow peak is never
    skipped by the grid)."""
    p = np.roots(plant.den) if plant.den.size > 1 else np.zeros(0)
    p = p[(np.abs(p.imag) > 1e-12) & (np.abs(p) > 1e-6)]
    fr = np.abs(np.angle(p)) / (2 * np.pi * plant.Ts)
    out: np.ndarray = (fr[:, None] * np.array([0.99, 0.997, 1.0, 1.003, 1.01])).ravel()
    return out[(out > 0) & (out < 0.5 / plant.Ts)]


def scale_gain(model: PlantModel, params: Mapping[str, float], shape: str, factor: float,
               constraints: MarginConstraints = DEFAULT_CONSTRAINTS,
               uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY) -> FixedStructureDesign:
    """The lens set ``params`` (Kpz, az, bz, cz) with its gain times ``factor`` (a
    slower loop of the same shape), judged exactly: its candidate says whether it still
    meets the constraints."""
    kp = float(params["Kpz"]) * factor
    az, bz, cz = (float(params[k]) for k in ("az", "bz", "cz"))
    cand = evaluate(model, an.lens_controller(kp, az, bz, cz), kp, lens_warnings(kp, az),
                    constraints, uncertainty)
    return FixedStructureDesign(Kpz=kp, az=az, bz=bz, cz=cz,
                                integral_gain=integral_gain(kp, az, bz, cz), shape=shape,
                                candidate=cand, shapes=1, evaluations=1, seconds=0.0)
