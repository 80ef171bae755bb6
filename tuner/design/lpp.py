"""Limited pole placement (LPP), Urakawa Eqs. 6-14, and the two structures of the paper.

The loop is the fixed part n(z)/d(z) (ZOH plant x z^-delay x fixed controller factors)
closed by the parameter part beta(z)/alpha(z). Its characteristic polynomial (Eq. 8)::

    gamma(z) = alpha(z) d(z) + beta(z) n(z)

has degree n_gamma = deg d + deg alpha, more than the n_p = deg alpha + deg beta + 1
free parameters can place. LPP assigns n_p poles exactly (P_p(z), monic) and lets the
other n_q = n_gamma - n_p poles be *determined* (Eq. 9)::

    gamma(z) = P_p(z) (z^{n_q} + Q_p(z)),   deg Q_p < n_q

Eq. 10 moves the unknown Q_p to the left::

    alpha(z) d(z) + beta(z) n(z) - P_p(z) Q_p(z) = z^{n_q} P_p(z)

and comparing the coefficients of z^0 .. z^{n_gamma} gives theta^T E = psi^T (Eq. 11)
with theta = [alpha_0 .. alpha_na, beta_0 .. beta_nb, Q_0 .. Q_{nq-1}] (Eq. 12). Row i of
E holds the ascending coefficients of z^i d(z), z^i n(z) or -z^i P_p(z): Sylvester-type
convolution rows built from the polynomials, so the printed Eq. 14 falls out for the lens.

Polynomials in this module's public API are numpy arrays in DESCENDING powers (the
``numpy.poly`` convention); E and psi are in the paper's ascending column order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np

from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from tuner.design.cdm import (DEFAULT_GAMMA, check_gamma, check_tau, cdm_unit_poles,
                              sort_poles)
from tuner.design.discrete import DiscretePlant, zoh
from tuner.design.poly import as_poly


# ----------------------------------------------------------------------------- helpers
def real_poly(roots: Sequence[complex] | np.ndarray) -> np.ndarray:
    """Monic real polynomial (descending) with the given roots.

    Raises
    ------
    DesignError
        If the roots are not closed under conjugation (complex coefficients).
    """
    r = np.asarray(roots, dtype=complex).ravel().tolist()     # python complex: fast
    c = [1.0 + 0j]
    for x in r:                                               # c <- c * (z - x)
        c.append(0j)
        for i in range(len(c) - 1, 0, -1):
            c[i] -= x * c[i - 1]
    scale = max(1.0, max(abs(v) for v in c))
    if max(abs(v.imag) for v in c) > 1e-9 * scale:
        raise DesignError(f"assigned poles (={r!r}) must be real or come in "
                          "complex-conjugate pairs")
    return np.array([v.real for v in c])


def _check_degree(name: str, v: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= 50:
        raise ConfigError(f"{name} (={v!r}) must be an integer polynomial degree in [0, 50]")
    return int(v)


def _roots_monic(c_desc: np.ndarray) -> np.ndarray:
    """Roots of a monic polynomial by the eigenvalues of its companion matrix."""
    n = c_desc.size - 1
    if n == 0:
        return np.zeros(0, dtype=complex)
    if n == 1:
        return np.array([-c_desc[1]], dtype=complex)
    comp = np.zeros((n, n))
    comp[0, :] = -c_desc[1:]
    comp[np.arange(1, n), np.arange(n - 1)] = 1.0
    return np.linalg.eigvals(comp).astype(complex)


# ----------------------------------------------------------------------------- core
@dataclass(frozen=True)
class LppSolution:
    """Result of one LPP design.

    Attributes
    ----------
    alpha, beta : numpy.ndarray
        Parameter polynomials (descending powers of z), as solved: alpha is monic when
        deg n + deg beta < deg d + deg alpha.
    Q : numpy.ndarray
        z^{n_q} + Q_p(z), descending, monic: its roots are the determined poles.
    P_p : numpy.ndarray
        Assigned polynomial (descending, monic).
    assigned_poles, determined_poles : numpy.ndarray
        Sorted with :func:`tuner.design.cdm.sort_poles`.
    theta, psi : numpy.ndarray
        Eq. 12 and Eq. 13.
    E : numpy.ndarray
        Eq. 14 (rows in the order of theta, columns z^0 .. z^{n_gamma}).
    """

    alpha: np.ndarray
    beta: np.ndarray
    Q: np.ndarray
    P_p: np.ndarray
    assigned_poles: np.ndarray
    determined_poles: np.ndarray
    theta: np.ndarray
    psi: np.ndarray
    E: np.ndarray


@dataclass(frozen=True, eq=False)
class LppStructure:
    """The tau-independent part of an LPP problem, built once and solved many times.

    Use :func:`lpp_structure` to build one. ``solve(assigned_poles)`` (or the hot-path
    ``solve_theta(P_p)``) fills the P_p rows of E and psi and solves Eq. 11; everything
    that depends on the plant only (the d and n rows) is precomputed here.
    """

    fixed_num: np.ndarray
    fixed_den: np.ndarray
    n_alpha: int
    n_beta: int
    n_gamma: int
    n_p: int
    n_q: int
    E_fixed: np.ndarray = field(repr=False)

    @property
    def n_theta(self) -> int:
        return self.n_alpha + self.n_beta + 2 + self.n_q

    def matrices(self, P_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """E (Eq. 14) and psi (Eq. 13) for the monic assigned polynomial ``P_p``
        (descending coefficients, degree n_p)."""
        pa = P_p[::-1]                                   # ascending P_0 .. P_{np-1}, 1
        E = self.E_fixed.copy()
        r0 = self.n_alpha + self.n_beta + 2
        for k in range(self.n_q):                        # rows -z^k P_p(z)
            E[r0 + k, k:k + self.n_p + 1] = -pa
        psi = np.zeros(self.n_gamma + 1)
        psi[self.n_q:self.n_q + self.n_p + 1] = pa        # z^{n_q} P_p(z)
        return E, psi

    def solve_theta(self, P_p: np.ndarray) -> np.ndarray:
        """theta of Eq. 12 from theta^T E = psi^T (Eq. 11)."""
        return self._solve(*self.matrices(P_p))

    @staticmethod
    def _solve(E: np.ndarray, psi: np.ndarray) -> np.ndarray:
        try:
            theta = np.linalg.solve(E.T, psi)
        except np.linalg.LinAlgError as err:
            raise DesignError("the LPP matrix E is singular: an assigned pole coincides "
                              "with a root shared by d(z) and n(z)") from err
        if not np.all(np.isfinite(theta)):
            raise DesignError("the LPP solution is not finite (E is numerically singular)")
        return theta

    def determined(self, theta: np.ndarray) -> np.ndarray:
        """z^{n_q} + Q_p(z) (descending) from theta."""
        q = theta[self.n_alpha + self.n_beta + 2:]
        return np.concatenate(([1.0], q[::-1]))

    def solve(self, assigned_poles: Sequence[complex] | np.ndarray) -> LppSolution:
        """Full LPP solution for the given assigned poles (length n_p)."""
        p = np.asarray(assigned_poles, dtype=complex).ravel()
        if p.size != self.n_p:
            raise DesignError(
                f"the structure deg alpha = {self.n_alpha}, deg beta = {self.n_beta} has "
                f"{self.n_p} free parameters and assigns exactly {self.n_p} poles; got "
                f"{p.size} assigned poles")
        if not np.all(np.isfinite(p)):
            raise ConfigError(f"assigned poles (={p.tolist()!r}) must be finite")
        P_p = real_poly(p)
        E, psi = self.matrices(P_p)
        if np.linalg.cond(E) > 1e14:
            raise DesignError("the LPP matrix E is singular for these assigned poles (an "
                              "assigned pole coincides with a root shared by d(z) and n(z))")
        theta = self._solve(E, psi)
        na, nb = self.n_alpha, self.n_beta
        Q = self.determined(theta)
        return LppSolution(alpha=theta[:na + 1][::-1].copy(),
                           beta=theta[na + 1:na + nb + 2][::-1].copy(), Q=Q, P_p=P_p,
                           assigned_poles=sort_poles(p),
                           determined_poles=sort_poles(_roots_monic(Q)),
                           theta=theta, psi=psi, E=E)


def lpp_structure(fixed_num: Sequence[float] | np.ndarray,
                  fixed_den: Sequence[float] | np.ndarray,
                  n_alpha: int, n_beta: int) -> LppStructure:
    """Build the plant-dependent part of E for Eq. 11.

    Parameters
    ----------
    fixed_num, fixed_den : array_like
        n(z) and d(z) of Eq. 6, descending powers of z (d need not be monic).
    n_alpha, n_beta : int
        Degrees of the parameter polynomials alpha(z) and beta(z) of Eq. 7.

    Raises
    ------
    DesignError
        deg n + deg beta > deg d + deg alpha (the loop would not be causal), or the
        structure has at least as many assigned poles as closed-loop poles.
    """
    n = as_poly("fixed_num", fixed_num)
    d = as_poly("fixed_den", fixed_den)
    na, nb = _check_degree("n_alpha", n_alpha), _check_degree("n_beta", n_beta)
    dn, dd = n.size - 1, d.size - 1
    if dn + nb > dd + na:
        raise DesignError(f"deg n + deg beta (={dn}+{nb}) exceeds deg d + deg alpha "
                          f"(={dd}+{na}): the parameter part would make the loop improper")
    n_gamma = dd + na
    n_p = na + nb + 1
    n_q = n_gamma - n_p
    if n_q < 0:
        raise DesignError(f"{n_p} free parameters exceed the {n_gamma} closed-loop poles")
    E = np.zeros((na + nb + 2 + n_q, n_gamma + 1))
    da, nasc = d[::-1], n[::-1]
    for i in range(na + 1):                      # rows z^i d(z)  (alpha_i)
        E[i, i:i + dd + 1] = da
    for j in range(nb + 1):                      # rows z^j n(z)  (beta_j)
        E[na + 1 + j, j:j + dn + 1] = nasc
    rows = E[:na + nb + 2]
    sv = np.linalg.svd(rows, compute_uv=False)
    if sv[-1] <= 1e-12 * sv[0]:
        raise DesignError(
            "degenerate LPP structure: alpha(z) d(z) + beta(z) n(z) = 0 has a non-zero "
            f"solution (deg alpha = {na}, deg beta = {nb}), some parameter has no effect "
            "on the closed loop (d(z) and n(z) share too large a common factor)")
    E.setflags(write=False)
    return LppStructure(fixed_num=n, fixed_den=d, n_alpha=na, n_beta=nb, n_gamma=n_gamma,
                        n_p=n_p, n_q=n_q, E_fixed=E)


def design_lpp(fixed_num: Sequence[float] | np.ndarray,
               fixed_den: Sequence[float] | np.ndarray, n_alpha: int, n_beta: int,
               assigned_poles: Sequence[complex] | np.ndarray) -> LppSolution:
    """Limited pole placement for a general fixed part and parameter structure.

    Parameters
    ----------
    fixed_num, fixed_den : array_like
        Fixed part n(z)/d(z) of Eq. 6 (plant x delay x fixed controller factors),
        descending powers of z.
    n_alpha, n_beta : int
        Degrees of alpha(z), beta(z) (Eq. 7); the structure has n_alpha + n_beta + 1 free
        parameters once gamma(z) is normalised to be monic.
    assigned_poles : array_like of complex
        Exactly n_alpha + n_beta + 1 poles, real or in conjugate pairs.

    Returns
    -------
    LppSolution

    Raises
    ------
    DesignError
        Wrong number of assigned poles, singular E, improper structure.
    """
    return lpp_structure(fixed_num, fixed_den, n_alpha, n_beta).solve(assigned_poles)


# ----------------------------------------------------------------------------- lens
@dataclass(frozen=True)
class LensDesign:
    """The lens controller Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)) of Fig. 6, by LPP.

    Attributes
    ----------
    Kpz, az, bz, cz : float
        Controller parameters (Table 1).
    assigned_poles : numpy.ndarray
        exp(s T) of the CDM poles (4).
    determined_poles : numpy.ndarray
        q1 +/- j q2 and q3 of Table 1 (for the lens).
    tau : float
        CDM equivalent time constant [s].
    s_poles : numpy.ndarray
        Continuous CDM poles [rad/s].
    gamma : tuple of float
        CDM stability indices.
    Ts : float
        Sample period [s].
    delay : int
        Computation delay [samples].
    plant_num, plant_den : numpy.ndarray
        ZOH plant P(z) of Eq. 5 (descending).
    """

    Kpz: float
    az: float
    bz: float
    cz: float
    assigned_poles: np.ndarray
    determined_poles: np.ndarray
    tau: float
    s_poles: np.ndarray
    gamma: tuple[float, ...]
    Ts: float
    delay: int
    plant_num: np.ndarray
    plant_den: np.ndarray

    @property
    def max_determined_radius(self) -> float:
        """max |q_i| (stable when < 1)."""
        return float(np.max(np.abs(self.determined_poles))) if self.determined_poles.size \
            else 0.0


@dataclass(frozen=True, eq=False)
class LensStructure:
    """Everything of the lens LPP design that does not depend on tau.

    Build with :func:`lens_structure`; ``design(tau)`` is the fast path (no root finding
    for the assigned poles: the CDM poles scale as 1/tau).
    """

    plant: DiscretePlant
    gamma: tuple[float, ...]
    unit_poles: np.ndarray = field(repr=False)
    lpp: LppStructure = field(repr=False)

    def assigned(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s poles, z poles, P_p descending) for ``tau``."""
        s = self.unit_poles / tau
        z = np.exp(s * self.plant.Ts)
        return s, z, real_poly(z)

    def determined_radius(self, tau: float) -> float:
        """max |q_i| of the determined poles at ``tau`` (hot path of the bound search)."""
        _, _, P_p = self.assigned(tau)
        theta = self.lpp.solve_theta(P_p)
        return float(np.max(np.abs(_roots_monic(self.lpp.determined(theta)))))

    def design(self, tau: float) -> LensDesign:
        """LPP design of the lens controller for the CDM target at ``tau`` [s]."""
        tau = check_tau(tau)
        s, z, P_p = self.assigned(tau)
        lp = self.lpp
        theta = lp.solve_theta(P_p)
        a0, a1, b0, b1, b2 = theta[:5]           # Eq. 12
        if a1 == 0.0 or b2 == 0.0:
            raise DesignError(f"degenerate lens design at tau = {tau}: alpha_1 = {a1}, "
                              f"beta_2 = {b2}")
        return LensDesign(Kpz=float(b2 / a1), az=float(a0 / a1), bz=float(b1 / b2),
                          cz=float(b0 / b2), assigned_poles=sort_poles(z),
                          determined_poles=sort_poles(_roots_monic(lp.determined(theta))),
                          tau=tau, s_poles=s, gamma=self.gamma, Ts=self.plant.Ts,
                          delay=self.plant.delay, plant_num=self.plant.num,
                          plant_den=self.plant.den)


