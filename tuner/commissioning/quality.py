"""The model-quality gate of identification: is an identified model good enough to
design on?

Pure: an FRF estimate and its fit in, a verdict out. Rationale: ``docs/autotune.md``.

* fit error (coherence-weighted relative RMS, :func:`tuner.design.ident.fit_error`)
  against ``max_fit_error``;
* coherence over the band used: the coherent band is the widest band from the lowest
  line whose median coherence reaches ``min_coherence`` (above it the response sinks
  into the feedback noise: a plant falls off as 1/f^2, the noise does not); it must span
  at least ``min_band_ratio`` (a decade), and the lines above it carry their low
  coherence into the coherence-weighted fit and nothing else. The loop margins measured
  with the new set on the drive then check what the model says beyond the band;
* per-mode confidence: for each resonance and anti-resonance of the fit, the mean
  coherence and the fit error of the lines within +/-20 % of its frequency; a mode
  below ``min_mode_confidence`` is named;
* right-half-plane zeros and poles: each is mirrored into the left half plane; when the
  mirrored model fits the data as well (fit error within ``rhp_support`` relative), the
  data do not support the non-minimum-phase root and the model is refused.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from protocol.errors import ConfigError
from protocol.plant import PlantModel
from tuner.design.ident import FrfEstimate, ModelFit, fit_error, model_frf

MODE_BAND = 0.2          # +/- fraction of a mode's frequency its confidence is read on


@dataclass(frozen=True)
class QualityThresholds:
    """When an identified model is refused.

    Attributes
    ----------
    max_fit_error : float
        Coherence-weighted relative RMS fit error, (0, 10].
    min_coherence : float
        Median coherence over the coherent band, [0, 1].
    min_band_ratio : float
        The coherent band spans at least this ratio of frequencies, [1, 1000].
    min_mode_confidence : float
        Confidence of each lightly damped mode, [0, 1].
    rhp_support : float
        A right-half-plane root is supported when mirroring it raises the fit error by
        more than this fraction, [0, 10].
    """

    max_fit_error: float = 0.3
    min_coherence: float = 0.7
    min_band_ratio: float = 10.0
    min_mode_confidence: float = 0.5
    rhp_support: float = 0.1

    def __post_init__(self) -> None:
        for name, lo, hi, lo_open in (("max_fit_error", 0.0, 10.0, True),
                                      ("min_coherence", 0.0, 1.0, False),
                                      ("min_band_ratio", 1.0, 1000.0, False),
                                      ("min_mode_confidence", 0.0, 1.0, False),
                                      ("rhp_support", 0.0, 10.0, False)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and \
                math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                raise ConfigError(f"model quality {name} (={v!r}) must be in "
                                  f"{'(' if lo_open else '['}{lo:g}, {hi:g}]")

    def to_dict(self) -> dict[str, float]:
        return {"max_fit_error": self.max_fit_error, "min_coherence": self.min_coherence,
                "min_band_ratio": self.min_band_ratio,
                "min_mode_confidence": self.min_mode_confidence,
                "rhp_support": self.rhp_support}


@dataclass(frozen=True)
class ModelQuality:
    """The gate's verdict on one identified model.

    Attributes
    ----------
    passed : bool
    fit_error : float
    coherence_median, coherence_min : float
        Over the coherent band (the whole band when there is none).
    band_hz : (float, float)
        The coherent band (the measured band when there is none).
    measured_band_hz : (float, float)
        The lines of the estimate.
    modes : list of dict
        ``kind`` (resonance / anti-resonance), ``f_hz``, ``zeta``, ``coherence``,
        ``local_error``, ``confidence``.
    rhp : list of dict
        Right-half-plane roots: ``kind`` (zero / pole), ``s`` [re, im], ``mirrored_fit_error``,
        ``supported``.
    reasons : list of str
        Why it was refused (empty when passed).
    """

    passed: bool
    fit_error: float
    coherence_median: float
    coherence_min: float
    band_hz: tuple[float, float]
    measured_band_hz: tuple[float, float] = (math.nan, math.nan)
    modes: list[dict[str, Any]] = field(default_factory=list)
    rhp: list[dict[str, Any]] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "fit_error": self.fit_error,
                "coherence_median": self.coherence_median,
                "coherence_min": self.coherence_min, "band_hz": list(self.band_hz),
                "measured_band_hz": list(self.measured_band_hz),
                "modes": list(self.modes), "rhp": list(self.rhp),
                "reasons": list(self.reasons)}


def _with_roots(model: PlantModel, zeros: np.ndarray, poles: np.ndarray) -> PlantModel:
    """``model`` with its zeros / poles replaced, the DC (or high-frequency) gain kept."""
    num, den = model.tf(0)
    num = np.trim_zeros(np.asarray(num, float), "f")
    den = np.trim_zeros(np.asarray(den, float), "f")
    nn = np.real(np.poly(zeros)) if zeros.size else np.ones(1)
    dd = np.real(np.poly(poles)) if poles.size else np.ones(1)
    nn = nn * (num[0] / nn[0])
    dd = dd * (den[0] / dd[0])
    return PlantModel(name=model.name, Ts=model.Ts, delay_samples=model.delay_samples,
                      num=tuple(float(x) for x in nn), den=tuple(float(x) for x in dd),
                      input_unit=model.input_unit, output_units=model.output_units[:1],
                      output_names=model.output_names[:1])


def _mirror(r: np.ndarray, i: int) -> np.ndarray:
    """Roots ``r`` with root ``i`` (and its conjugate) mirrored into the LHP."""
    out = r.copy()
    z = out[i]
    out[i] = complex(-abs(z.real), z.imag)
    if abs(z.imag) > 0:
        j = int(np.argmin(np.abs(out - np.conj(z))))
        if j != i:
            out[j] = np.conj(out[i])
    return out


def coherent_band(coherence: np.ndarray, min_coherence: float) -> int:
    """The number of lines (from the lowest) of the widest band whose median coherence
    is at least ``min_coherence`` (0: not even the lowest line). The median reaches the
    threshold exactly when at least half of the band's lines do."""
    g = np.asarray(coherence, float)
    if g.size == 0:
        return 0
    frac = np.cumsum(g >= min_coherence) / np.arange(1, g.size + 1)
    ok = np.nonzero(frac >= 0.5)[0]
    k = int(ok[-1]) + 1 if ok.size else 0
    while k and float(np.median(g[:k])) < min_coherence:   # an even count's middle pair
        k -= 1
    return k


