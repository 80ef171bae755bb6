"""SAC settings around a designed PFC, as the flat parameter set a drive stages.

Tanemura & Chida Sec. 5.4: reference model Gm of Eq. 49, Gamma_P and Gamma_I of Eq. 50,
sigma_1 and sigma_2 of Eq. 51, k_I(0) of Eq. 52 (the paper's chosen design parameters,
used as defaults), with z = [e_a, x_m1, x_m2, u_m]. The set is a ``dict[str, float]``
with the keys the drive's ``SACParams.from_dict`` validates (``Gm_b<i>``, ``Gm_a<i>``,
``Gamma_P_<i>``, ``Gamma_I_<i>``, ``k_I0_<i>``, ``sigma_1``, ``sigma_2``, ``Gf_b<i>``,
``Gf_a<i>``, ``ref_scale``).

Also: the steady-state offset compensation (SAC settles y_p at Gp(0)/Ga(0) y_m:
docs/design-notes.md, "The steady-state offset") and the vibratory-input measure used to
compare PFCs.
"""
from __future__ import annotations

import math

import numpy as np

from protocol.errors import ConfigError, DesignError
from tuner.design.pfc import steady_state_offset
from tuner.design.poly import Coeffs

__all__ = ["paper_reference_model", "sac_parameter_set", "offset_ref_scale",
           "vibratory_rms", "antiresonance"]