def lens_fixed_part(plant: DiscretePlant) -> tuple[np.ndarray, np.ndarray]:
    """n(z), d(z) of Eq. 6: P(z) z^-delay / (z - 1) (descending)."""
    d = np.polymul(np.polymul(plant.den, [1.0, -1.0]),
                   np.concatenate(([1.0], np.zeros(plant.delay))))
    return plant.num.copy(), d


@lru_cache(maxsize=32)
def _lens_structure_cached(model: PlantModel, gamma: tuple[float, ...]) -> LensStructure:
    plant = zoh(model)
    n, d = lens_fixed_part(plant)
    lp = lpp_structure(n, d, 1, 2)                 # alpha = a1 z + a0, beta = b2 z^2 + ...
    unit = cdm_unit_poles(gamma)
    if unit.size != lp.n_p:
        raise DesignError(
            f"the lens structure Kpz(z^2+bz z+cz)/((z-1)(z+az)) has {lp.n_p} free "
            f"parameters; a CDM target of order {unit.size} (gamma of length {len(gamma)}) "
            f"assigns {unit.size} poles. Give {lp.n_p - 1} stability indices")
    return LensStructure(plant=plant, gamma=gamma, unit_poles=unit, lpp=lp)


def lens_structure(model: PlantModel, gamma: Sequence[float] = DEFAULT_GAMMA
                   ) -> LensStructure:
    """The tau-independent LPP structure of the Fig. 6 controller on ``model``.

    Parameters
    ----------
    model : PlantModel
        Continuous plant with its Ts and delay (e.g. ``get_model("lens")``).
    gamma : sequence of float
        CDM stability indices; their number + 1 must be 4 (the 4 free parameters).
    """
    return _lens_structure_cached(model, check_gamma(gamma))


