"""Frequency-response identification: FRF estimation and rational model fit.

The ``identify`` model step of a commissioning (docs/axis.md, "Identifying the true
plant").

Pure math, no I/O. Three steps, each a function with a frozen record out:

1. :func:`estimate_frf_periodic` (per-period averaging of a periodic excitation, leakage
   free) or :func:`estimate_frf_welch` (Welch cross/auto spectra, any record) give an
   :class:`FrfEstimate` of the *sampled* response ``u[k] -> y[k]``:

   - open loop, ``H1 = S_uy / S_uu`` with ``gamma^2 = |S_uy|^2 / (S_uu S_yy)``;
   - closed loop (excitation ``r`` added to the torque command of a stabilising loop):
     measurement noise fed back through the controller makes ``u`` correlated with the
     noise and biases ``H1`` towards ``-1/C``. With ``r`` given we use it as instrument,
     the joint input-output (indirect) estimator ``H = S_ry / S_ru``, and report
     ``gamma^2 = min(gamma^2_ru, gamma^2_ry)``.

2. :func:`fit_plant_model` fits a continuous-time plant of chosen order to the FRF and
   returns a :class:`ModelFit` holding a :class:`protocol.plant.PlantModel`.

   *What is fitted.* The recorded ``u -> y`` response of a drive is the zero-order-hold
   (ZOH) discretisation ``G_d(z)`` of the continuous plant ``G(s)`` at ``Ts``, evaluated at
   ``z = exp(j 2 pi f Ts)``. It equals ``G(j w)`` only up to the ZOH half-sample delay,
   a sinc gain and aliasing. We use the exact relationship instead of an approximation:

   a. vector fitting (Gustavsen-Semlyen, with the relaxed non-triviality constraint of
      Gustavsen 2006) in the z domain, basis ``1/(z - a_i)``, strictly proper, gives the
      discrete poles ``a_i`` of ``G_d``; known poles (integrators: ``z = 1``) are fixed
      in the basis and never relocated; weights from the coherence;
   b. continuous poles by the exact ZOH map ``s_i = ln(a_i) / Ts``;
   c. with the denominator ``D(s)`` fixed, the ZOH of ``N(s)/D(s)`` is *linear* in the
      coefficients of ``N`` (``C`` of a companion realisation), so the numerator of the
      chosen degree ``order - relative_degree`` is a weighted linear least-squares fit of
      the exact discrete response to the data.

   So the model's own ZOH at ``Ts`` reproduces the measured sampled response, and its
   poles / zeros are those of the continuous plant (the 60 Hz of the lens, not a shifted
   sampled-data peak).

   scikit-rf's ``VectorFitting`` (checked, 1.13) fits a continuous model directly to the
   sampled data (the ZOH phase lag becomes model error), has no fixed poles (an integrator
   becomes a free pole that noise can push into the right half plane), no weights and no
   relative-degree control; it is used in the tests only as an independent cross-check.

3. :func:`resonances`, :func:`antiresonances` (lightly damped pole / zero pairs of the
   continuous model) and :func:`fit_error` (coherence-weighted relative RMS error).

Use (the drive's recorder signals of ``drive_emulator/sim/drive.py``)::

    plan = plan_excitation(Ts, record_samples, "integrating", 0.5, modes_hz=(16.5, 23.3))
    # configure the generator with drive_excitation_args(plan), record plant_input,
    # position and excitation for plan.n_samples samples from the excitation start
    frf = estimate_frf(plan, u=plant_input, y=position, r=excitation)
    fit = fit_plant_model(frf, 4, integrators=1, relative_degree=2,
                          delay_samples=drive_delay)
    fit.model, fit.resonances, fit.antiresonances, fit.fit_error

Pass ``r`` whenever the drive's loop is closed during the experiment (it usually is);
recording ``command`` instead of ``plant_input`` needs ``io_delay_samples = delay``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy import linalg, signal

from protocol.errors import ConfigError, DesignError, require_positive
from protocol.plant import PlantModel
from tuner.design.excitation_plan import ExcitationPlan

METHODS = ("periodic-H1", "periodic-ref", "welch-H1", "welch-ref")
WEIGHTINGS = ("coherence", "relative", "none")
#: coherence is clipped to this before it becomes a weight (finite weights for clean data)
COHERENCE_CLIP = 0.999
#: pole / zero pairs with damping ratio below this count as (anti-)resonances
MAX_MODE_ZETA = 0.5
#: a pole pair and a zero pair closer than this (relative) cancel: no (anti-)resonance
CANCEL_TOL = 0.02


# ============================================================================ records
def _frozen_array(a: Any, dtype: Any) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class FrfEstimate:
    """A measured frequency response of the sampled ``u -> y`` path.

    Parameters
    ----------
    f : ndarray
        Frequencies [Hz], ascending, ``0 < f < 1/(2 Ts)``.
    H : ndarray of complex
        Response ``y/u`` at ``f`` [output unit / input unit].
    coherence : ndarray
        Magnitude-squared coherence in [0, 1] at ``f``.
    n_averages : int
        Periods or Welch segments averaged.
    method : str
        One of ``"periodic-H1"``, ``"periodic-ref"``, ``"welch-H1"``, ``"welch-ref"``.
    Ts : float
        Sample period of the record [s].
    """

    f: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    n_averages: int
    method: str
    Ts: float

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        Ts = require_positive("Ts", self.Ts)
        set_(self, "Ts", Ts)
        f = _frozen_array(self.f, float)
        H = _frozen_array(self.H, complex)
        g = _frozen_array(self.coherence, float)
        if f.ndim != 1 or f.size == 0 or H.shape != f.shape or g.shape != f.shape:
            raise ConfigError(f"f, H and coherence must be 1-D of one length, got shapes "
                              f"{f.shape}, {H.shape}, {g.shape}")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
            raise ConfigError("f, H and coherence must be finite")
        if np.any(f <= 0) or np.any(f >= 0.5 / Ts) or np.any(np.diff(f) <= 0):
            raise ConfigError(f"f must ascend strictly inside (0, {0.5 / Ts:g}) Hz, got "
                              f"[{f.min():g}, {f.max():g}] Hz")
        if np.any(g < -1e-12) or np.any(g > 1 + 1e-9):
            raise ConfigError("coherence must lie in [0, 1]")
        set_(self, "f", f)
        set_(self, "H", H)
        set_(self, "coherence", _frozen_array(np.clip(g, 0.0, 1.0), float))
        if self.method not in METHODS:
            raise ConfigError(f"method (={self.method!r}) must be one of {list(METHODS)}")
        if isinstance(self.n_averages, bool) or int(self.n_averages) < 1:
            raise ConfigError(f"n_averages (={self.n_averages!r}) must be an integer >= 1")
        set_(self, "n_averages", int(self.n_averages))

    def band(self, f_lo: float, f_hi: float) -> "FrfEstimate":
        """The part of the estimate with ``f_lo <= f <= f_hi`` [Hz]."""
        keep = (self.f >= f_lo) & (self.f <= f_hi)
        if not np.any(keep):
            raise ConfigError(f"band [{f_lo:g}, {f_hi:g}] Hz holds no frequency of the "
                              f"estimate [{self.f[0]:g}, {self.f[-1]:g}] Hz")
        return FrfEstimate(f=self.f[keep], H=self.H[keep], coherence=self.coherence[keep],
                           n_averages=self.n_averages, method=self.method, Ts=self.Ts)

    def to_dict(self) -> dict[str, Any]:
        return {"f": self.f.tolist(), "H_re": self.H.real.tolist(),
                "H_im": self.H.imag.tolist(), "coherence": self.coherence.tolist(),
                "n_averages": self.n_averages, "method": self.method, "Ts": self.Ts}


@dataclass(frozen=True)
class Mode:
    """A lightly damped pole or zero pair of a continuous model.

    Parameters
    ----------
    f_hz : float
        Natural frequency ``|s| / (2 pi)`` [Hz].
    zeta : float
        Damping ratio ``-Re(s) / |s|`` [-].
    s : complex
        The root with positive imaginary part [rad/s].
    """

    f_hz: float
    zeta: float
    s: complex

    def to_dict(self) -> dict[str, float]:
        return {"f_hz": self.f_hz, "zeta": self.zeta, "re": self.s.real, "im": self.s.imag}


@dataclass(frozen=True)
class ModelFit:
    """Result of :func:`fit_plant_model`.

    Parameters
    ----------
    model : PlantModel
        Identified continuous transfer function, with ``Ts`` and ``delay_samples``.
    poles, zeros : tuple of complex
        Continuous poles and zeros [rad/s].
    poles_z : tuple of complex
        Poles of the sampled model (``exp(s Ts)``).
    resonances, antiresonances : tuple of Mode
        Lightly damped pole / zero pairs, ascending frequency.
    fit_error : float
        Coherence-weighted relative RMS error over the fitted band (:func:`fit_error`).
    n_iter : int
        Vector-fitting iterations run.
    converged : bool
        Poles moved less than the tolerance in the last iteration.
    weighting : str
    io_delay_samples : int
        Known sample lag between recorded ``u`` and ``y`` that was removed before fitting.
    notes : tuple of str
        What the fit had to repair (flipped unstable poles, ...).
    implementation : str
        ``"vf-z-relaxed+zoh-ls"``: z-domain relaxed vector fitting, exact ZOH numerator LS.
    """

    model: PlantModel
    poles: tuple[complex, ...]
    zeros: tuple[complex, ...]
    poles_z: tuple[complex, ...]
    resonances: tuple[Mode, ...]
    antiresonances: tuple[Mode, ...]
    fit_error: float
    n_iter: int
    converged: bool
    weighting: str
    io_delay_samples: int = 0
    notes: tuple[str, ...] = field(default_factory=tuple)
    implementation: str = "vf-z-relaxed+zoh-ls"

    def to_dict(self) -> dict[str, Any]:
        def c(v: Sequence[complex]) -> list[list[float]]:
            return [[x.real, x.imag] for x in v]

        return {"model": self.model.to_dict(), "poles": c(self.poles), "zeros": c(self.zeros),
                "poles_z": c(self.poles_z),
                "resonances": [m.to_dict() for m in self.resonances],
                "antiresonances": [m.to_dict() for m in self.antiresonances],
                "fit_error": self.fit_error, "n_iter": self.n_iter,
                "converged": self.converged, "weighting": self.weighting,
                "io_delay_samples": self.io_delay_samples, "notes": list(self.notes),
                "implementation": self.implementation}


# ====================================================================== input checks
def _signal(name: str, x: Any) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name} must be a 1-D array of numbers") from err
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(f"{name} must be a non-empty 1-D array, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ConfigError(f"{name} must be finite: {name}[{bad[0]}] = {float(a[bad[0]])!r} "
                          f"({bad.size} non-finite samples)")
    return a


def _signals(u: Any, y: Any, r: Any | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    ua, ya = _signal("u", u), _signal("y", y)
    if ua.size != ya.size:
        raise ConfigError(f"u and y must have one length, got len(u) = {ua.size}, "
                          f"len(y) = {ya.size}")
    ra = None
    if r is not None:
        ra = _signal("r", r)
        if ra.size != ua.size:
            raise ConfigError(f"r must have the length of u (= {ua.size}), got {ra.size}")
    return ua, ya, ra


def _int_at_least(name: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < lo:
        raise ConfigError(f"{name} (={v!r}) must be an integer >= {lo}")
    return int(v)


# ====================================================================== estimation
def _spectra(U: np.ndarray, Y: np.ndarray, R: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray]:
    """H and coherence from per-segment spectra (segments along axis 0)."""
    if R is None:
        S_uu = np.sum(np.abs(U) ** 2, axis=0)
        S_yy = np.sum(np.abs(Y) ** 2, axis=0)
        S_uy = np.sum(np.conj(U) * Y, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            H = S_uy / S_uu
            g = np.abs(S_uy) ** 2 / (S_uu * S_yy)
        return H, g
    S_rr = np.sum(np.abs(R) ** 2, axis=0)
    S_uu = np.sum(np.abs(U) ** 2, axis=0)
    S_yy = np.sum(np.abs(Y) ** 2, axis=0)
    S_ru = np.sum(np.conj(R) * U, axis=0)
    S_ry = np.sum(np.conj(R) * Y, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = S_ry / S_ru
        g_ru = np.abs(S_ru) ** 2 / (S_rr * S_uu)
        g_ry = np.abs(S_ry) ** 2 / (S_rr * S_yy)
    return H, np.minimum(g_ru, g_ry)


def _finish(f: np.ndarray, H: np.ndarray, g: np.ndarray, n_avg: int, method: str,
            Ts: float) -> FrfEstimate:
    ok = np.isfinite(H) & np.isfinite(g)
    if not np.any(ok):
        raise ConfigError("no frequency of the band carries excitation (u or r is zero "
                          "there): nothing to estimate")
    return FrfEstimate(f=f[ok], H=H[ok], coherence=np.clip(g[ok], 0.0, 1.0),
                       n_averages=n_avg, method=method, Ts=Ts)


def estimate_frf_periodic(u: Any, y: Any, Ts: float, period_samples: int, *,
                          transient_periods: int = 1,
                          harmonics: Sequence[int] | np.ndarray | None = None,
                          r: Any | None = None) -> FrfEstimate:
    """FRF of a periodic excitation by per-period averaging (rectangular window).

    Parameters
    ----------
    u : array_like
        Torque command actually applied to the plant (after saturation), at ``Ts``.
    y : array_like
        Measured output at ``Ts``, same length.
    Ts : float
        Sample period [s].
    period_samples : int
        Samples of one excitation period.
    transient_periods : int
        Leading periods discarded.
    harmonics : sequence of int, optional
        Excited FFT bins of one period (``ExcitationPlan.harmonics()``); default every bin
        ``1 .. period_samples/2 - 1`` with input power.
    r : array_like, optional
        The injected excitation (closed loop): then ``H = S_ry / S_ru`` (instrument).

    Returns
    -------
    FrfEstimate
        ``method`` ``"periodic-H1"`` or ``"periodic-ref"``; ``n_averages`` periods.

    Raises
    ------
    ConfigError
        Mismatched lengths, non-finite samples, fewer than 2 averaged periods, bins out of
        range.
    """
    Ts = require_positive("Ts", Ts)
    ua, ya, ra = _signals(u, y, r)
    N = _int_at_least("period_samples", period_samples, 8)
    skip = _int_at_least("transient_periods", transient_periods, 0)
    M = ua.size // N - skip
    if M < 2:
        raise ConfigError(f"the record (len {ua.size}) holds {ua.size // N} periods of "
                          f"{N} samples; need transient_periods (={skip}) + 2 at least")
    sl = slice(skip * N, (skip + M) * N)
    U = np.fft.rfft(ua[sl].reshape(M, N), axis=1)
    Y = np.fft.rfft(ya[sl].reshape(M, N), axis=1)
    R = np.fft.rfft(ra[sl].reshape(M, N), axis=1) if ra is not None else None
    if harmonics is None:
        k = np.arange(1, (N + 1) // 2)
        ref = R if R is not None else U
        p = np.sum(np.abs(ref[:, k]) ** 2, axis=0)
        k = k[p > 1e-12 * np.max(p)] if np.max(p) > 0 else k[:0]
    else:
        k = np.asarray(harmonics)
        if k.ndim != 1 or k.size == 0 or not np.issubdtype(k.dtype, np.integer):
            raise ConfigError(f"harmonics (={harmonics!r}) must be a 1-D list of bin indices")
        if k.min() < 1 or k.max() >= (N + 1) // 2 or np.any(np.diff(k) <= 0):
            raise ConfigError(f"harmonics must ascend strictly inside [1, {(N + 1) // 2 - 1}] "
                              f"for a {N}-sample period, got [{k.min()}, {k.max()}]")
    H, g = _spectra(U[:, k], Y[:, k], None if R is None else R[:, k])
    method = "periodic-H1" if R is None else "periodic-ref"
    return _finish(k / (N * Ts), H, g, M, method, Ts)


def estimate_frf(plan: ExcitationPlan, u: Any, y: Any, *, r: Any | None = None
                 ) -> FrfEstimate:
    """FRF of the record of an experiment run with ``plan``.

    A periodic plan (:attr:`ExcitationPlan.is_periodic`) is estimated per period on its
    excited lines (:func:`estimate_frf_periodic`); a single-period multisine or a chirp by
    Welch (:func:`estimate_frf_welch`, Hann window, 50 % overlap,
    ``plan.welch_nperseg`` samples per segment) over ``[plan.f0, plan.f1]``. A chirp
    record must start with the sweep, the plant at rest (recorder triggered by the
    excitation start): half a segment of its first values is prepended so that the
    start of the sweep lies under a full window.
    With ``plan.closed_loop`` the injected excitation ``r`` is required (instrument);
    ``r`` may also be given in open loop (then ``S_ry/S_ru`` as well).

    Raises
    ------
    ConfigError
        Closed-loop plan without ``r``, or a record not matching the plan's length.
    """
    ua = _signal("u", u)
    if ua.size != plan.n_samples:
        raise ConfigError(f"len(u) (={ua.size}) must equal the plan's n_periods x "
                          f"period_samples = {plan.n_samples}")
    if plan.closed_loop and r is None:
        raise ConfigError("r (the injected excitation) is required for a closed-loop "
                          "plan: H1 = S_uy/S_uu is biased in closed loop")
    if plan.is_periodic:
        return estimate_frf_periodic(ua, y, plan.Ts, plan.period_samples,
                                     transient_periods=plan.transient_periods,
                                     harmonics=plan.harmonics(), r=r)
    ya = _signal("y", y)
    ra = None if r is None else _signal("r", r)
    if plan.kind != "multisine" and ya.size == ua.size and (ra is None or ra.size == ua.size):
        # A sweep is not stationary: its low band passes in the first segment, where the
        # window rises, and the lagging response is weighted more than the input (H1
        # biased high at a lightly damped mode, ~1 % on the lens with a linear chirp).
        # The record starts with the sweep and the plant at rest: half a segment of the
        # resting values before it puts the start under a full window (COLA coverage).
        pad = (plan.welch_nperseg // 2, 0)
        ua, ya = np.pad(ua, pad, mode="edge"), np.pad(ya, pad, mode="edge")
        ra = None if ra is None else np.pad(ra, pad, mode="edge")
    return estimate_frf_welch(ua, ya, plan.Ts, nperseg=plan.welch_nperseg, overlap=0.5,
                              window="hann", r=ra, band=(plan.f0, plan.f1))


def estimate_frf_welch(u: Any, y: Any, Ts: float, *, nperseg: int, overlap: float = 0.5,
                       window: str = "hann", r: Any | None = None,
                       band: tuple[float, float] | None = None) -> FrfEstimate:
    """FRF of any record by Welch's method (``scipy.signal.csd`` / ``welch``).

    Parameters
    ----------
    u, y : array_like
        Applied torque command and measured output at ``Ts``, same length.
    Ts : float
        Sample period [s].
    nperseg : int
        Segment length [samples] (resolution ``1/(nperseg Ts)``).
    overlap : float
        Segment overlap fraction in [0, 0.9].
    window : str
        Window name for ``scipy.signal.get_window``.
    r : array_like, optional
        Injected excitation (closed loop): ``H = S_ry / S_ru``.
    band : (float, float), optional
        Keep ``f0 <= f <= f1`` [Hz]; default every bin in ``(0, Nyquist)``.

    Returns
    -------
    FrfEstimate
        ``method`` ``"welch-H1"`` or ``"welch-ref"``.

    Raises
    ------
    ConfigError
        Mismatched lengths, non-finite samples, fewer than 2 segments, band above Nyquist.
    """
    Ts = require_positive("Ts", Ts)
    ua, ya, ra = _signals(u, y, r)
    nperseg = _int_at_least("nperseg", nperseg, 8)
    ov = float(overlap)
    if not 0.0 <= ov <= 0.9:
        raise ConfigError(f"overlap (={overlap!r}) must be in [0, 0.9]")
    noverlap = int(round(ov * nperseg))
    n_seg = (ua.size - noverlap) // (nperseg - noverlap) if ua.size >= nperseg else 0
    if n_seg < 2:
        raise ConfigError(f"nperseg (={nperseg}) with overlap {ov:g} gives {n_seg} segment(s) "
                          f"of a record of {ua.size} samples; need >= 2")
    fs = 1.0 / Ts
    kw = dict(fs=fs, window=window, nperseg=nperseg, noverlap=noverlap, detrend="constant")
    try:
        f, S_uu = signal.welch(ua, **kw)
    except ValueError as err:
        raise ConfigError(f"window (={window!r}): {err}") from err
    _, S_yy = signal.welch(ya, **kw)
    if ra is None:
        _, S_uy = signal.csd(ua, ya, **kw)
        with np.errstate(divide="ignore", invalid="ignore"):
            H = S_uy / S_uu
            g = np.abs(S_uy) ** 2 / (S_uu * S_yy)
        method = "welch-H1"
    else:
        _, S_rr = signal.welch(ra, **kw)
        _, S_ru = signal.csd(ra, ua, **kw)
        _, S_ry = signal.csd(ra, ya, **kw)
        with np.errstate(divide="ignore", invalid="ignore"):
            H = S_ry / S_ru
            g = np.minimum(np.abs(S_ru) ** 2 / (S_rr * S_uu),
                           np.abs(S_ry) ** 2 / (S_rr * S_yy))
        method = "welch-ref"
    keep = (f > 0) & (f < 0.5 * fs)
    if band is not None:
        lo, hi = _band(band, Ts)
        keep &= (f >= lo) & (f <= hi)
    return _finish(f[keep], H[keep], g[keep], n_seg, method, Ts)


def _band(band: Any, Ts: float) -> tuple[float, float]:
    try:
        lo, hi = float(band[0]), float(band[1])
    except (TypeError, ValueError, IndexError) as err:
        raise ConfigError(f"band (={band!r}) must be a pair (f0, f1) in Hz") from err
    f_nyq = 0.5 / Ts
    if not (math.isfinite(lo) and math.isfinite(hi)) or not 0.0 <= lo < hi:
        raise ConfigError(f"band (={band!r}) must satisfy 0 <= f0 < f1 (finite, Hz)")
    if hi > f_nyq:
        raise ConfigError(f"band upper edge (={hi!r} Hz) must not exceed the Nyquist "
                          f"frequency {f_nyq:g} Hz of Ts = {Ts:g} s")
    return lo, hi


# ==================================================================== model response
def model_frf(model: PlantModel, f: Any, *, output: int = 0, io_delay_samples: int = 0,
              sampled: bool = True) -> np.ndarray:
    """Response of a continuous model at ``f`` [Hz].

    Parameters
    ----------
    model : PlantModel
    f : array_like
        Frequencies [Hz].
    output : int
        Output index of a multi-output model.
    io_delay_samples : int
        Extra lag ``z^-d`` between the recorded ``u`` and ``y``.
    sampled : bool
        True: the exact ZOH discretisation at ``model.Ts`` at ``z = exp(j 2 pi f Ts)``
        (what a drive records); False: the continuous ``G(j 2 pi f)``.
    """
    fa = np.asarray(f, dtype=float)
    A, B, C, D = model.ss()
    C, D = C[output:output + 1], D[output:output + 1]
    if sampled:
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), model.Ts, method="zoh")
        x = np.exp(2j * np.pi * fa * model.Ts)
        Hd: np.ndarray = (_resolvent(x, Ad, Bd, Cd) + Dd[0, 0]) * x ** (-int(io_delay_samples))
        return Hd
    Hc: np.ndarray = _resolvent(2j * np.pi * fa, A, B, C) + D[0, 0]
    return Hc


def _resolvent(x: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray | None
               ) -> np.ndarray:
    """``C (x I - A)^-1 B`` for every x (batched); the state vectors when C is None."""
    n = A.shape[0]
    M = x.reshape(-1, 1, 1) * np.eye(n) - A
    V = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (x.size, n, 1)))[:, :, 0]
    return V if C is None else V @ C[0]


def fit_error(model: PlantModel, frf: FrfEstimate, *, io_delay_samples: int = 0) -> float:
    """Coherence-weighted relative RMS error of the model's sampled response.

    ``e = sqrt( sum_k g_k |H_model(f_k) - H_k|^2 / |H_k|^2  /  sum_k g_k )`` with
    ``g_k`` the coherence; ``H_model`` is the exact ZOH response (:func:`model_frf`).
    """
    Hm = model_frf(model, frf.f, io_delay_samples=io_delay_samples)
    g = frf.coherence
    if np.sum(g) <= 0:
        raise ConfigError("the estimate has zero coherence everywhere: no fit error")
    rel = np.abs(Hm - frf.H) ** 2 / np.maximum(np.abs(frf.H) ** 2, 1e-300)
    return float(np.sqrt(np.sum(g * rel) / np.sum(g)))


def _modes(roots: Sequence[complex] | np.ndarray, max_zeta: float) -> tuple[Mode, ...]:
    out = []
    for s in roots:
        if s.imag <= 0:
            continue
        wn = float(abs(s))
        zeta = float(-s.real / wn)
        if zeta < max_zeta:
            out.append(Mode(f_hz=wn / (2 * math.pi), zeta=zeta, s=complex(s)))
    return tuple(sorted(out, key=lambda m: m.f_hz))


def _uncancelled(modes: tuple[Mode, ...], others: tuple[Mode, ...],
                 rel: float = CANCEL_TOL) -> tuple[Mode, ...]:
    """``modes`` without those lying within ``rel |s|`` of one of ``others``."""
    return tuple(m for m in modes
                 if all(abs(m.s - o.s) > rel * abs(m.s) for o in others))


def resonances(model: PlantModel, *, max_zeta: float = MAX_MODE_ZETA) -> tuple[Mode, ...]:
    """Lightly damped pole pairs (``zeta < max_zeta``) of the continuous model."""
    _, den = model.tf()
    return _modes(np.roots(den), max_zeta)


def antiresonances(model: PlantModel, *, max_zeta: float = MAX_MODE_ZETA) -> tuple[Mode, ...]:
    """Lightly damped zero pairs (``zeta < max_zeta``) of the continuous model."""
    num, _ = model.tf()
    return _modes(np.roots(num) if len(num) > 1 else [], max_zeta)


# ==================================================================== vector fitting
def _split(poles: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Real poles and complex poles with Im > 0 of a conjugate-closed set."""
    re = poles[np.abs(poles.imag) <= tol * np.maximum(1.0, np.abs(poles))].real
    cx = poles[poles.imag > tol * np.maximum(1.0, np.abs(poles))]
    return re.astype(float), cx


