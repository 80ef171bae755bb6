"""Coefficient diagram method (CDM): target characteristic polynomial from tau and gamma.

Manabe's CDM gives a continuous target polynomial from the equivalent time constant
``tau`` [s] and the stability indices ``gamma_1 .. gamma_{n-1}``::

    A(s) = sum_i a_i s^i,   a_0 = 1,   a_i = tau^i / prod_{j=1}^{i-1} gamma_{i-j}^j

Urakawa (PZC + LPP, sec. 3.2) uses n = 4, gamma = [2.5, 2, 2] and maps the poles to the
z-plane by z = exp(s T). Because a_i is tau^i times a number that depends on gamma only,
the poles scale as 1/tau: ``cdm_poles(tau) = cdm_unit_poles(gamma) / tau``. The unit poles
are computed once per gamma, which keeps a design free of polynomial root finding.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Sequence

import numpy as np

from protocol.errors import ConfigError

#: Urakawa's stability indices (sec. 3.2), a design input.
DEFAULT_GAMMA: tuple[float, ...] = (2.5, 2.0, 2.0)


def check_tau(tau: float) -> float:
    """Return ``float(tau)`` or raise :class:`ConfigError` for tau <= 0 or not finite."""
    try:
        t = float(tau)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"tau (={tau!r}) must be a number of seconds > 0") from err
    if not math.isfinite(t) or t <= 0.0:
        raise ConfigError(f"tau (={tau!r}) must be a finite equivalent time constant > 0 s")
    return t


def check_gamma(gamma: Sequence[float]) -> tuple[float, ...]:
    """Validate stability indices: a non-empty sequence of finite numbers > 1."""
    try:
        g = tuple(float(x) for x in gamma)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"gamma (={gamma!r}) must be a list of numbers") from err
    if not g:
        raise ConfigError("gamma (=[]) must hold at least one stability index")
    for i, x in enumerate(g, start=1):
        if not math.isfinite(x) or x <= 1.0:
            raise ConfigError(f"gamma_{i} (={x!r}) must be a finite stability index > 1")
    return g


def cdm_coefficients(tau: float, gamma: Sequence[float] = DEFAULT_GAMMA) -> np.ndarray:
    """CDM coefficients a_0 .. a_n (ascending powers of s), n = len(gamma) + 1.

    Parameters
    ----------
    tau : float
        Equivalent time constant [s].
    gamma : sequence of float
        Stability indices gamma_1 .. gamma_{n-1} (each > 1).

    Returns
    -------
    numpy.ndarray
        ``a[i]`` multiplies s^i; a_0 = 1.
    """
    t = check_tau(tau)
    a: np.ndarray = _unit_coefficients(check_gamma(gamma)) * t ** np.arange(len(gamma) + 2)
    return a


@lru_cache(maxsize=64)
def _unit_coefficients(gamma: tuple[float, ...]) -> np.ndarray:
    n = len(gamma) + 1
    a = np.ones(n + 1)
    for i in range(2, n + 1):
        prod = 1.0
        for j in range(1, i):
            prod *= gamma[i - j - 1] ** j          # gamma_{i-j}^j, gamma 1-indexed
        a[i] = 1.0 / prod
    a.setflags(write=False)
    return a


@lru_cache(maxsize=64)
def _unit_poles(gamma: tuple[float, ...]) -> np.ndarray:
    a = _unit_coefficients(gamma)
    p = sort_poles(np.roots(a[::-1]))
    p.setflags(write=False)
    return p


def cdm_unit_poles(gamma: Sequence[float] = DEFAULT_GAMMA) -> np.ndarray:
    """Poles of the CDM polynomial for tau = 1 s (multiply by 1/tau for any tau) [1/s]."""
    return _unit_poles(check_gamma(gamma))


def cdm_poles(tau: float, gamma: Sequence[float] = DEFAULT_GAMMA) -> np.ndarray:
    """Continuous CDM poles for ``tau`` [rad/s], sorted as :func:`sort_poles`."""
    return cdm_unit_poles(gamma) / check_tau(tau)


def to_z(s_poles: np.ndarray, Ts: float) -> np.ndarray:
    """Map continuous poles to the z-plane, z = exp(s T)."""
    return np.exp(np.asarray(s_poles, dtype=complex) * Ts)


def sort_poles(p: np.ndarray) -> np.ndarray:
    """Deterministic order: complex pairs first (larger |imag| first, +imag before -imag),
    then real poles in descending order. Numerically real entries become exactly real."""
    vals = np.asarray(p, dtype=complex).ravel().tolist()     # python complex: fast
    scale = max([1.0] + [abs(x) for x in vals])
    tiny = 1e-13 * scale
    cplx = [x for x in vals if abs(x.imag) >= tiny]
    real = [complex(x.real, 0.0) for x in vals if abs(x.imag) < tiny]
    cplx.sort(key=lambda x: (-abs(x.imag), -x.real, -x.imag))
    real.sort(key=lambda x: -x.real)
    return np.array(cplx + real, dtype=complex)


def least_damped_pair(poles: np.ndarray, Ts: float | None = None) -> complex:
    """The +imag member of the complex pair with the smallest damping ratio.

    Parameters
    ----------
    poles : numpy.ndarray
        s-plane poles, or z-plane poles when ``Ts`` is given (damping of ln(z)/Ts).
    Ts : float, optional
        Sample period [s] for z-plane poles.

    Returns
    -------
    complex
        The pole, in the plane it was given in.

    Raises
    ------
    DesignError
        No complex pair.
    """
    from protocol.errors import DesignError

    vals: list[complex] = np.asarray(poles, dtype=complex).ravel().tolist()
    cands = [x for x in vals if x.imag > 1e-12 * max(1.0, abs(x))]
    if not cands:
        raise DesignError(f"the poles (={vals!r}) have no complex pair (nothing oscillates "
                          "to cancel); give the zeros explicitly")

    def zeta(x: complex) -> float:
        s = complex(np.log(x)) / Ts if Ts is not None else x
        return -s.real / abs(s)

    return min(cands, key=zeta)