def design_lens(model: PlantModel, tau: float, gamma: Sequence[float] = DEFAULT_GAMMA
                ) -> LensDesign:
    """LPP design of Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)) for the CDM poles at tau.

    Parameters
    ----------
    model : PlantModel
        Continuous plant (ZOH-discretised at ``model.Ts``, delay ``model.delay_samples``).
    tau : float
        CDM equivalent time constant [s] (> 0).
    gamma : sequence of float
        CDM stability indices (default Urakawa's [2.5, 2, 2]).

    Examples
    --------
    >>> from protocol.catalog import get_model
    >>> d = design_lens(get_model("lens"), 0.006)
    >>> bool(d.max_determined_radius < 1.0)
    True
    """
    check_tau(tau)
    return lens_structure(model, gamma).design(tau)


# ----------------------------------------------------------------------------- bound
@dataclass(frozen=True)
class StabilityBound:
    """Smallest tau whose determined poles all lie inside ``radius``.

    Attributes
    ----------
    tau_bound : float
        The bound tau* [s] (determined-pole radius equals ``radius`` there).
    radius : float
        The radius asked for (1 = unit circle).
    determined_poles : numpy.ndarray
        Determined poles at tau_bound.
    iterations : int
        Bisection steps.
    bracket : tuple of float
        Final (unstable, stable) tau bracket [s].
    """

    tau_bound: float
    radius: float
    determined_poles: np.ndarray
    iterations: int
    bracket: tuple[float, float]


