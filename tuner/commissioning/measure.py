"""What verification measures on the drive, beyond one move: the noise floor at
standstill, whether the axis is at rest, the noise tolerance of the move figures, and
the loop margins from a closed-loop excitation record.

Pure: arrays in, figures out (no bus, no clock). Rationale: ``docs/autotune.md``.

* :func:`noise_floor` -- RMS position noise (from the first differences, so that a slow
  drift does not count) and the encoder step (the spacing of the quantised levels).
* :func:`rest_check` -- at rest over a window: the fitted velocity and the following
  error below limits derived from the noise floor.
* :meth:`NoiseFloor.tolerance` -- the reading a 3 sigma excursion gives: 3 sigma rounded
  up to the next encoder step, at least one step.
* :func:`loop_frf` / :func:`frf_margins` -- the open loop L = C_y * (y / command) and the
  sensitivity S = command / excitation of the loop with the excitation injected at the
  controller output, and GM / PM / Ms / delay margin read from the measured lines.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from protocol.errors import ConfigError
from tuner.design import analysis as an
from tuner.design.constrained import MarginConstraints


# ----------------------------------------------------------------------------- noise
@dataclass(frozen=True)
class NoiseFloor:
    """The feedback at standstill.

    Attributes
    ----------
    sigma : float
        RMS position noise [output unit] (quantisation included).
    step : float
        Encoder step [output unit] (0: no quantisation seen).
    samples : int
        Samples it was measured on.
    """

    sigma: float
    step: float
    samples: int

    def tolerance(self) -> float:
        """The largest reading a 3 sigma excursion of the noise gives: 3 sigma rounded up
        to the next encoder step, at least one step [output unit]."""
        t = 3.0 * self.sigma
        if self.step > 0:
            t = max(self.step, math.ceil(t / self.step - 1e-9) * self.step)
        return t

    def min_amplitude(self, factor: float = 100.0) -> float:
        """The smallest move whose figures the noise does not dominate:
        ``factor`` x max(sigma, step) [output unit]."""
        return factor * max(self.sigma, self.step)

    def min_distance(self, max_overshoot_pct: float) -> float:
        """The verify move's distance: :meth:`min_amplitude`, and far enough that the
        noise tolerance of its overshoot reading is at most half of
        ``max_overshoot_pct`` (a zero limit adds nothing: no distance meets it)
        [output unit]. Rationale: docs/autotune.md."""
        need = self.min_amplitude()
        if max_overshoot_pct > 0:
            need = max(need, 2.0 * 100.0 * self.tolerance() / max_overshoot_pct)
        return need

    def to_dict(self) -> dict[str, float]:
        return {"sigma": self.sigma, "step": self.step, "samples": self.samples,
                "tolerance": self.tolerance(), "min_amplitude": self.min_amplitude()}


def noise_floor(y: Any) -> NoiseFloor:
    """The noise floor of a standstill record ``y`` (the axis held by the loop).

    sigma = std(diff(y)) / sqrt(2) (white noise; a slow drift or a decaying transient
    adds little to the first differences); the encoder step is the median spacing of
    the distinct levels when the record holds few of them (at most a quarter of its
    samples), else 0.
    """
    y = np.asarray(y, float).ravel()
    if y.size < 16 or not np.all(np.isfinite(y)):
        raise ConfigError(f"noise floor needs >= 16 finite samples (got {y.size})")
    d = np.diff(y)
    sigma = float(np.std(d) / math.sqrt(2.0))
    levels = np.unique(y)
    step = 0.0
    if 1 < levels.size <= y.size // 4:
        gaps = np.diff(levels)
        scale = max(float(np.max(np.abs(levels))), 1e-300)
        gaps = gaps[gaps > 1e-9 * scale]
        if gaps.size:
            step = float(np.median(gaps))
    return NoiseFloor(sigma=sigma, step=step, samples=int(y.size))


# ----------------------------------------------------------------------------- rest
@dataclass(frozen=True)
class RestCheck:
    """One window judged at rest or not.

    Attributes
    ----------
    at_rest : bool
    velocity, velocity_limit : float
        Least-squares slope of y over the window and its limit [unit/s].
    error, error_limit : float
        Mean following error r - y and its limit [unit].
    ripple, ripple_limit : float
        RMS of y about its fitted line and its limit [unit] (a residual oscillation
        has no slope but a ripple).
    """

    at_rest: bool
    velocity: float
    velocity_limit: float
    error: float
    error_limit: float
    ripple: float
    ripple_limit: float

    def text(self) -> str:
        return (f"velocity {self.velocity:.3g} (limit {self.velocity_limit:.3g}) unit/s, "
                f"following error {self.error:.3g} (limit {self.error_limit:.3g}), ripple "
                f"{self.ripple:.3g} (limit {self.ripple_limit:.3g})")


def rest_check(y: Any, r: Any, Ts: float, floor: NoiseFloor, scale: float,
               rel_floor: float = 1e-4) -> RestCheck:
    """Is the axis at rest over the window ``y`` (reference ``r``)?

    Limits from the noise floor: velocity 3 standard deviations of the slope estimate
    of white noise sigma_q over the window plus one encoder step per window; following
    error the noise tolerance; ripple 2 sigma_q. ``scale`` x ``rel_floor`` is the floor
    of every limit (a noise-free emulator still settles: ``scale`` is the move
    distance).
    """
    y = np.asarray(y, float).ravel()
    r = np.asarray(r, float).ravel()
    n = y.size
    if n < 8 or r.size != n:
        raise ConfigError(f"rest window needs >= 8 samples of y and r (got {n}, {r.size})")
    t = np.arange(n) * Ts
    A = np.column_stack((t - t.mean(), np.ones(n)))
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    slope = float(coef[0])
    ripple = float(np.sqrt(np.mean((y - A @ coef) ** 2)))
    e = float(np.mean(r - y))
    base = abs(scale) * rel_floor
    sq = max(math.hypot(floor.sigma, floor.step / math.sqrt(12.0)), base)
    T = n * Ts
    s_slope = sq * math.sqrt(12.0 / (n * (n * n - 1.0))) / Ts
    v_lim = 3.0 * s_slope + floor.step / T + base / T
    e_lim = max(floor.tolerance(), base)
    r_lim = 2.0 * sq
    ok = abs(slope) <= v_lim and abs(e) <= e_lim and ripple <= r_lim
    return RestCheck(ok, slope, v_lim, e, e_lim, ripple, r_lim)


# ----------------------------------------------------------------------------- margins
@dataclass(frozen=True)
class FrfMargins:
    """Margins read from a loop frequency response on discrete lines.

    Attributes
    ----------
    gain_margin_db, phase_margin_deg, ms, delay_margin_samples : float
        As :class:`tuner.design.robustness.Robustness` (inf: no crossover in the band).
    gain_crossover_hz, phase_crossover_hz, ms_hz : float
    band_hz : (float, float)
        The lines' range.
    lines : int
    """

    gain_margin_db: float
    phase_margin_deg: float
    ms: float
    delay_margin_samples: float
    gain_crossover_hz: float
    phase_crossover_hz: float
    ms_hz: float
    band_hz: tuple[float, float]
    lines: int

    def to_dict(self) -> dict[str, Any]:
        return {"gain_margin_db": self.gain_margin_db,
                "phase_margin_deg": self.phase_margin_deg, "ms": self.ms,
                "delay_margin_samples": self.delay_margin_samples,
                "gain_crossover_hz": self.gain_crossover_hz,
                "phase_crossover_hz": self.phase_crossover_hz, "ms_hz": self.ms_hz,
                "band_hz": list(self.band_hz), "lines": self.lines}


def frf_margins(f: Any, L: Any, Ts: float) -> FrfMargins:
    """GM, PM, Ms and the delay margin of the open loop ``L`` on the lines ``f`` [Hz].

    Crossings are interpolated between neighbouring lines (|L| in log-log for the gain
    crossover, the imaginary part of L for the crossing of the negative real axis);
    the most critical one of each kind is reported, the delay margin is the smallest
    PM_i / (w_i Ts) over the gain crossovers.
    """
    f = np.asarray(f, float).ravel()
    L = np.asarray(L, complex).ravel()
    if f.size < 2 or L.shape != f.shape:
        raise ConfigError(f"frf_margins needs >= 2 lines of f and L (got {f.size})")
    S = 1.0 / (1.0 + L)
    i_ms = int(np.argmax(np.abs(S)))
    mag = np.abs(L)
    lm = np.log(np.maximum(mag, 1e-300))
    pm, dm, f_gc = math.inf, math.inf, math.nan
    for i in np.nonzero(np.diff(np.sign(lm)) != 0)[0]:
        a = lm[i] / (lm[i] - lm[i + 1])
        fc = math.exp(math.log(f[i]) + a * (math.log(f[i + 1]) - math.log(f[i])))
        Lc = L[i] + a * (L[i + 1] - L[i])
        p = 180.0 - abs(math.degrees(np.angle(Lc)))      # distance of angle(L) to -180
        d = math.radians(p) / (2 * math.pi * fc * Ts)
        if p < pm:
            pm, f_gc = p, fc
        dm = min(dm, d)
    gm, f_pc = math.inf, math.nan
    im = L.imag
    for i in np.nonzero(np.diff(np.sign(im)) != 0)[0]:
        if im[i] == im[i + 1]:
            continue
        a = im[i] / (im[i] - im[i + 1])
        re = L[i].real + a * (L[i + 1].real - L[i].real)
        if re >= 0:
            continue
        g = -20.0 * math.log10(-re)
        if abs(g) < abs(gm):
            gm = g
            f_pc = math.exp(math.log(f[i]) + a * (math.log(f[i + 1]) - math.log(f[i])))
    return FrfMargins(gain_margin_db=gm, phase_margin_deg=pm, ms=float(np.abs(S[i_ms])),
                      delay_margin_samples=dm, gain_crossover_hz=f_gc,
                      phase_crossover_hz=f_pc, ms_hz=float(f[i_ms]),
                      band_hz=(float(f[0]), float(f[-1])), lines=int(f.size))


def controller_response(ctrl: an.DiscreteController, f: Any, Ts: float) -> np.ndarray:
    """The feedback part C_y(z) = num_y / den of ``ctrl`` on the lines ``f`` [Hz]."""
    z = np.exp(2j * np.pi * np.asarray(f, float) * Ts)
    return np.polyval(ctrl.num_y, z) / np.polyval(ctrl.den, z)


@dataclass(frozen=True)
class MarginTolerance:
    """How far measured margins may fall short of the constraints and still pass (the
    estimate's own scatter, and lines that straddle a peak).

    Attributes
    ----------
    gm_db : float
        Gain margin [dB] below ``min_gm_db``.
    pm_deg : float
        Phase margin [deg] below ``min_pm_deg``.
    ms_rel : float
        Ms above ``max_ms`` by this fraction.
    delay_rel : float
        Delay margin below ``min_delay_margin`` by this fraction.
    """

    gm_db: float = 1.5
    pm_deg: float = 5.0
    ms_rel: float = 0.1
    delay_rel: float = 0.2

    def __post_init__(self) -> None:
        for name in ("gm_db", "pm_deg", "ms_rel", "delay_rel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"margin tolerance {name} (={v!r}) must be a finite "
                                  "number >= 0")

    def to_dict(self) -> dict[str, float]:
        return {"gm_db": self.gm_db, "pm_deg": self.pm_deg, "ms_rel": self.ms_rel,
                "delay_rel": self.delay_rel}


def margin_violations(m: FrfMargins, c: MarginConstraints, tol: MarginTolerance
                      ) -> list[tuple[str, float, float, bool, str]]:
    """Each constraint as (name, measured, limit with the tolerance, whether the limit
    is an upper one, line); the caller turns them into checks (passed when measured is
    on the right side of limit: below an upper limit, else above)."""
    out = []
    gm_lim = c.min_gm_db - tol.gm_db
    out.append(("measured_gm", abs(m.gain_margin_db), gm_lim, False,
                f"measured gain margin {m.gain_margin_db:.2f} dB (constraint "
                f"{c.min_gm_db:g} dB, tolerance {tol.gm_db:g} dB)"))
    pm_lim = c.min_pm_deg - tol.pm_deg
    out.append(("measured_pm", m.phase_margin_deg, pm_lim, False,
                f"measured phase margin {m.phase_margin_deg:.1f} deg (constraint "
                f"{c.min_pm_deg:g} deg, tolerance {tol.pm_deg:g} deg)"))
    out.append(("measured_ms", m.ms, c.max_ms * (1 + tol.ms_rel), True,
                f"measured Ms {m.ms:.3f} (constraint {c.max_ms:g}, tolerance "
                f"{tol.ms_rel * 100:g} %)"))
    out.append(("measured_delay_margin", m.delay_margin_samples,
                c.min_delay_margin * (1 - tol.delay_rel), False,
                f"measured delay margin {m.delay_margin_samples:.2f} samples (constraint "
                f"{c.min_delay_margin:g}, tolerance {tol.delay_rel * 100:g} %)"))
    return out


def margins_side_by_side(predicted: Mapping[str, Any], measured: FrfMargins,
                         on_lines: FrfMargins) -> dict[str, Any]:
    """The report's table: predicted (model, full grid), predicted on the measured lines,
    measured."""
    keys = ("gain_margin_db", "phase_margin_deg", "ms", "delay_margin_samples")
    return {"predicted": {k: predicted.get(k) for k in keys},
            "predicted_on_lines": {k: getattr(on_lines, k) for k in keys},
            "measured": measured.to_dict()}
