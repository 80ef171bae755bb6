"""Direct method: continuous 2DOF PID on the one-mass plant Gp/(s(T0 s+1)) (Urakawa sec. 2).

Controller (Fig. 2)::

    u = Kp [ Ki/s (r - y) + ((1 - alpha) r - y) + Kd s ((1 - beta) r - y) ]

Disturbance and reference transfer functions (Eqs. 3, 4)::

    G_yr(s) = Kp ((1-beta) Kd s^2 + (1-alpha) s + Ki) Gp
              / (T0 s^3 + (1 + Kp Kd Gp) s^2 + Kp Gp s + Kp Ki Gp)

The closed-loop poles fix Kp, Ki, Kd; alpha and beta then move the two reference zeros
anywhere (pole zero cancellation, PZC) without touching the poles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from protocol.errors import ConfigError, DesignError
from tuner.design.cdm import sort_poles


@dataclass(frozen=True)
class DirectPid:
    """A continuous 2DOF PID designed by the direct method.

    Attributes
    ----------
    Kp : float
        Proportional gain [command per rad].
    Ki : float
        Integral gain [1/s] (C = Kp (1 + Ki/s + Kd s)).
    Kd : float
        Derivative gain [s].
    alpha, beta : float
        2DOF weights of the proportional and derivative reference paths [-].
    Gp, T0 : float
        Plant gain [rad/s per command] and time constant [s].
    poles : numpy.ndarray
        Closed-loop poles, roots of the denominator of Eq. 3/4 [rad/s].
    zeros : numpy.ndarray
        Reference zeros, roots of the numerator of Eq. 4 [rad/s].
    """

    Kp: float
    Ki: float
    Kd: float
    alpha: float
    beta: float
    Gp: float
    T0: float
    poles: np.ndarray
    zeros: np.ndarray


def _check_plant(Gp: float, T0: float) -> tuple[float, float]:
    for name, v in (("Gp", Gp), ("T0", T0)):
        if not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{name} (={v!r}) must be a finite number > 0")
    return float(Gp), float(T0)


def zero_pair(zeros: Sequence[complex] | complex) -> tuple[complex, complex]:
    """Normalise a zero specification to a pair (z1, z2) with real sum and product.

    A single complex number means the conjugate pair; a single real number a double zero;
    two numbers must be both real or complex conjugates.
    """
    if np.isscalar(zeros):
        z = complex(zeros)  # type: ignore[arg-type]
        pair = (z, z.conjugate())
    else:
        zs = [complex(x) for x in zeros]  # type: ignore[union-attr]
        if len(zs) == 1:
            pair = (zs[0], zs[0].conjugate())
        elif len(zs) == 2:
            pair = (zs[0], zs[1])
        else:
            raise ConfigError(f"zeros (={list(zs)!r}) must be one number or a pair")
    for z in pair:
        if not (math.isfinite(z.real) and math.isfinite(z.imag)):
            raise ConfigError(f"zero (={z!r}) must be finite")
    s, p = pair[0] + pair[1], pair[0] * pair[1]
    if abs(s.imag) > 1e-9 * max(1.0, abs(s)) or abs(p.imag) > 1e-9 * max(1.0, abs(p)):
        raise ConfigError(f"zeros (={list(pair)!r}) must be real or a complex-conjugate pair")
    return pair


def closed_loop_poles(Kp: float, Ki: float, Kd: float, Gp: float, T0: float) -> np.ndarray:
    """Roots of T0 s^3 + (1 + Kp Kd Gp) s^2 + Kp Gp s + Kp Ki Gp (Eq. 3/4) [rad/s]."""
    return sort_poles(np.roots([T0, 1.0 + Kp * Kd * Gp, Kp * Gp, Kp * Ki * Gp]))


def reference_zeros(Ki: float, Kd: float, alpha: float, beta: float) -> np.ndarray:
    """Roots of (1-beta) Kd s^2 + (1-alpha) s + Ki, the numerator of Eq. 4 [rad/s]."""
    c = np.array([(1.0 - beta) * Kd, 1.0 - alpha, Ki])
    c = np.trim_zeros(np.where(np.abs(c) < 1e-14 * np.max(np.abs(c)), 0.0, c), "f")
    return sort_poles(np.roots(c)) if c.size > 1 else np.zeros(0, dtype=complex)


def pid_place(Gp: float, T0: float, poles: Sequence[complex]) -> tuple[float, float, float]:
    """Kp, Ki, Kd that place the three closed-loop poles of Eq. 3 anywhere.

    Matching (s - p1)(s - p2)(s - p3) = s^3 + c2 s^2 + c1 s + c0 with Eq. 3 / T0:
    Kp = c1 T0 / Gp, Ki = c0 / c1, Kd = (c2 T0 - 1) / (Kp Gp).

    Raises
    ------
    DesignError
        If the poles do not give positive Kp and Ki (c1 <= 0 or c0 <= 0).
    """
    Gp, T0 = _check_plant(Gp, T0)
    ps = [complex(p) for p in poles]
    if len(ps) != 3:
        raise DesignError(f"the PID on Gp/(s(T0 s+1)) has 3 parameters and assigns exactly "
                          f"3 poles, got {len(ps)}")
    c = np.poly(ps)
    if np.max(np.abs(c.imag)) > 1e-9 * np.max(np.abs(c)):
        raise DesignError(f"poles (={ps!r}) must be real or come in conjugate pairs")
    c2, c1, c0 = c.real[1:]
    if c1 <= 0 or c0 <= 0:
        raise DesignError(f"poles (={ps!r}) must lie in the open left half plane")
    Kp = c1 * T0 / Gp
    Ki = c0 / c1
    Kd = (c2 * T0 - 1.0) / (Kp * Gp)
    return Kp, Ki, Kd


def pid_triple_pole(Gp: float, T0: float, p: float) -> DirectPid:
    """Direct method with a triple closed-loop pole at -p (Eq. 3/4).

    Kp = 3 p^2 T0 / Gp, Ki = p / 3, Kd = (3 p T0 - 1) / (Kp Gp); alpha, beta put the two
    reference zeros on the same point -p (two of the three poles cancelled, sec. 2.3).

    Parameters
    ----------
    Gp : float
        Plant gain [rad/s per command].
    T0 : float
        Plant time constant [s].
    p : float
        Pole magnitude [rad/s]; the pole is at s = -p. A negative value is read as the
        pole location itself (``-200`` and ``200`` both mean s = -200).
    """
    Gp, T0 = _check_plant(Gp, T0)
    if not isinstance(p, (int, float, np.floating)) or not math.isfinite(p) or p == 0:
        raise ConfigError(f"pole (={p!r}) must be a finite non-zero real number [rad/s]")
    p = abs(float(p))
    Kp = 3.0 * p * p * T0 / Gp
    Ki = p / 3.0
    Kd = (3.0 * p * T0 - 1.0) / (Kp * Gp)
    alpha, beta = pzc_alpha_beta(Ki, Kd, (-p, -p))
    return DirectPid(Kp=Kp, Ki=Ki, Kd=Kd, alpha=alpha, beta=beta, Gp=Gp, T0=T0,
                     poles=closed_loop_poles(Kp, Ki, Kd, Gp, T0),
                     zeros=reference_zeros(Ki, Kd, alpha, beta))


def pzc_alpha_beta(Ki: float, Kd: float, zeros: Sequence[complex] | complex
                   ) -> tuple[float, float]:
    """alpha, beta that put the zeros of Eq. 4 at a given pair (PZC, continuous).

    (1-beta) Kd s^2 + (1-alpha) s + Ki = (1-beta) Kd (s - z1)(s - z2) gives
    1 - alpha = -(z1 + z2) Ki / (z1 z2) and 1 - beta = Ki / (z1 z2 Kd).

    Raises
    ------
    DesignError
        A zero at s = 0 (Ki / 0) or Kd = 0.
    """
    z1, z2 = zero_pair(zeros)
    S, P = (z1 + z2).real, (z1 * z2).real
    if P == 0.0:
        raise DesignError("a reference zero at s = 0 cannot be placed (the integral path "
                          "keeps the s^0 coefficient at Ki)")
    if Kd == 0.0:
        raise DesignError("Kd (=0) leaves no s^2 coefficient to place two zeros")
    alpha = 1.0 + S * Ki / P
    beta = 1.0 - Ki / (P * Kd)
    return float(alpha), float(beta)


def with_zeros(pid: DirectPid, zeros: Sequence[complex] | complex) -> DirectPid:
    """The same gains with alpha, beta re-chosen for another reference zero pair."""
    alpha, beta = pzc_alpha_beta(pid.Ki, pid.Kd, zeros)
    return DirectPid(Kp=pid.Kp, Ki=pid.Ki, Kd=pid.Kd, alpha=alpha, beta=beta, Gp=pid.Gp,
                     T0=pid.T0, poles=pid.poles,
                     zeros=reference_zeros(pid.Ki, pid.Kd, alpha, beta))