def stability_bound(structure: LensStructure, radius: float = 1.0,
                    tau_start: float | None = None, rtol: float = 1e-9,
                    max_iter: int = 200) -> StabilityBound:
    """Bracket and bisect the smallest stable tau of a lens LPP structure.

    Starting from ``tau_start`` (default 100 sample periods x (delay + 2)), tau is grown
    until every determined pole is inside ``radius``, then shrunk by halves until one is
    outside, and the bracket is bisected to ``rtol``. The determined-pole radius is
    assumed to cross ``radius`` once in the bracket (true for the paper's family).

    Parameters
    ----------
    structure : LensStructure
        From :func:`lens_structure`.
    radius : float
        Required bound on |q_i|, in (0, 1].
    tau_start : float, optional
        First trial tau [s].
    rtol : float
        Relative width of the final bracket.

    Raises
    ------
    ConfigError
        radius outside (0, 1], tau_start not finite and > 0.
    DesignError
        No stable tau up to 1e6 x tau_start, or no unstable one down to 1e-6 x tau_start.
    """
    r = float(radius)
    if not math.isfinite(r) or not 0.0 < r <= 1.0:
        raise ConfigError(f"radius (={radius!r}) must be in (0, 1]")
    T = structure.plant.Ts
    t0 = check_tau(tau_start) if tau_start is not None else 100.0 * T * \
        (structure.plant.delay + 2)
    f = structure.determined_radius

    def ok(tau: float) -> bool:
        try:
            return f(tau) < r
        except DesignError:
            return False

    hi = t0
    for _ in range(60):
        if ok(hi):
            break
        hi *= 2.0
    else:
        raise DesignError(f"no tau up to {hi:g} s puts the determined poles inside radius "
                          f"{r}")
    lo = hi
    for _ in range(60):
        lo *= 0.5
        if not ok(lo):
            break
    else:
        raise DesignError(f"every tau down to {lo:g} s keeps the determined poles inside "
                          f"radius {r}: no bound")
    it = 0
    while hi - lo > rtol * hi and it < max_iter:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
        it += 1
    d = structure.design(hi)
    return StabilityBound(tau_bound=hi, radius=r, determined_poles=d.determined_poles,
                          iterations=it, bracket=(lo, hi))


