"""Robustness figures of a designed loop: the margins a servo engineer signs off.

The loop is the sampled loop of :mod:`tuner.design.analysis` (plant, delay line,
controller). Broken at the plant input, its open loop is::

    L(z) = C_y(z) P(z) z^-delay        C_y = num_y / den (the feedback part of the 2DOF law)

evaluated block by block on the unit circle (``P`` from the ZOH state space by a solve
per frequency, the delay as z^-delay, the controller from its own short polynomials),
never as one combined polynomial. From it:

* gain margin: at every phase crossover (L real and negative) -20 log10 |L|; the one
  closest to 0 dB is reported (signed: negative when *lowering* the gain destabilises);
* phase margin: at every gain crossover (|L| = 1) the angle from -180 deg, in
  [-180, 180); the one smallest in magnitude is reported;
* modulus margin 1/Ms, Ms = max |S|, S = 1/(1 + L): the shortest distance from L to -1;
* delay margin: the smallest extra loop delay that puts L on -1, min over the gain
  crossovers of (phase lag still available) / (2 pi f_c), in samples;
* closed-loop bandwidth: the lowest frequency where |T| = |L/(1+L)| falls 3 dB below
  its low-frequency value;
* noise gain: RMS of the controller output per RMS of white noise added to the measured
  feedback, the H2 norm of the noise -> u_c channel of the closed-loop state space
  (:func:`tuner.design.analysis.loop_system`, a discrete Lyapunov equation).

Every crossing found on a log grid (with the plant's, controller's and closed loop's own
resonance frequencies inserted) is refined by Brent's method; the peak of |S| by a
bounded scalar search. Why these figures and what they protect against is in
``docs/robust-design.md``.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable, Mapping

import numpy as np
from scipy import optimize

from tuner.design import analysis as an
from tuner.design.discrete import DiscretePlant

__all__ = ["Robustness", "format_margins", "loop_robustness", "open_loop_frequency_response",
           "plant_frequency_response",
           "continuous_pid_robustness", "N_GRID"]

#: points of the log frequency grid (plus the inserted resonance frequencies)
N_GRID = 2500
_DECADES = 6.0


@dataclass(frozen=True)
class Robustness:
    """Robustness figures of one loop (see the module docstring for the definitions).

    Attributes
    ----------
    stable : bool
        Every closed-loop pole strictly inside the unit circle (left half plane for a
        continuous loop).
    max_pole_radius : float
        max |closed-loop pole| (max real part for a continuous loop [rad/s]).
    gain_margin_db : float
        Most critical gain margin [dB] (inf: no phase crossover).
    phase_margin_deg : float
        Most critical phase margin [deg] (inf: no gain crossover).
    ms : float
        Peak sensitivity max |1/(1+L)| [-].
    modulus_margin : float
        1/Ms = min |1 + L| [-].
    delay_margin_samples : float
        Extra delay the loop tolerates [samples of Ts] (inf: no gain crossover).
    bandwidth_hz : float
        -3 dB frequency of T = L/(1+L) [Hz] (inf: not below -3 dB up to Nyquist).
    noise_gain : float
        RMS controller output per RMS white feedback noise [input unit per output
        unit] (inf when unstable or unbounded, e.g. an ideal derivative).
    gain_crossover_hz, phase_crossover_hz, ms_hz : float
        Where the reported phase margin, gain margin and Ms occur [Hz] (nan: none).
    Ts : float
        Sample period the delay margin is counted in [s].
    """

    stable: bool
    max_pole_radius: float
    gain_margin_db: float
    phase_margin_deg: float
    ms: float
    modulus_margin: float
    delay_margin_samples: float
    bandwidth_hz: float
    noise_gain: float
    gain_crossover_hz: float
    phase_crossover_hz: float
    ms_hz: float
    Ts: float

    @property
    def delay_margin_s(self) -> float:
        return self.delay_margin_samples * self.Ts

    def as_dict(self) -> dict[str, Any]:
        """JSON view (the ``margins`` object of ``tuner design ... --json``)."""
        return {"stable": self.stable, "max_pole_radius": self.max_pole_radius,
                "gain_margin_db": self.gain_margin_db,
                "phase_margin_deg": self.phase_margin_deg,
                "gain_crossover_hz": self.gain_crossover_hz,
                "phase_crossover_hz": self.phase_crossover_hz,
                "ms": self.ms, "modulus_margin": self.modulus_margin, "ms_hz": self.ms_hz,
                "delay_margin_samples": self.delay_margin_samples,
                "delay_margin_s": self.delay_margin_s, "bandwidth_hz": self.bandwidth_hz,
                "noise_gain": self.noise_gain}

    def summary(self, input_unit: str = "", output_unit: str = "") -> str:
        """One line for humans."""
        return format_margins(self.as_dict(), input_unit, output_unit)


def format_margins(m: Mapping[str, Any], input_unit: str = "", output_unit: str = "") -> str:
    """One line for humans from a ``margins`` object (:meth:`Robustness.as_dict`)."""
    unit = f" {input_unit}/{output_unit}" if input_unit or output_unit else ""
    bw, ng = float(m["bandwidth_hz"]), float(m["noise_gain"])
    bw_s = "beyond Nyquist" if math.isinf(bw) else f"{bw:.4g} Hz"
    ng_s = "unbounded" if math.isinf(ng) else f"{ng:.4g}{unit}"
    head = "" if m["stable"] else "UNSTABLE closed loop; "
    return (f"{head}gain {_fmt(m['gain_margin_db'], '.2f')} dB, phase "
            f"{_fmt(m['phase_margin_deg'], '.1f')} deg, Ms {float(m['ms']):.3f} (modulus "
            f"{float(m['modulus_margin']):.3f}), delay "
            f"{_fmt(m['delay_margin_samples'], '.2f')} samples, bandwidth {bw_s}, noise gain "
            f"{ng_s} RMS per RMS")


def _fmt(x: Any, spec: str) -> str:
    x = float(x) if not isinstance(x, str) else float(x.replace("inf", "Infinity"))
    return "inf" if math.isinf(x) else f"{x:{spec}}"


# ----------------------------------------------------------------------------- blocks
def _horner(c: list[float], z: complex) -> complex:
    v = 0j
    for a in c:
        v = v * z + a
    return v


class _StateSpaceResponse:
    """c (zI - A)^-1 b at points z: by the modal residues when A is diagonalisable with a
    well-conditioned eigenbasis, else by one linear solve per point (a Jordan block, e.g.
    a ZOH double integrator)."""

    def __init__(self, A: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
        self.A, self.b, self.c = A, b.reshape(-1), c.reshape(-1)
        self.n = A.shape[0]
        self.modal = False
        if self.n:
            lam, V = np.linalg.eig(A)
            if np.linalg.cond(V) < 1e6:
                self.lam = lam
                self.res = (self.c @ V) * np.linalg.solve(V, self.b.astype(complex))
                self.modal = True
                self._lam_l = [complex(x) for x in lam]
                self._res_l = [complex(x) for x in self.res]

    def at(self, z: complex) -> complex:
        """The same at one point (the refinement's hot path)."""
        if self.n == 0:
            return 0j
        if self.modal:
            return sum(r / (z - lam) for r, lam in zip(self._res_l, self._lam_l))
        x = np.linalg.solve(z * np.eye(self.n) - self.A, self.b.astype(complex))
        return complex(self.c @ x)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        if self.n == 0:
            return np.zeros(z.shape, dtype=complex)
        H: np.ndarray
        if self.modal:
            H = (self.res[None, :] / (z[:, None] - self.lam[None, :])).sum(axis=1)
            return H
        M = z[:, None, None] * np.eye(self.n)[None] - self.A[None]
        x = np.linalg.solve(M, np.broadcast_to(self.b[:, None], (z.size, self.n, 1)))
        H = x[..., 0] @ self.c
        return H


class _OpenLoop:
    """L(e^{j 2 pi f T}) = C_y P z^-delay, block by block (module docstring)."""

    def __init__(self, plant: DiscretePlant, ctrl: an.DiscreteController) -> None:
        self.P = _StateSpaceResponse(plant.Ad, plant.Bd, plant.C[0])
        self.num, self.den = ctrl.num_y, ctrl.den
        self.Ts, self.delay = plant.Ts, plant.delay
        self.num_l, self.den_l = [float(x) for x in self.num], [float(x) for x in self.den]


    def at(self, f: float) -> complex:
        z = cmath.exp(2j * math.pi * f * self.Ts)
        return _horner(self.num_l, z) / _horner(self.den_l, z) * self.P.at(z) \
            * z ** (-self.delay)

    def __call__(self, f: np.ndarray) -> np.ndarray:
        f = np.atleast_1d(np.asarray(f, dtype=float))
        z = np.exp(2j * np.pi * f * self.Ts)
        with np.errstate(divide="ignore", invalid="ignore"):
            Cy = np.polyval(self.num, z) / np.polyval(self.den, z)
            L: np.ndarray = Cy * self.P(z) * z ** (-self.delay)
            return L


def plant_frequency_response(plant: DiscretePlant, z: np.ndarray) -> np.ndarray:
    """P(z) of the feedback output at the points ``z`` (no delay), from the ZOH state
    space (modal residues or a solve per point, as the margins use; a ZOH plant is
    strictly proper)."""
    H: np.ndarray = _StateSpaceResponse(plant.Ad, plant.Bd, plant.C[0])(
        np.asarray(z, dtype=complex))
    return H


def open_loop_frequency_response(plant: DiscretePlant, ctrl: an.DiscreteController,
                                 f: np.ndarray) -> np.ndarray:
    """L(e^{j 2 pi f T}) = C_y P z^-delay, block by block (module docstring)."""
    return _OpenLoop(plant, ctrl)(f)


def _angles_hz(poles: np.ndarray, Ts: float) -> np.ndarray:
    p = np.asarray(poles, dtype=complex)
    p = p[(np.abs(p) > 1e-6) & (np.abs(p.imag) > 1e-12)]
    f_hz: np.ndarray = np.abs(np.angle(p)) / (2 * np.pi * Ts)
    return f_hz


@lru_cache(maxsize=8)
def _unit_grid(n: int) -> np.ndarray:
    g = np.geomspace(10 ** -_DECADES, 1.0, n)
    g.setflags(write=False)
    return g


def _grid(f_hi: float, extra: np.ndarray, n: int = N_GRID) -> np.ndarray:
    f = _unit_grid(n) * f_hi
    extra = np.asarray(extra, dtype=float)
    extra = extra[(extra > f[0]) & (extra < f_hi)]
    if extra.size == 0:
        return f
    # each resonance with its close neighbours, so a narrow peak is never skipped
    near = (extra[:, None] * np.array([1 - 2e-3, 1 - 5e-4, 1.0, 1 + 5e-4, 1 + 2e-3])).ravel()
    near = near[(near > f[0]) & (near < f_hi)]
    return np.sort(np.concatenate((f, near)))


# ----------------------------------------------------------------------------- core
def _analyse(Lf: Callable[[np.ndarray], np.ndarray], L1: Callable[[float], complex],
             f: np.ndarray, f_nyq: float | None, Ts: float) -> dict[str, float]:
    """Crossovers, margins, Ms and bandwidth of the open loop ``Lf`` on the grid ``f``.

    ``f_nyq``: the Nyquist frequency of a discrete loop (L real there; a phase crossover
    exactly at Nyquist is taken from L(-1)); None for a continuous loop.
    """
    L = Lf(f)
    ok = np.isfinite(L)
    f, L = f[ok], L[ok]
    mag = np.abs(L)
    lm = np.log(np.maximum(mag, 1e-300))
    # gain crossovers -> phase and delay margins
    pms: list[tuple[float, float]] = []          # (PM deg, f)
    dm = math.inf
    for i in np.nonzero(np.signbit(lm[:-1]) != np.signbit(lm[1:]))[0]:
        fc = _root(lambda x: math.log(max(abs(L1(x)), 1e-300)), f[i], f[i + 1])
        Lc = L1(fc)
        deg = math.degrees(math.atan2(Lc.imag, Lc.real))
        pms.append(((deg % 360.0) - 180.0, fc))
        lag = math.radians((deg + 180.0) % 360.0)      # phase lag left before -1
        dm = min(dm, lag / (2 * math.pi * fc) / Ts)
    # phase crossovers (L real, negative) -> gain margins
    gms: list[tuple[float, float]] = []
    im = L.imag
    for i in np.nonzero(np.signbit(im[:-1]) != np.signbit(im[1:]))[0]:
        if f_nyq is not None and f[i + 1] >= f_nyq * (1 - 1e-12):
            continue                                     # the Nyquist point, below
        fp = _root(lambda x: L1(x).imag, f[i], f[i + 1])
        Lp = L1(fp)
        if Lp.real < 0:
            gms.append((-20.0 * math.log10(max(abs(Lp), 1e-300)), fp))
    if f_nyq is not None:
        Ln = L1(f_nyq)
        if np.isfinite(Ln) and Ln.real < 0:
            gms.append((-20.0 * math.log10(max(abs(Ln), 1e-300)), f_nyq))
    pm, fpm = min(pms, key=lambda v: abs(v[0])) if pms else (math.inf, math.nan)
    gm, fgm = min(gms, key=lambda v: abs(v[0])) if gms else (math.inf, math.nan)
    # peak sensitivity
    S = 1.0 / np.abs(1.0 + L)
    ms, fms = float(np.max(S)), float(f[int(np.argmax(S))])
    peaks = np.nonzero((S[1:-1] >= S[:-2]) & (S[1:-1] >= S[2:]))[0] + 1
    peaks = peaks[np.argsort(-S[peaks])][:4]
    for i in peaks:
        lo, hi = math.log(f[i - 1]), math.log(f[i + 1])
        res = optimize.minimize_scalar(
            lambda u: float(np.abs(1.0 + L1(math.exp(u)))),
            bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
        s = 1.0 / float(res.fun)
        if s > ms:
            ms, fms = s, math.exp(float(res.x))
    # bandwidth of T = L / (1 + L)
    T = np.abs(L / (1.0 + L))
    level = T[0] / math.sqrt(2.0)
    below = np.nonzero(T < level)[0]
    if below.size == 0 or below[0] == 0:
        bw = math.inf if below.size == 0 else float(f[0])
    else:
        j = int(below[0])
        bw = _root(lambda x: float(np.abs(L1(x)
                                          / (1.0 + L1(x)))) - level,
                   f[j - 1], f[j])
    return {"gain_margin_db": gm, "phase_crossover_hz": fgm, "phase_margin_deg": pm,
            "gain_crossover_hz": fpm, "delay_margin_samples": dm, "ms": ms, "ms_hz": fms,
            "bandwidth_hz": bw}


def _root(fun: Callable[[float], float], a: float, b: float) -> float:
    fa, fb = fun(a), fun(b)
    if fa == 0.0:
        return float(a)
    if fb == 0.0 or math.copysign(1.0, fa) == math.copysign(1.0, fb):
        return float(b)
    return float(optimize.brentq(fun, a, b, xtol=1e-12 * b, rtol=1e-12, maxiter=200))


def _h2(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> float:
    """H2 norm of a stable discrete system (RMS out per RMS white in)."""
    n = A.shape[0]
    # vec(P) = (I - A (x) A)^-1 vec(B B^T): the discrete Lyapunov equation P = A P A^T + B B^T
    try:
        P = np.linalg.solve(np.eye(n * n) - np.kron(A, A),
                            (B @ B.T).reshape(-1)).reshape(n, n)
    except np.linalg.LinAlgError:       # a pole pair with lambda_i lambda_j = 1 to rounding
        return math.inf
    v = float((C @ P @ C.T + D @ D.T)[0, 0])
    return math.sqrt(max(v, 0.0))


def loop_robustness(plant: DiscretePlant, ctrl: an.DiscreteController,
                    n_grid: int = N_GRID) -> Robustness:
    """Robustness figures of the sampled loop ``plant`` + delay + ``ctrl``.

    Parameters
    ----------
    plant : DiscretePlant
        ZOH plant with its delay (:func:`tuner.design.discrete.zoh`).
    ctrl : DiscreteController
        The 2DOF controller; only its feedback part num_y/den enters the margins (the
        reference path moves no closed-loop pole).
    n_grid : int
        Log grid points over 6 decades below Nyquist.
    """
    ls = an.loop_system(plant, ctrl)
    poles = ls.poles
    rmax = float(np.max(np.abs(poles))) if poles.size else 0.0
    stable = rmax < 1.0
    fn = 0.5 / plant.Ts
    extra = np.concatenate((_angles_hz(np.linalg.eigvals(plant.Ad), plant.Ts),
                            _angles_hz(np.roots(ctrl.den) if ctrl.order else np.zeros(0), plant.Ts),
                            _angles_hz(poles, plant.Ts)))
    f = _grid(fn, extra, n_grid)
    L = _OpenLoop(plant, ctrl)
    fig = _analyse(L, L.at, f, fn, plant.Ts)
    if stable:
        iu = ls.n_outputs
        ng = _h2(ls.A, ls.B[:, 1:2], ls.C[iu:iu + 1], ls.D[iu:iu + 1, 1:2])
    else:
        ng = math.inf
    return Robustness(stable=stable, max_pole_radius=rmax, modulus_margin=1.0 / fig["ms"],
                      noise_gain=ng, Ts=plant.Ts, **fig)


def continuous_pid_robustness(model: Any, Kp: float, Ki: float, Kd: float,
                              n_grid: int = N_GRID) -> Robustness:
    """The same figures for the continuous 2DOF PID loop of Fig. 2 (direct method).

    L(s) = Kp (1 + Ki/s + Kd s) P(s); the delay margin is counted in samples of
    ``model.Ts``; the noise gain of the ideal derivative is unbounded (inf).
    """
    A, B, C, _ = (np.asarray(m, dtype=float) for m in model.ss())
    c1 = C[:1]
    poles = an.continuous_pid_poles(model, Kp, Ki, Kd)
    pmax = float(np.max(poles.real))

    P = _StateSpaceResponse(A, B, c1)

    def Lf(f: np.ndarray) -> np.ndarray:
        s = 2j * np.pi * np.atleast_1d(np.asarray(f, dtype=float))
        L: np.ndarray = Kp * (1.0 + Ki / s + Kd * s) * P(s)
        return L

    wmax = max([1.0] + [abs(p) for p in np.linalg.eigvals(A)] + [abs(p) for p in poles])
    f_hi = 1e3 * wmax / (2 * np.pi)
    extra = np.abs(np.concatenate((np.linalg.eigvals(A), poles)).imag) / (2 * np.pi)
    f = _grid(f_hi, extra[extra > 0], n_grid)
    def L1(f: float) -> complex:
        s = 2j * math.pi * f
        return Kp * (1.0 + Ki / s + Kd * s) * P.at(s)

    fig = _analyse(Lf, L1, f, None, model.Ts)
    return Robustness(stable=pmax < 0.0, max_pole_radius=pmax,
                      modulus_margin=1.0 / fig["ms"], noise_gain=math.inf, Ts=model.Ts,
                      **fig)
