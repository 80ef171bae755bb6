"""Pure parts of the ``pfc-sac`` commissioning method (Tanemura & Chida; docs/design-notes.md).

Pure: no bus, no clock. :mod:`tuner.master.commission` calls these between its I/O
steps.

* :func:`design_pfc_sac` -- the PFC by the descriptor method (Sec. 4.2) on the model's
  transfer function with the paper's Gr (Eq. 44) and initial PFC (Eq. 45) as defaults,
  refused unless converged with the ASPR certificate; then the SAC set (Eqs. 49-52)
  around it with the reference scale that puts y_p on the command (the steady-state
  offset of docs/design-notes.md).
* :func:`predict_pfc_sac` -- what the design predicts for the square wave: y_p settles
  on ``ref_scale Gm(0) Gp(0)/Ga(0)`` times the command (1 with compensation).
* :func:`zero_antiresonance` -- the lightly damped zero pair's |s| of a model;
  :func:`vibration_band` -- the frequency where a recorded u_p actually vibrates, near it
  (the drive's plant may differ from the declared model: P1 vibrates at 7.56 rad/s, the
  declared P2 has its anti-resonance at 11.74 rad/s).
* :func:`square_wave` / :func:`square_metrics` / :func:`sac_verdict` -- the Sec. 5.4
  square wave, its vibratory input (band-passed u_p RMS) and steady-state errors of
  theta_1, and the pass/fail checks; :func:`square_run` -- a recorded run with its
  figures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from protocol.errors import ConfigError, DesignError, require_positive
from protocol.plant import PlantModel
from protocol.schemas import VerifyThresholds
from tuner.design.pfc import PFCDesigner, paper_desired_model, paper_initial_pfc
from tuner.design.sac_design import (offset_ref_scale, paper_reference_model,
                                     sac_parameter_set, vibratory_rms)
from tuner.commissioning.checks import Check, vibration_ratio_check
from tuner.commissioning.design import Design

TF = tuple[Sequence[float], Sequence[float]]

__all__ = ["zero_antiresonance", "vibration_band", "design_pfc_sac", "predict_pfc_sac",
           "square_wave", "SquareMetrics", "square_metrics", "SquareRun", "square_run",
           "sac_verdict", "check_sac_override"]


def zero_antiresonance(model: PlantModel, output: int = 0) -> float:
    """Anti-resonance [rad/s] of ``model`` seen at ``output``: |s| of its least damped
    complex zero pair (the paddle's ``J2 s^2 + D2 s + K`` factor: sqrt(K/J2)).

    Raises
    ------
    DesignError
        The transfer function has no complex zero pair.
    """
    num, _ = model.tf(output)
    num = np.trim_zeros(np.asarray(num, float), "f")
    z = np.roots(num) if num.size > 1 else np.zeros(0, complex)
    z = z[z.imag > 0]
    if z.size == 0:
        raise DesignError(f"model {model.name!r} has no complex zero pair (no "
                          "anti-resonance to band-pass the vibratory input around)")
    zeta = -z.real / np.abs(z)
    return float(np.abs(z[int(np.argmin(zeta))]))


def vibration_band(u_p: np.ndarray, Ts: float, w_model: float,
                   span: tuple[float, float] = (0.5, 2.0)) -> float:
    """Frequency [rad/s] of the largest Welch power-spectral-density peak of ``u_p``
    (mean removed) within ``[span[0] w_model, span[1] w_model]``.

    Used on the baseline run: the vibratory input is band-passed where the plant on the
    drive vibrates, searched around the model's anti-resonance ``w_model``.

    Raises
    ------
    ConfigError
        Bad span, or the record is too short to resolve the search range.
    """
    from scipy import signal

    lo, hi = span
    if not (0 < lo < 1 < hi and math.isfinite(hi)):
        raise ConfigError(f"span (={span!r}) must satisfy 0 < lo < 1 < hi")
    u = np.asarray(u_p, float)
    u = u - np.mean(u)
    nper = int(min(u.size, 4096))
    if nper < 64 or hi * w_model >= math.pi / Ts:
        raise ConfigError(f"u_p record of {u.size} samples at Ts = {Ts:g} s cannot resolve "
                          f"{lo * w_model:.4g}-{hi * w_model:.4g} rad/s")
    f, P = signal.welch(u, fs=1.0 / Ts, nperseg=nper)
    w = 2.0 * math.pi * f
    m = (w >= lo * w_model) & (w <= hi * w_model)
    if not np.any(m):
        raise ConfigError(f"no spectral line of the u_p record in {lo * w_model:.4g}-"
                          f"{hi * w_model:.4g} rad/s (record too short)")
    return float(w[m][int(np.argmax(P[m]))])


def check_sac_override(params: Mapping[str, float]) -> dict[str, float]:
    """An expert SAC set (``CommissionOptions.params``) as floats, every value finite.

    Raises
    ------
    DesignError
        A value is not a finite number.
    """
    out: dict[str, float] = {}
    for k, v in params.items():
        try:
            f = float(v)
        except (TypeError, ValueError) as err:
            raise DesignError(f"SAC parameter {k} (={v!r}) is not a number") from err
        if not math.isfinite(f):
            raise DesignError(f"SAC parameter {k} (={v!r}) must be finite")
        out[k] = f
    return out


def design_pfc_sac(model: PlantModel, gr: TF | None = None, gf0: TF | None = None,
                   compensate_offset: bool = True) -> Design:
    """PFC (descriptor method) + SAC set for ``model`` (the PD-closed paddle, output 0 =
    theta_1).

    Parameters
    ----------
    model : PlantModel
        Plant Gp seen by SAC (u_p -> theta_1), relative degree >= 1.
    gr : (num, den), optional
        Desired model Gr (default Eq. 44).
    gf0 : (num, den), optional
        Initial PFC (default Eq. 45, b = 20); its denominator is the weight d(s).
    compensate_offset : bool
        Scale the reference so that y_p settles on the command (else ref_scale = 1 and
        y_p settles at Gp(0)/Ga(0) of it).

    Returns
    -------
    Design
        ``params`` the flat SAC set (Gm, Gammas, sigmas, k_I(0), Gf, ref_scale);
        ``poles`` the PFC's poles, ``zeros`` the zeros of Ga = Gp + Gf (s-plane).

    Raises
    ------
    DesignError
        Initial PFC refused, solver failure, status not ``converged`` or the ASPR
        certificate does not hold.
    """
    gp_num, gp_den = model.tf(0)
    gr_num, gr_den = gr if gr is not None else paper_desired_model()
    f0_num, f0_den = gf0 if gf0 is not None else paper_initial_pfc()
    res = PFCDesigner("descriptor").design(gp_num, gp_den, gr_num, gr_den, f0_num, f0_den)
    cert = res.certificate
    if res.status != "converged":
        raise DesignError(f"PFC design did not converge (status {res.status!r}"
                          f"{': ' + res.message if res.message else ''}); no SAC set")
    if not cert.holds:
        raise DesignError("PFC design: the ASPR certificate does not hold (relative degree "
                          f"{cert.relative_degree}, max Re zero of Ga {cert.max_zero_real:.4g},"
                          f" max Re pole of Gf {cert.max_pole_real:.4g}, leading coefficient "
                          f"{cert.leading_coefficient:.4g}); no SAC set")
    gm_num, gm_den = paper_reference_model()
    gm_dc = float(gm_num[-1] / gm_den[-1])
    ref_scale = offset_ref_scale(gp_num, gp_den, res.num, res.den, gm_dc) \
        if compensate_offset else 1.0
    params = sac_parameter_set(res.num, res.den, gm=(gm_num, gm_den), ref_scale=ref_scale)
    info: dict[str, Any] = {
        "pfc_num": list(res.num), "pfc_den": list(res.den), "pfc_status": res.status,
        "pfc_iterations": res.iterations, "pfc_J": res.J, "pfc_seconds": res.seconds,
        "fit_percent": res.fit_percent, "offset_ratio": res.offset_ratio,
        "ref_scale": ref_scale, "offset_compensated": bool(compensate_offset),
        "aspr_holds": bool(cert.holds), "ga_max_zero_real": cert.max_zero_real,
        "gf_max_pole_real": cert.max_pole_real,
        "ga_leading_coefficient": cert.leading_coefficient,
        "gr_num": [float(v) for v in gr_num], "gr_den": [float(v) for v in gr_den]}
    return Design("pfc-sac", "sac", params, info,
                  np.asarray(cert.gf_poles, complex), np.asarray(cert.ga_zeros, complex))


def predict_pfc_sac(model: PlantModel, params: Mapping[str, float]) -> dict[str, float]:
    """Predicted steady state of the SAC loop on ``model``: SAC drives e_a -> 0, so
    y_p -> Gp(0)/Ga(0) y_m and y_m -> Gm(0) ref_scale r (docs/design-notes.md).

    Returns
    -------
    dict
        ``steady_state_ratio`` y_p/r [-], ``offset_ratio`` Gp(0)/Ga(0) [-],
        ``ref_scale`` [-], ``gm_dc`` Gm(0) [-].
    """
    from tuner.design.pfc import steady_state_offset

    try:
        n = sum(1 for k in params if k.startswith("Gf_a"))
        m = sum(1 for k in params if k.startswith("Gm_a"))
        gf_den = [1.0] + [float(params[f"Gf_a{i}"]) for i in reversed(range(n))]
        gf_num = [float(params[f"Gf_b{i}"]) for i in reversed(range(n))]
        gm_dc = float(params["Gm_b0"]) / float(params["Gm_a0"]) if m else 1.0
        ref_scale = float(params.get("ref_scale", 1.0))
    except (KeyError, ZeroDivisionError) as err:
        raise DesignError(f"SAC set without the Gf/Gm coefficients ({err})") from err
    gp_num, gp_den = model.tf(0)
    ratio = steady_state_offset(gp_num, gp_den, gf_num, gf_den)
    return {"steady_state_ratio": ref_scale * gm_dc * ratio, "offset_ratio": ratio,
            "ref_scale": ref_scale, "gm_dc": gm_dc}


def square_wave(amplitude: float, n_half: int) -> tuple[float, ...]:
    """Commands of the Sec. 5.4 square wave: +A, -A, +A, ... (``n_half`` entries)."""
    require_positive("square-wave amplitude", amplitude)
    if isinstance(n_half, bool) or not isinstance(n_half, int) or not 1 <= n_half <= 100:
        raise ConfigError(f"half periods (={n_half!r}) must be an integer in [1, 100]")
    return tuple(amplitude * (-1.0) ** k for k in range(n_half))


@dataclass(frozen=True)
class SquareMetrics:
    """Figures of one square-wave run (measured on the drive).

    Attributes
    ----------
    vibratory_rms : float
        RMS of u_p band-passed +/-20 % around ``w_band`` [input unit].
    w_band : float
        Band centre: the model's anti-resonance [rad/s].
    steady_state_errors : tuple of float
        |mean(theta_1) - command| / amplitude over the last ``window_s`` of each half
        period [-].
    max_steady_state_error : float
    window_s : float
        Averaging window at the end of each half period [s].
    """

    vibratory_rms: float
    w_band: float
    steady_state_errors: tuple[float, ...]
    max_steady_state_error: float
    window_s: float


def square_metrics(Ts_rec: float, theta_1: np.ndarray, u_p: np.ndarray,
                   commands: Sequence[float], half_period_s: float, w_band: float,
                   window_s: float = 0.5) -> SquareMetrics:
    """Metrics of a recorded square-wave run (sample 0 = the first command's start).

    Raises
    ------
    ConfigError
        The record is shorter than the square wave, or a signal is not finite.
    """
    th = np.asarray(theta_1, float)
    up = np.asarray(u_p, float)
    per = int(round(half_period_s / Ts_rec))
    win = max(1, int(round(window_s / Ts_rec)))
    if per < 2 * win or th.size < per * len(commands) or up.size != th.size:
        raise ConfigError(f"square-wave record of {th.size} samples does not cover "
                          f"{len(commands)} half periods of {per} samples (window {win})")
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(up))):
        raise ConfigError("recorded theta_1 / u_p contain non-finite values")
    amp = max(abs(c) for c in commands)
    errs = tuple(float(abs(np.mean(th[(k + 1) * per - win:(k + 1) * per]) - c) / amp)
                 for k, c in enumerate(commands))
    vib = vibratory_rms(up[:per * len(commands)], Ts_rec, w_band)
    return SquareMetrics(vib, float(w_band), errs, max(errs), float(window_s))


@dataclass(frozen=True, eq=False)
class SquareRun:
    """A PFC/SAC square-wave run on the drive (CSP, lockstep SYNC) and its figures.

    Attributes
    ----------
    label : str
        ``before`` (previous set) or ``after`` (new set).
    t : numpy.ndarray
        Time from the first command [s] (recorder samples, decimated).
    r : numpy.ndarray
        Commanded position [unit] at each sample (what was written to 0x607A).
    u_p, theta_1 : numpy.ndarray
        Recorded SAC output (ahead of the minor PD loop) [input unit] and paddle angle
        [unit].
    commands : tuple of float
        The square wave's levels [unit].
    metrics : SquareMetrics
    """

    label: str
    t: np.ndarray
    r: np.ndarray
    u_p: np.ndarray
    theta_1: np.ndarray
    commands: tuple[float, ...]
    metrics: SquareMetrics


def square_run(label: str, Ts_rec: float, u_p: np.ndarray, theta_1: np.ndarray,
               commands: Sequence[float], per: int, half_period_s: float,
               w_band: float) -> SquareRun:
    """A recorded square wave (``per`` recorder samples of ``Ts_rec`` per half period,
    from the first command) with its figures around ``w_band``."""
    t = np.arange(u_p.size) * Ts_rec
    r = np.repeat(np.asarray(commands, float), per)[:u_p.size]
    m = square_metrics(Ts_rec, theta_1, u_p, commands, half_period_s, w_band)
    return SquareRun(label, t, r, u_p, theta_1, tuple(commands), m)


def sac_verdict(measured: SquareMetrics, th: VerifyThresholds, max_steady_state_error: float,
                before: SquareMetrics | None = None) -> tuple[Check, ...]:
    """Pass/fail: steady-state error <= limit; with a baseline, vibratory input ratio
    before/after >= ``th.min_vibration_ratio`` (when set)."""
    e = measured.max_steady_state_error
    out = [Check("steady_state_error", e, max_steady_state_error,
                 e <= max_steady_state_error,
                 f"steady-state error of theta_1 {e * 100:.2f} % of the command (limit "
                 f"{max_steady_state_error * 100:g} %)")]
    if th.min_vibration_ratio is not None and before is not None:
        out.append(vibration_ratio_check("vibratory input", before.vibratory_rms,
                                         measured.vibratory_rms, th.min_vibration_ratio,
                                         ".4g"))
    return tuple(out)