# ----------------------------------------------------------------------------- PID
@dataclass(frozen=True)
class DigitalPid:
    """Digital 2DOF PID of Urakawa sec. 4.2, gains by LPP.

    u = Kp [ I(z)(r - y) + ((1-alpha) r - y) + D(z)((1-beta) r - y) ] with the trapezoidal
    integrator I(z) = Ki T (z+1) / (2 (z-1)) and the backward-difference derivative
    D(z) = Kd (z-1) / (T z).

    Attributes
    ----------
    Kp, Ki, Kd : float
        Gains (C = Kp (1 + Ki/s + Kd s) in the discrete forms above) [-, 1/s, s].
    alpha, beta : float
        2DOF weights, chosen by :func:`digital_pid_alpha_beta` for ``zeros``.
    zeros : numpy.ndarray
        z-plane reference zeros set by alpha, beta.
    pole : float
        Continuous triple pole [rad/s] (negative).
    assigned_poles, determined_poles : numpy.ndarray
        z-plane poles of the LPP design.
    Ts : float
        Sample period [s].
    delay : int
        Computation delay [samples].
    plant_num, plant_den : numpy.ndarray
        ZOH plant (descending).
    """

    Kp: float
    Ki: float
    Kd: float
    alpha: float
    beta: float
    zeros: np.ndarray
    pole: float
    assigned_poles: np.ndarray
    determined_poles: np.ndarray
    Ts: float
    delay: int
    plant_num: np.ndarray
    plant_den: np.ndarray