def model_quality(fit: ModelFit, frf: FrfEstimate, th: QualityThresholds) -> ModelQuality:
    """The gate (module docstring) on ``fit`` of the estimate ``frf``."""
    model = fit.model
    io = fit.io_delay_samples
    g = frf.coherence
    reasons: list[str] = []
    order = np.argsort(frf.f)
    fs, gs = frf.f[order], g[order]
    k = coherent_band(gs, th.min_coherence)
    inband = replace(frf, f=fs[:k], H=frf.H[order][:k], coherence=gs[:k]) if k else frf
    err = fit_error(model, inband, io_delay_samples=io)
    if not math.isfinite(err) or err > th.max_fit_error:
        reasons.append(f"fit error {err:.3g} > {th.max_fit_error:g}")
    band = gs[:k] if k else gs
    cmed, cmin = float(np.median(band)), float(np.min(band))
    f_lo, f_hi = (float(fs[0]), float(fs[k - 1])) if k else (float(fs[0]), float(fs[-1]))
    if not k:
        reasons.append(f"median coherence {float(np.median(gs)):.3f} < "
                       f"{th.min_coherence:g} over every band from {fs[0]:.3g} Hz")
    elif f_hi < th.min_band_ratio * f_lo:
        reasons.append(f"the coherent band {f_lo:.3g}-{f_hi:.4g} Hz (median coherence >= "
                       f"{th.min_coherence:g}) spans less than {th.min_band_ratio:g} x: "
                       "the response sinks into the noise")
    Hm = model_frf(model, frf.f, io_delay_samples=io)
    rel = np.abs(Hm - frf.H) / np.maximum(np.abs(frf.H), 1e-300)
    modes = []
    for kind, ms in (("resonance", fit.resonances), ("anti-resonance", fit.antiresonances)):
        for m in ms:
            near = np.abs(frf.f - m.f_hz) <= MODE_BAND * m.f_hz
            if not np.any(near):
                conf, coh, loc = 0.0, 0.0, math.inf
            else:
                coh = float(np.mean(g[near]))
                loc = float(np.sqrt(np.mean(rel[near] ** 2)))
                conf = coh * max(0.0, 1.0 - min(loc, 1.0))
            modes.append({"kind": kind, "f_hz": m.f_hz, "zeta": m.zeta, "coherence": coh,
                          "local_error": loc, "confidence": conf})
            if conf < th.min_mode_confidence:
                reasons.append(f"{kind} {m.f_hz:.4g} Hz (zeta {m.zeta:.3g}) has confidence "
                               f"{conf:.2f} < {th.min_mode_confidence:g} (coherence "
                               f"{coh:.2f}, local error {loc:.2g})")
    zeros = np.asarray(fit.zeros, complex)
    poles = np.asarray(fit.poles, complex)
    rhp = []
    for kind, roots in (("zero", zeros), ("pole", poles)):
        for i, r in enumerate(roots):
            if r.real <= 0 or r.imag < 0:
                continue
            mz = _mirror(zeros, i) if kind == "zero" else zeros
            mp = _mirror(poles, i) if kind == "pole" else poles
            try:
                e2 = fit_error(_with_roots(model, mz, mp), inband, io_delay_samples=io)
            except ConfigError:
                e2 = math.inf
            supported = bool(e2 > err * (1.0 + th.rhp_support))
            zeta = -r.real / abs(r)
            rhp.append({"kind": kind, "s": [r.real, r.imag], "f_hz": abs(r) / (2 * math.pi),
                        "zeta": zeta, "mirrored_fit_error": e2, "supported": supported})
            if not supported:
                reasons.append(f"right-half-plane {kind} at {abs(r) / (2 * math.pi):.4g} Hz "
                               f"(zeta {zeta:.3g}) is not supported by the data (mirrored "
                               f"into the left half plane it fits as well: {e2:.3g} vs "
                               f"{err:.3g})")
    return ModelQuality(passed=not reasons, fit_error=err, coherence_median=cmed,
                        coherence_min=cmin, band_hz=(f_lo, f_hi),
                        measured_band_hz=(float(fs[0]), float(fs[-1])), modes=modes,
                        rhp=rhp, reasons=reasons)