def paper_reference_model(wn: float = 0.8 * 2 * math.pi, zeta: float = 0.707
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Gm of Eq. 49: ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (descending powers).

    Parameters
    ----------
    wn : float
        Natural frequency [rad/s] (0.8 * 2 pi).
    zeta : float
        Damping ratio [-] (0.707).
    """
    for name, v in (("wn", wn), ("zeta", zeta)):
        if not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{name} (={v!r}) must be > 0")
    return np.array([wn * wn]), np.array([1.0, 2.0 * zeta * wn, wn * wn])


def _vec(name: str, v: Coeffs, size: int) -> np.ndarray:
    arr = np.asarray(v, dtype=float).ravel()
    if arr.size != size or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} (={list(arr)!r}) must be {size} finite numbers "
                          "(one per entry of z = [e_a, x_m, u_m])")
    return arr


def sac_parameter_set(gf_num: Coeffs, gf_den: Coeffs,
                      gm: tuple[Coeffs, Coeffs] | None = None,
                      gamma_p: Coeffs = (10.0, 1.0, 1.0, 0.1),
                      gamma_i: Coeffs = (100.0, 1.0, 1.0, 1.0),
                      sigma_1: float = 1e-2, sigma_2: float = 1e-5,
                      k_i0: Coeffs = (-20.0, 0.0, 0.0, 1.0),
                      ref_scale: float = 1.0) -> dict[str, float]:
    """The flat SAC parameter set (defaults: Eqs. 49-52).

    Parameters
    ----------
    gf_num, gf_den : sequence of float
        PFC, descending powers of s, strictly proper.
    gm : (num, den), optional
        Reference model (default Eq. 49); strictly proper, Hurwitz.
    gamma_p, gamma_i : sequence of float
        Diagonals of Gamma_P, Gamma_I (> 0), length n_m + 2.
    sigma_1, sigma_2 : float
        Eq. 9 (> 0, >= 0).
    k_i0 : sequence of float
        k_I(0).
    ref_scale : float
        u_m = ref_scale * command (see :func:`offset_ref_scale`).

    Returns
    -------
    dict of str -> float
    """
    gm_num, gm_den = gm if gm is not None else paper_reference_model()
    gm_num = np.trim_zeros(np.asarray(gm_num, float), "f")
    gm_den = np.trim_zeros(np.asarray(gm_den, float), "f")
    gf_num = np.trim_zeros(np.asarray(gf_num, float), "f")
    gf_den = np.trim_zeros(np.asarray(gf_den, float), "f")
    for name, num, den in (("Gm", gm_num, gm_den), ("Gf", gf_num, gf_den)):
        if den.size < 2 or num.size == 0 or num.size >= den.size:
            raise ConfigError(f"{name} (num {list(num)}, den {list(den)}) must be strictly "
                              "proper and of order >= 1")
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ConfigError(f"{name} coefficients must be finite")
    n_m = gm_den.size - 1
    nz = n_m + 2
    gp_, gi_, k0_ = (_vec("gamma_p", gamma_p, nz), _vec("gamma_i", gamma_i, nz),
                     _vec("k_i0", k_i0, nz))
    if np.any(gp_ <= 0) or np.any(gi_ <= 0):
        raise ConfigError(f"gamma_p (={gp_.tolist()}) and gamma_i (={gi_.tolist()}) "
                          "must be > 0")
    if not (math.isfinite(sigma_1) and sigma_1 > 0):
        raise ConfigError(f"sigma_1 (={sigma_1!r}) must be > 0")
    if not (math.isfinite(sigma_2) and sigma_2 >= 0):
        raise ConfigError(f"sigma_2 (={sigma_2!r}) must be >= 0")
    if not (math.isfinite(ref_scale) and ref_scale > 0):
        raise ConfigError(f"ref_scale (={ref_scale!r}) must be > 0")
    d: dict[str, float] = {}
    for prefix, num, den in (("Gm", gm_num, gm_den), ("Gf", gf_num, gf_den)):
        lead = den[0]
        a = (den / lead)[::-1][:-1]
        b = (num / lead)[::-1]
        for i in range(a.size):
            d[f"{prefix}_a{i}"] = float(a[i])
            d[f"{prefix}_b{i}"] = float(b[i]) if i < b.size else 0.0
    for i in range(nz):
        d[f"Gamma_P_{i}"] = float(gp_[i])
        d[f"Gamma_I_{i}"] = float(gi_[i])
        d[f"k_I0_{i}"] = float(k0_[i])
    d.update(sigma_1=float(sigma_1), sigma_2=float(sigma_2), ref_scale=float(ref_scale))
    return d


def offset_ref_scale(gp_num: Coeffs, gp_den: Coeffs,
                     gf_num: Coeffs, gf_den: Coeffs,
                     gm_dc: float = 1.0) -> float:
    """Reference scale ``Ga(0) / (Gp(0) Gm(0))`` so that ``y_p`` settles on the command.

    SAC drives ``e_a -> 0``, hence ``y_p -> Gp(0)/Ga(0) y_m`` (docs/design-notes.md,
    "The steady-state offset"); with
    ``u_m = ref_scale * r`` and ``y_m -> Gm(0) u_m`` this gives ``y_p -> r``.

    Raises
    ------
    DesignError
        Gp(0)/Ga(0) is not positive (no useful compensation).
    """
    ratio = steady_state_offset(gp_num, gp_den, gf_num, gf_den)
    if not (ratio > 0 and math.isfinite(ratio)) or not (gm_dc > 0 and math.isfinite(gm_dc)):
        raise DesignError(f"offset ratio Gp(0)/Ga(0) (={ratio!r}) and Gm(0) (={gm_dc!r}) "
                          "must be > 0 for a reference scale")
    return 1.0 / (ratio * gm_dc)


def antiresonance(J2: float, K: float) -> float:
    """Anti-resonance of the paddle seen from theta_1: sqrt(K / J2) [rad/s]."""
    if not (J2 > 0 and K > 0):
        raise ConfigError(f"J2 (={J2!r}) and K (={K!r}) must be > 0")
    return math.sqrt(K / J2)


def vibratory_rms(u: np.ndarray, Ts: float, w_center: float, rel_band: float = 0.2,
                  order: int = 2) -> float:
    """RMS of ``u`` band-passed around ``w_center``: zero-phase Butterworth band-pass
    (``filtfilt``) over ``[w (1 - rel_band), w (1 + rel_band)]``.

    Parameters
    ----------
    u : ndarray
        Signal sampled at ``Ts``.
    Ts : float
        Sample period [s].
    w_center : float
        Centre frequency [rad/s] (the plant's anti-resonance).
    rel_band : float
        Relative half width, in (0, 1).
    order : int
        Butterworth order of the low-pass prototype.
    """
    from scipy import signal

    if not 0 < rel_band < 1:
        raise ConfigError(f"rel_band (={rel_band!r}) must be in (0, 1)")
    if not (Ts > 0 and w_center > 0 and w_center * (1 + rel_band) < math.pi / Ts):
        raise ConfigError(f"w_center (={w_center!r} rad/s) must be > 0 and its band below "
                          f"the Nyquist frequency pi/Ts (={math.pi / Ts:.4g} rad/s)")
    lo, hi = w_center * (1 - rel_band) / (2 * math.pi), w_center * (1 + rel_band) / (2 * math.pi)
    sos = signal.butter(order, [lo, hi], btype="band", fs=1.0 / Ts, output="sos")
    y = signal.sosfiltfilt(sos, np.asarray(u, dtype=float))
    return float(np.sqrt(np.mean(y * y)))