def pid_fixed_part(plant: DiscretePlant) -> tuple[np.ndarray, np.ndarray]:
    """n(z), d(z) for the digital PID: P(z) z^-delay / (z (z - 1)) (descending)."""
    d = np.polymul(plant.den, np.concatenate(([1.0, -1.0, 0.0], np.zeros(plant.delay))))
    return plant.num.copy(), d


def pid_from_beta(beta: np.ndarray, Ts: float) -> tuple[float, float, float]:
    """Kp, Ki, Kd from beta(z) = Kp [2T z(z-1) + Ki T^2 z(z+1) + 2 Kd (z-1)^2] / (2T).

    beta(1) = Kp Ki T, beta(0) = Kp Kd / T, beta(-1) = 2 Kp + 4 Kp Kd / T.
    """
    b1, b0m, bm1 = (float(np.polyval(beta, x)) for x in (1.0, 0.0, -1.0))
    Kp = 0.5 * (bm1 - 4.0 * b0m)
    if Kp == 0.0:
        raise DesignError("the LPP solution gives Kp = 0")
    return Kp, b1 / (Kp * Ts), b0m * Ts / Kp


def digital_pid_alpha_beta(Ki: float, Kd: float, Ts: float,
                           zeros_z: Sequence[complex] | complex) -> tuple[float, float]:
    """alpha, beta putting the digital reference zeros at a z-plane pair (PZC).

    With c = Ki T^2, A = 2T(1-alpha), B = 2Kd(1-beta) the numerator is
    (c+A+B) z^2 + (c-A-2B) z + B; its value at z = 1 is 2c whatever alpha, beta, so
    for zeros z1, z2: c2 = 2c / (1 - (z1+z2) + z1 z2), B = c2 z1 z2, A = c2 - c - B.
    """
    from tuner.design.direct import zero_pair

    z1, z2 = zero_pair(zeros_z)
    S, P = (z1 + z2).real, (z1 * z2).real
    den = 1.0 - S + P
    if abs(den) < 1e-300:
        raise DesignError("a reference zero at z = 1 cannot be placed (the integrator fixes "
                          "the numerator's value at z = 1)")
    if Kd == 0.0:
        raise DesignError("Kd (=0) leaves no coefficient to place two zeros")
    c = Ki * Ts * Ts
    c2 = 2.0 * c / den
    B = c2 * P
    A = c2 - c - B
    return float(1.0 - A / (2.0 * Ts)), float(1.0 - B / (2.0 * Kd))