def _basis(x: np.ndarray, real: np.ndarray, cplx: np.ndarray) -> np.ndarray:
    """Real-coefficient partial-fraction basis in x (columns), conjugate pairs as 2 cols."""
    cols = [1.0 / (x - a) for a in real]
    for a in cplx:
        p, q = 1.0 / (x - a), 1.0 / (x - np.conj(a))
        cols += [p + q, 1j * p - 1j * q]
    return np.stack(cols, axis=1) if cols else np.zeros((x.size, 0), dtype=complex)


def _relocate(real: np.ndarray, cplx: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """Zeros of sigma = d + sum c_i/(x - a_i): eig(Lambda - b c^T / d)."""
    n = real.size + 2 * cplx.size
    Lam = np.zeros((n, n))
    b = np.zeros(n)
    i = 0
    for a in real:
        Lam[i, i] = a
        b[i] = 1.0
        i += 1
    for a in cplx:
        Lam[i:i + 2, i:i + 2] = [[a.real, a.imag], [-a.imag, a.real]]
        b[i:i + 2] = [2.0, 0.0]
        i += 2
    return np.linalg.eigvals(Lam - np.outer(b, c) / d)


def _vector_fit_z(x: np.ndarray, H: np.ndarray, w: np.ndarray, n_free: int,
                  fixed: np.ndarray, init: np.ndarray, n_iter: int, tol: float
                  ) -> tuple[np.ndarray, int, bool, list[str]]:
    """Relaxed vector fitting in z of a strictly proper response, free poles only returned.

    Model (Gustavsen-Semlyen 1999, relaxed: Gustavsen 2006):
    sigma(x) H(x) ~ sum_i c_i / (x - a_i) + sum_m e_m / (x - 1)^m, sigma = d~ + sum c~_i/(x - a_i)
    with Re sum_k sigma(x_k) = K (non-triviality). Known poles (integrators at x = 1,
    ``fixed_poles``) are columns of ``fixed`` in the numerator basis only, so they are
    never relocated.
    """
    notes: list[str] = []
    K = x.size
    poles = init.copy()
    converged = False
    it = 0
    for it in range(1, n_iter + 1):
        real, cplx = _split(poles)
        Phi = _basis(x, real, cplx)                         # free-pole basis, K x n_free
        n_c = Phi.shape[1] + fixed.shape[1]
        A_c = np.hstack([Phi, fixed, -H[:, None] * Phi, -H[:, None]]) * w[:, None]
        A = np.vstack([A_c.real, A_c.imag])
        b = np.zeros(2 * K)
        scale = np.linalg.norm(w * H) / K
        row = np.zeros(A.shape[1])
        row[n_c:n_c + Phi.shape[1]] = np.real(np.sum(Phi, axis=0)) * scale
        row[-1] = K * scale
        A = np.vstack([A, row])
        b = np.append(b, K * scale)
        col = np.linalg.norm(A, axis=0)
        col[col == 0] = 1.0
        sol = np.linalg.lstsq(A / col, b, rcond=None)[0] / col
        c_t, d_t = sol[n_c:n_c + Phi.shape[1]], sol[-1]
        if abs(d_t) < 1e-8:
            d_t = math.copysign(1e-8, d_t if d_t != 0 else 1.0)
            notes.append(f"iteration {it}: relaxation term d~ tiny, clamped")
        new = _relocate(real, cplx, c_t, d_t)
        out = np.abs(new) > 1.0
        if np.any(out):                                     # flip unstable poles inside
            new[out] = 1.0 / np.conj(new[out])
        new_r, new_c = _split(new)
        new = np.concatenate([new_r.astype(complex), new_c, np.conj(new_c)])
        if new.size != n_free:                              # numerically split pair
            raise DesignError(f"vector fitting lost poles ({new.size} of {n_free}) at "
                              f"iteration {it}")
        moved = _pole_distance(poles, new)
        poles = new
        if moved < tol:
            converged = True
            break
    real, cplx = _split(poles)
    if np.any(np.abs(poles) > 1.0 - 1e-12):
        notes.append("a free pole sits on the unit circle")
    return np.concatenate([real.astype(complex), cplx]), it, converged, notes


def _pole_distance(a: np.ndarray, b: np.ndarray) -> float:
    sa = np.sort_complex(a)
    sb = np.sort_complex(b)
    if sa.size != sb.size:
        return math.inf
    return float(np.max(np.abs(sa - sb))) if sa.size else 0.0


def _initial_poles(n_free: int, f_lo: float, f_hi: float, Ts: float) -> np.ndarray:
    """Complex pairs log-spaced over the band (damping 1 %), a real pole if odd; in z."""
    n_c, n_r = divmod(n_free, 2)
    s: list[complex] = []
    if n_c:
        beta: np.ndarray | list[float] = \
            2 * math.pi * np.geomspace(f_lo, f_hi, n_c + 2)[1:-1] if n_c > 0 else []
        s += [complex(-b / 100.0, b) for b in beta]
    if n_r:
        s.append(complex(-2 * math.pi * math.sqrt(f_lo * f_hi), 0.0))
    return np.exp(np.array(s, dtype=complex) * Ts)


def _weights(frf: FrfEstimate, weighting: str) -> np.ndarray:
    mag = np.maximum(np.abs(frf.H), 1e-300)
    if weighting == "none":
        return np.ones(frf.f.size)
    w: np.ndarray
    if weighting == "relative":
        w = 1.0 / mag
    else:
        g = np.clip(frf.coherence, 0.0, COHERENCE_CLIP)
        # inverse standard deviation of H: var(H) ~ |H|^2 (1 - g) / (2 n g)
        w = np.sqrt(g / (1.0 - g)) / mag
    return w


def _zoh_numerator_fit(x: np.ndarray, H: np.ndarray, w: np.ndarray, den: np.ndarray,
                       m: int, direct: bool, Ts: float, wn: float
                       ) -> tuple[np.ndarray, float]:
    """Least-squares numerator of degree ``m`` (and direct term) with den fixed, exact ZOH.

    In the time scale ``s' = s / wn`` the companion realisation x1 = u/D', x_{i+1} = s' x_i
    gives ZOH(s'^i / D') = e_i^T (x I - Ad)^-1 Bd, linear in the numerator coefficients.
    """
    n = den.size - 1
    a = den[::-1] * wn ** np.arange(n + 1)                 # ascending, in s'
    a = a / a[-1]
    Ac = np.zeros((n, n))
    Ac[:-1, 1:] = np.eye(n - 1)
    Ac[-1, :] = -a[:-1]
    Bc = np.zeros((n, 1))
    Bc[-1, 0] = 1.0
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = Ac
    M[:n, n:] = Bc
    E = linalg.expm(M * (Ts * wn))                         # exact ZOH
    if not np.all(np.isfinite(E)):
        raise DesignError(f"the ZOH of the fitted denominator overflowed (poles "
                          f"{np.roots(den)} rad/s); lower the order")
    Ad, Bd = E[:n, :n], E[:n, n:]
    V = _resolvent(x, Ad, Bd, None)
    cols = V[:, :m + 1]
    if direct:
        cols = np.hstack([cols, np.ones((x.size, 1))])
    A = cols * w[:, None]
    A = np.vstack([A.real, A.imag])
    b = np.concatenate([(w * H).real, (w * H).imag])
    col = np.linalg.norm(A, axis=0)
    col[col == 0] = 1.0
    sol = np.linalg.lstsq(A / col, b, rcond=None)[0] / col
    bn = sol[:m + 1]                                      # ascending in s'
    dcoef = float(sol[m + 1]) if direct else 0.0
    # back to s: N(s)/D(s) with D monic: num_i = b'_i wn^(n-i), den_i = a'_i wn^(n-i)
    num_s = bn * wn ** (n - np.arange(m + 1))
    den_s = a * wn ** (n - np.arange(n + 1))
    num_full = np.zeros(n + 1)
    num_full[:m + 1] = num_s
    num_full = num_full + dcoef * den_s                   # d + N/D = (N + d D)/D
    return num_full[::-1], dcoef


def fit_plant_model(frf: FrfEstimate, order: int, *, integrators: int = 0,
                    fixed_poles: Sequence[complex] = (), relative_degree: int = 1,
                    weighting: str = "coherence",
                    band: tuple[float, float] | None = None, io_delay_samples: int = 0,
                    delay_samples: int = 0, n_iter: int = 30, tol: float = 1e-10,
                    name: str = "identified", input_unit: str = "",
                    output_unit: str = "", max_zeta: float = MAX_MODE_ZETA) -> ModelFit:
    """Fit a continuous plant ``N(s)/D(s)`` of given order to a sampled-response FRF.

    Parameters
    ----------
    frf : FrfEstimate
        Measured ``u -> y`` response of the sampled loop at ``frf.Ts``.
    order : int
        Degree of ``D(s)`` (integrators included), >= 1.
    integrators : int
        Known poles at ``s = 0`` (``z = 1``), fixed during the fit (0 .. 2, <= order).
    fixed_poles : sequence of complex
        Other known continuous poles [rad/s], kept during the fit: a real pole, or a
        complex one with ``Im > 0`` standing for its conjugate pair (counts 2). They
        count towards ``order``; ``s = 0`` goes through ``integrators``.
    relative_degree : int
        ``deg D - deg N`` of the continuous model (0 .. order); a mechanical plant with
        force/torque input and position output has 2.
    weighting : {"coherence", "relative", "none"}
        ``"coherence"``: ``w = sqrt(g / (1 - g)) / |H|`` (inverse standard deviation of
        ``H``, ``g`` clipped at 0.999); ``"relative"``: ``1/|H|``; ``"none"``: 1.
    band : (float, float), optional
        Fit only ``f0 <= f <= f1`` [Hz].
    io_delay_samples : int
        Known lag of ``y`` behind ``u`` in the record, removed before the fit (not part of
        the plant).
    delay_samples : int
        The loop's computation delay, stored in the returned model (not estimated).
    n_iter : int
        Maximum vector-fitting iterations.
    tol : float
        Convergence: largest move of a discrete pole in one iteration.
    name, input_unit, output_unit : str
        Labels of the returned model.
    max_zeta : float
        Damping ratio below which pole / zero pairs are reported as (anti-)resonances.

    Returns
    -------
    ModelFit

    Raises
    ------
    ConfigError
        ``order < 1``, integrators or relative degree out of range, too few frequencies
        (need at least as many as unknowns), unknown weighting.
    DesignError
        The fit produced poles with no continuous ZOH counterpart that could not be
        repaired, or lost a pole.
    """
    order = _int_at_least("order", order, 1)
    if order > 20:
        raise ConfigError(f"order (={order}) must be in [1, 20]")
    n_int = _int_at_least("integrators", integrators, 0)
    if n_int > min(2, order):
        raise ConfigError(f"integrators (={integrators}) must be in [0, {min(2, order)}]")
    fx_r: list[float] = []
    fx_c: list[complex] = []
    for p in fixed_poles:
        try:
            pc = complex(p)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"fixed_poles entry {p!r} must be a number [rad/s]") from err
        if not (math.isfinite(pc.real) and math.isfinite(pc.imag)) or pc == 0:
            raise ConfigError(f"fixed_poles entry {p!r} must be finite and non-zero "
                              "(s = 0: use integrators)")
        if pc.imag < 0:
            raise ConfigError(f"fixed_poles entry {p!r}: give a complex pair by its root "
                              "with Im > 0")
        if pc.imag > 0:
            fx_c.append(pc)
        else:
            fx_r.append(pc.real)
    n_fixed = n_int + len(fx_r) + 2 * len(fx_c)
    if n_fixed > order:
        raise ConfigError(f"integrators + fixed_poles (= {n_fixed} poles) exceed order "
                          f"(={order})")
    rd = _int_at_least("relative_degree", relative_degree, 0)
    if rd > order:
        raise ConfigError(f"relative_degree (={relative_degree}) must be in [0, {order}]")
    if weighting not in WEIGHTINGS:
        raise ConfigError(f"weighting (={weighting!r}) must be one of {list(WEIGHTINGS)}")
    io_d = _int_at_least("io_delay_samples", io_delay_samples, 0)
    n_iter = _int_at_least("n_iter", n_iter, 1)
    tol = require_positive("tol", tol)
    if not isinstance(frf, FrfEstimate):
        raise ConfigError(f"frf must be an FrfEstimate, got {type(frf).__name__}")
    data = frf if band is None else frf.band(*_band(band, frf.Ts))
    Ts = data.Ts
    n_free = order - n_fixed
    if data.f.size < 2 * order + 2:
        raise ConfigError(f"{data.f.size} frequencies are too few for order {order} "
                          f"(need >= 2 order + 2 = {2 * order + 2})")
    x = np.exp(2j * np.pi * data.f * Ts)
    H = data.H * x ** io_d                                  # remove the known record lag
    w = _weights(data, weighting)
    if not np.any(w > 0):
        raise ConfigError("every weight is zero (coherence 0 everywhere): nothing to fit")
    notes: list[str] = []
    # (a) discrete poles by relaxed vector fitting in z
    if n_free:
        init = _initial_poles(n_free, float(data.f[0]), float(data.f[-1]), Ts)
        init_r, init_c = _split(init)
        init = np.concatenate([init_r.astype(complex), init_c, np.conj(init_c)])
        fixed = np.hstack([
            np.stack([1.0 / (x - 1.0) ** m for m in range(1, n_int + 1)], axis=1)
            if n_int else np.zeros((x.size, 0), dtype=complex),
            _basis(x, np.exp(np.array(fx_r) * Ts),
                   np.exp(np.array(fx_c, dtype=complex) * Ts))])
        free_z, it, conv, vf_notes = _vector_fit_z(x, H, w, n_free, fixed, init, n_iter, tol)
        notes += vf_notes
    else:
        free_z, it, conv = np.zeros(0, dtype=complex), 0, True
    # (b) exact ZOH pole map s = ln(z) / Ts
    s_real: list[float] = []
    s_cplx: list[complex] = []
    for p in free_z:                                        # real ones, then Im > 0
        if abs(p) == 0:
            raise DesignError("vector fitting returned a pole at z = 0 (no continuous "
                              "counterpart); lower the order")
        if p.imag > 0:
            s_cplx.append(complex(np.log(p) / Ts))
        elif p.real > 0:
            s_real.append(math.log(p.real) / Ts)
        else:
            notes.append(f"discrete pole {p.real:.4g} on the negative real axis mapped to "
                         f"the real continuous pole ln|z|/Ts")
            s_real.append(math.log(abs(p.real)) / Ts)
    s_r = np.array(s_real + fx_r, dtype=complex)
    s_c = np.array(s_cplx + fx_c, dtype=complex)
    roots = np.concatenate([np.zeros(n_int, dtype=complex), s_r, s_c,
                            np.conj(s_c)])
    den = np.real(np.poly(roots)) if roots.size else np.array([1.0])
    nz = np.abs(roots[np.abs(roots) > 0])
    wn = float(np.exp(np.mean(np.log(nz)))) if nz.size else \
        2 * math.pi * math.sqrt(float(data.f[0] * data.f[-1]))
    # (c) numerator by exact-ZOH linear least squares
    num, _ = _zoh_numerator_fit(x, H, w, den, order - rd if rd else order - 1, rd == 0,
                                Ts, wn)
    num = np.trim_zeros(num, "f")
    if num.size == 0:
        raise DesignError("the fitted numerator is identically zero (no signal?)")
    model = PlantModel(name=name, Ts=Ts, delay_samples=delay_samples, num=tuple(num),
                       den=tuple(den), input_unit=input_unit, output_units=(output_unit,),
                       description=f"identified: order {order}, {n_int} integrator(s), "
                                   f"{n_fixed - n_int} other fixed pole(s), "
                                   f"relative degree {rd}, {data.method}, "
                                   f"{data.f[0]:.3g}-{data.f[-1]:.3g} Hz")
    zeros = tuple(complex(z) for z in (np.roots(num) if num.size > 1 else []))
    rel_err = fit_error(model, data, io_delay_samples=io_d)
    res, anti = _modes(list(roots), max_zeta), _modes(list(zeros), max_zeta)
    res_k, anti_k = _uncancelled(res, anti), _uncancelled(anti, res)
    for m in [m for m in res if m not in res_k] + [m for m in anti if m not in anti_k]:
        notes.append(f"pole/zero pair at {m.f_hz:.4g} Hz nearly cancels (surplus order?): "
                     "not reported as a mode")
    return ModelFit(model=model, poles=tuple(complex(r) for r in roots), zeros=zeros,
                    poles_z=tuple(complex(np.exp(r * Ts)) for r in roots),
                    resonances=res_k, antiresonances=anti_k, fit_error=rel_err,
                    n_iter=it, converged=conv, weighting=weighting, io_delay_samples=io_d,
                    notes=tuple(notes))