def design_digital_pid(model: PlantModel, pole: float, Ts: float | None = None,
                       delay: int | None = None,
                       zeros: Sequence[complex] | complex | None = None) -> DigitalPid:
    """LPP design of the sec. 4.2 digital 2DOF PID with a triple pole at exp(pole T).

    Parameters
    ----------
    model : PlantModel
        Continuous plant (the paper: Gp/(s(T0 s+1)), ``get_model("arm-onemass")``).
    pole : float
        Continuous triple pole [rad/s]; ``-200`` and ``200`` both mean s = -200.
    Ts : float, optional
        Sample period [s] (default the model's).
    delay : int, optional
        Computation delay [samples] (default the model's).
    zeros : complex or pair, optional
        Continuous reference zeros [rad/s], mapped by z = exp(s T); default a double zero
        on the pole (the multiple assignment of sec. 4).

    Raises
    ------
    ConfigError
        Bad pole, Ts or delay.
    DesignError
        Singular LPP problem.
    """
    if not isinstance(pole, (int, float, np.floating)) or not math.isfinite(pole) \
            or pole == 0:
        raise ConfigError(f"pole (={pole!r}) must be a finite non-zero real number [rad/s]")
    p = -abs(float(pole))
    plant = zoh(model, Ts, delay)
    T = plant.Ts
    n, d = pid_fixed_part(plant)
    zp = math.exp(p * T)
    sol = lpp_structure(n, d, 0, 2).solve([zp, zp, zp])
    beta_poly = sol.beta / sol.alpha[0]
    Kp, Ki, Kd = pid_from_beta(beta_poly, T)
    if zeros is None:
        zs: tuple[complex, complex] = (zp, zp)
    else:
        from tuner.design.direct import zero_pair

        s1, s2 = zero_pair(zeros)
        zs = (complex(np.exp(s1 * T)), complex(np.exp(s2 * T)))
    alpha, beta = digital_pid_alpha_beta(Ki, Kd, T, zs)
    return DigitalPid(Kp=Kp, Ki=Ki, Kd=Kd, alpha=alpha, beta=beta,
                      zeros=sort_poles(np.array(zs)), pole=p,
                      assigned_poles=sol.assigned_poles,
                      determined_poles=sol.determined_poles, Ts=T, delay=plant.delay,
                      plant_num=plant.num, plant_den=plant.den)
