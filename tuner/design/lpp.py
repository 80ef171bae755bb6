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
from functools import cached_property, lru_cache
from typing import Any, Sequence

import numpy as np
from scipy import optimize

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


@lru_cache(maxsize=16)
def _pascal(n: int) -> np.ndarray:
    """Row k: ascending coefficients of (z - 1)^k, k = 0 .. n-1."""
    C = np.zeros((n, n))
    for k in range(n):
        for j in range(k + 1):
            C[k, j] = math.comb(k, j) * (-1.0) ** (k - j)
    C.setflags(write=False)
    return C


def _from_v(c_asc: np.ndarray, sigma: float) -> np.ndarray:
    """c((z - 1) / sigma) as a polynomial in z (descending), from the ascending
    coefficients of c(v)."""
    k = np.arange(c_asc.size)
    c_desc: np.ndarray = ((c_asc * sigma ** -k) @ _pascal(c_asc.size))[::-1]
    return c_desc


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

    @cached_property
    def _taylor(self) -> tuple[np.ndarray, np.ndarray]:
        """Ascending coefficients of d(1 + w) and n(1 + w) (the fixed part about z = 1)."""
        shift = np.poly1d([1.0, 1.0])
        d = np.asarray(np.poly1d(self.lpp.fixed_den)(shift).coeffs, dtype=float)[::-1]
        n = np.asarray(np.poly1d(self.lpp.fixed_num)(shift).coeffs, dtype=float)[::-1]
        return d, n

    @cached_property
    def _v_layout(self) -> tuple[Any, ...]:
        """Where the rows v^i d~, v^j n~ and -v^k P~ of the v-domain Eq. 14 sit."""
        lp = self.lpp
        td, tn = self._taylor
        rows: list[int] = []
        cols: list[int] = []
        for i in range(lp.n_alpha + 1):
            rows += [i] * td.size
            cols += list(range(i, i + td.size))
        for j in range(lp.n_beta + 1):
            rows += [lp.n_alpha + 1 + j] * tn.size
            cols += list(range(j, j + tn.size))
        r0 = lp.n_alpha + lp.n_beta + 2
        for k in range(lp.n_q):
            rows += [r0 + k] * (lp.n_p + 1)
            cols += list(range(k, k + lp.n_p + 1))
        return (td, tn, np.array(rows), np.array(cols), lp.n_alpha + 1, lp.n_beta + 1,
                lp.n_gamma + 1)

    def _solve(self, tau: float, params: bool = True, sign: bool = True
               ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Eq. 11 solved in the scaled variable v = (z - 1) / sigma, sigma = Ts / tau.

        The z-domain system of Eq. 14 has every root (assigned, plant, integrator)
        clustered near z = 1 once tau is many samples long, and its condition number
        grows past 1e12 for a fourth-order plant; in v the assigned roots are
        (z_k - 1)/sigma = s_k tau = O(1) whatever tau (the delta operator of fast
        sampling). Same unknowns, same solution, mapped back to z exactly:
        alpha(z) = alpha~((z-1)/sigma), beta likewise, q_i = 1 + sigma v_i.

        Returns (alpha, beta) descending in z up to a common factor (empty unless
        ``params``), the sign of the system's determinant (it changes where the solution
        passes through infinity; 0 unless ``sign``), and the determined poles (z-plane).
        """
        lp = self.lpp
        T = self.plant.Ts
        sig = T / tau
        if sig < 1e-12:
            raise DesignError(f"tau (={tau!r}) is beyond {T * 1e12:g} s, 1e12 sample "
                              "periods: the assigned poles are within 1e-12 of z = 1 and the "
                              "design loses every digit")
        x = self.unit_poles * sig
        rho = 2.0 * np.exp(0.5 * x) * np.sinh(0.5 * x) / sig     # expm1(s T) / sigma
        Pv = real_poly(rho)[::-1]                                # ascending, monic
        td, tn, rows, cols, n_d, n_n, N = self._v_layout
        pw = sig ** np.arange(max(td.size, tn.size))
        a, b = n_d * td.size, n_d * td.size + n_n * tn.size
        vals = np.empty(rows.size)
        vals[:a].reshape(n_d, td.size)[:] = td * pw[:td.size]
        vals[a:b].reshape(n_n, tn.size)[:] = tn * pw[:tn.size]
        if lp.n_q:
            vals[b:].reshape(lp.n_q, Pv.size)[:] = -Pv
        E = np.zeros((N, N))
        E[rows, cols] = vals
        na, nb, nq, npp = lp.n_alpha, lp.n_beta, lp.n_q, lp.n_p
        r0 = na + nb + 2
        psi = np.zeros(N)
        psi[nq:nq + npp + 1] = Pv
        scale = np.max(np.abs(E), axis=1)
        scale[scale == 0.0] = 1.0
        Es = E / scale[:, None]
        det_sign = float(np.linalg.slogdet(Es)[0]) if sign else 0.0
        try:
            phi = np.linalg.solve(Es.T, psi)
        except np.linalg.LinAlgError as err:
            raise DesignError(f"the LPP system is singular at tau = {tau:g} s (an "
                              "assigned pole meets a root shared by d(z) and n(z))") from err
        theta = phi / scale
        if not np.all(np.isfinite(theta)):
            raise DesignError(f"the LPP solution is not finite at tau = {tau:g} s")
        empty = np.zeros(0)
        alpha = _from_v(theta[:na + 1], sig) if params else empty
        beta = _from_v(theta[na + 1:r0], sig) if params else empty
        if nq:
            qv = _roots_monic(np.concatenate(([1.0], theta[r0:][::-1])))
            q = 1.0 + sig * qv
        else:
            q = np.zeros(0, dtype=complex)
        return alpha, beta, det_sign, q

    def radii_and_signs(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`radius_and_sign` for many taus at once (one batched solve; inf and 0
        where the system is singular)."""
        lp = self.lpp
        taus = np.asarray(taus, dtype=float)
        M = taus.size
        sig = self.plant.Ts / taus
        x = np.outer(sig, self.unit_poles)
        rho = 2.0 * np.exp(0.5 * x) * np.sinh(0.5 * x) / sig[:, None]
        P = np.ones((M, 1), dtype=complex)                     # descending, monic
        for k in range(rho.shape[1]):
            P = np.concatenate((P, np.zeros((M, 1))), axis=1) - \
                np.concatenate((np.zeros((M, 1)), P * rho[:, k:k + 1]), axis=1)
        Pv = P.real[:, ::-1]
        td, tn, rows, cols, n_d, n_n, N = self._v_layout
        pw = sig[:, None] ** np.arange(max(td.size, tn.size))[None, :]
        vals = np.concatenate((np.tile(td * pw[:, :td.size], (1, n_d)),
                               np.tile(tn * pw[:, :tn.size], (1, n_n)),
                               np.tile(-Pv, (1, lp.n_q))), axis=1)
        E = np.zeros((M, N, N))
        E[:, rows, cols] = vals
        psi = np.zeros((M, N))
        psi[:, lp.n_q:lp.n_q + lp.n_p + 1] = Pv
        scale = np.max(np.abs(E), axis=2)
        scale[scale == 0.0] = 1.0
        Es = E / scale[:, :, None]
        sign = np.linalg.slogdet(Es)[0]
        ok = sign != 0
        rad = np.full(M, np.inf)
        if lp.n_q == 0:
            rad[ok] = 0.0
            return rad, sign
        if np.any(ok):
            theta = np.linalg.solve(np.transpose(Es[ok], (0, 2, 1)), psi[ok][..., None])[..., 0]
            theta = theta / scale[ok]
            r0 = lp.n_alpha + lp.n_beta + 2
            q = theta[:, r0:][:, ::-1]                          # descending, after the 1
            nq = lp.n_q
            comp = np.zeros((q.shape[0], nq, nq))
            comp[:, 0, :] = -q
            if nq > 1:
                comp[:, np.arange(1, nq), np.arange(nq - 1)] = 1.0
            with np.errstate(invalid="ignore", over="ignore"):
                v = np.linalg.eigvals(comp) if np.all(np.isfinite(comp)) else \
                    np.full((q.shape[0], nq), np.inf)
                r = np.max(np.abs(1.0 + sig[ok][:, None] * v), axis=1)
            rad[ok] = np.where(np.isfinite(r), r, np.inf)
        return rad, sign

    def determined_radius(self, tau: float) -> float:
        """max |q_i| of the determined poles at ``tau`` (hot path of the interval search;
        0 when the structure has no determined poles)."""
        if self.lpp.n_q == 0:
            return 0.0
        q = self._solve(tau, params=False, sign=False)[3]
        return float(np.max(np.abs(q)))

    def radius_and_sign(self, tau: float) -> tuple[float, float]:
        """(max |q_i|, sign of the LPP determinant) at ``tau``. The LPP solution is a
        rational function of tau whose poles are the zeros of that determinant: where
        it changes sign, the solution (and a determined pole) passes through infinity,
        a spike that a grid can step over."""
        _, _, sign, q = self._solve(tau, params=False)
        return (float(np.max(np.abs(q))) if q.size else 0.0), sign

    @property
    def n_determined(self) -> int:
        return self.lpp.n_q

    @property
    def tau_min(self) -> float:
        """The smallest meaningful tau [s]: below it the fastest CDM pole has an imaginary
        part beyond the Nyquist frequency (|Im s| T > pi), its z = exp(s T) image aliases
        and the assigned polynomial no longer is the CDM target."""
        w = float(np.max(np.abs(self.unit_poles.imag))) if self.unit_poles.size else 1.0
        return self.plant.Ts * max(w, 1.0) / math.pi

    def tau_range(self) -> tuple[float, float]:
        """The tau range the interval search examines [s]: from :attr:`tau_min` to
        max(1e4 tau_min, 100 / w_min), w_min the slowest non-zero pole or zero of the
        plant (a closed loop 100 times slower than the plant's slowest mode)."""
        return self._tau_range

    @cached_property
    def _tau_range(self) -> tuple[float, float]:
        lo = self.tau_min
        roots = np.concatenate((np.roots(self.plant.den), np.roots(self.plant.num)
                                if self.plant.num.size > 1 else np.zeros(0)))
        T = self.plant.Ts
        with np.errstate(divide="ignore"):
            s = np.log(roots[np.abs(roots) > 0].astype(complex)) / T
        w = np.abs(s)
        w = w[w > 1e-9 / T]
        hi = max(1e4 * lo, 100.0 / float(np.min(w))) if w.size else 1e4 * lo
        return lo, hi

    def warnings(self, design: "LensDesign") -> tuple[str, ...]:
        """What makes a design at a tau unusable although it may be stable: a
        controller pole outside the unit circle, Kpz <= 0, a tau outside
        :meth:`tau_range` (below: the assigned poles alias; above: they crowd at z = 1;
        either way the loop does next to nothing)."""
        return lens_warnings(design.Kpz, design.az, design.tau, *self.tau_range())

    def design(self, tau: float) -> LensDesign:
        """LPP design of the lens controller for the CDM target at ``tau`` [s]."""
        tau = check_tau(tau)
        s = self.unit_poles / tau
        z = np.exp(s * self.plant.Ts)
        alpha, beta, _, q = self._solve(tau, sign=False)
        a1, a0 = alpha                           # Eq. 12 (up to a common factor)
        b2, b1, b0 = beta
        if a1 == 0.0 or b2 == 0.0:
            raise DesignError(f"degenerate lens design at tau = {tau}: alpha_1 = {a1}, "
                              f"beta_2 = {b2}")
        return LensDesign(Kpz=float(b2 / a1), az=float(a0 / a1), bz=float(b1 / b2),
                          cz=float(b0 / b2), assigned_poles=sort_poles(z),
                          determined_poles=sort_poles(q),
                          tau=tau, s_poles=s, gamma=self.gamma, Ts=self.plant.Ts,
                          delay=self.plant.delay, plant_num=self.plant.num,
                          plant_den=self.plant.den)


def lens_warnings(Kpz: float, az: float, tau: float | None = None,
                  tau_min: float | None = None, tau_max: float | None = None
                  ) -> tuple[str, ...]:
    """Warnings for a lens controller Kpz (z^2+bz z+cz)/((z-1)(z+az)) (see
    :meth:`LensStructure.warnings`)."""
    out = []
    if abs(az) >= 1.0:
        out.append(f"controller pole z = {-az:.4g} is {'on' if abs(az) == 1 else 'outside'} "
                   f"the unit circle (az = {az:.4g}): the controller alone is unstable, it "
                   "diverges whenever the loop is open or the command saturates")
    if not Kpz > 0.0:
        out.append(f"Kpz = {Kpz:.4g} <= 0: the loop gain has the wrong sign (positive "
                   "feedback at low frequency)")
    if tau is not None and tau_min is not None and tau < tau_min:
        out.append(f"tau = {tau:.4g} s is below {tau_min:.4g} s: the fastest CDM pole is past "
                   f"the Nyquist frequency, the assigned poles alias and the loop does next "
                   f"to nothing (Kpz = {Kpz:.3g})")
    if tau is not None and tau_max is not None and tau > tau_max:
        out.append(f"tau = {tau:.4g} s is beyond {tau_max:.4g} s (a closed loop 100 times "
                   "slower than the plant's slowest mode): the assigned poles crowd at "
                   "z = 1 and the loop does next to nothing")
    return tuple(out)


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
class TauIntervals:
    """Every interval of tau whose determined poles lie inside ``radius``.

    Attributes
    ----------
    radius : float
        The radius asked for (1: the unit circle, i.e. closed-loop stability).
    intervals : tuple of (float, float)
        Disjoint [lo, hi] intervals [s], ascending; an end equal to an end of
        ``examined`` means the interval may continue past it.
    examined : (float, float)
        The tau range searched [s] (:meth:`LensStructure.tau_range`).
    n_determined : int
        Number of determined poles (0: every tau is stable, ``intervals`` is
        ((0, inf),)).
    evaluations : int
        Determined-pole computations made.
    """

    radius: float
    intervals: tuple[tuple[float, float], ...]
    examined: tuple[float, float]
    n_determined: int
    evaluations: int

    @property
    def tau_bound(self) -> float | None:
        """The smallest tau from which every larger examined tau is inside ``radius``
        (None when the largest examined tau is outside, or no pole is determined)."""
        if self.n_determined == 0 or not self.intervals:
            return None
        lo, hi = self.intervals[-1]
        return lo if hi >= self.examined[1] else None

    def contains(self, tau: float) -> bool:
        return any(lo <= tau <= hi for lo, hi in self.intervals)

    def describe(self) -> str:
        """What the intervals mean, in one line."""
        if self.n_determined == 0:
            return "no determined poles: every tau is stable"
        what = "stable" if self.radius == 1.0 else f"inside radius {self.radius:g}"
        lo, hi = self.examined
        if not self.intervals:
            return f"no tau in [{lo:.4g}, {hi:.4g}] s puts the determined poles {what}"
        ivs = ", ".join(f"[{a * 1e3:.4f}, {b * 1e3:.4f}]" for a, b in self.intervals)
        tb = self.tau_bound
        tail = (f"every tau from {tb * 1e3:.4f} ms up to {hi:.3g} s (the end of the search) "
                f"is {what}" if tb is not None else
                f"the largest examined tau ({hi:.3g} s) is not {what}")
        return f"determined poles {what} for tau in {ivs} ms; {tail}"


def tau_intervals(structure: LensStructure, radius: float = 1.0,
                  tau_range: tuple[float, float] | None = None, per_decade: int = 40,
                  rtol: float = 1e-9) -> TauIntervals:
    """Every interval of tau with all determined poles inside ``radius``.

    The determined-pole radius max|q_i| is evaluated on a log grid of ``per_decade``
    points per decade over ``tau_range`` (default :meth:`LensStructure.tau_range`);
    every change of side between neighbours is bisected to ``rtol``; every grid-local
    minimum just outside (maximum just inside) is searched between its neighbours, so an
    interval (a gap) narrower than the grid step is found as well. A tau whose LPP
    problem is singular counts as outside.

    Raises
    ------
    ConfigError
        radius outside (0, 1], a bad tau_range or per_decade.
    """
    r = float(radius)
    if not math.isfinite(r) or not 0.0 < r <= 1.0:
        raise ConfigError(f"radius (={radius!r}) must be in (0, 1]")
    if isinstance(per_decade, bool) or not isinstance(per_decade, int) \
            or not 4 <= per_decade <= 10000:
        raise ConfigError(f"per_decade (={per_decade!r}) must be an integer in [4, 10000]")
    lo, hi = structure.tau_range() if tau_range is None else \
        (check_tau(tau_range[0]), check_tau(tau_range[1]))
    if not hi > lo:
        raise ConfigError(f"tau_range (={tau_range!r}) must be (lo, hi) with hi > lo > 0")
    if structure.n_determined == 0:
        return TauIntervals(radius=r, intervals=((0.0, math.inf),), examined=(lo, hi),
                            n_determined=0, evaluations=0)
    count = [0]

    def rad(tau: float) -> float:
        count[0] += 1
        try:
            v = structure.determined_radius(tau)
        except DesignError:
            return math.inf
        return v if math.isfinite(v) else math.inf

    def rad_sign(tau: float) -> tuple[float, float]:
        count[0] += 1
        try:
            v, sg = structure.radius_and_sign(tau)
        except DesignError:
            return math.inf, 0.0
        return (v if math.isfinite(v) else math.inf), sg

    n = max(2, int(math.ceil(per_decade * math.log10(hi / lo))) + 1)
    grid = np.geomspace(lo, hi, n)
    g_rad, g_sign = structure.radii_and_signs(grid)
    count[0] += n
    fs = list(zip(g_rad.tolist(), g_sign.tolist()))
    # split every grid cell where det E changes sign at its singular tau: sample just
    # either side of it, so that the spike is seen as outside
    pts = [(float(grid[0]), fs[0][0])]
    for i in range(n - 1):
        (_, sa), (fb, sb) = fs[i], fs[i + 1]
        if sa * sb < 0:
            a, b = float(grid[i]), float(grid[i + 1])
            for _ in range(200):
                if b - a <= rtol * b:
                    break
                m = math.sqrt(a * b)
                if rad_sign(m)[1] * sa > 0:
                    a = m
                else:
                    b = m
            pts += [(a, rad(a)), (b, rad(b))]
        pts.append((float(grid[i + 1]), fb))
    taus = np.array([p[0] for p in pts])
    f = np.array([p[1] for p in pts])
    n = taus.size

    def edge(a: float, b: float) -> float:
        """Bisect a side change between a and b (log scale); returns the inside end."""
        ina = rad(a) < r
        for _ in range(200):
            if b - a <= rtol * b:
                break
            m = math.sqrt(a * b)
            if (rad(m) < r) == ina:
                a = m
            else:
                b = m
        return a if ina else b

    edges: list[tuple[float, bool]] = []            # (tau, True: an interval starts)
    for i in range(n - 1):
        if (f[i] < r) != (f[i + 1] < r):
            edges.append((edge(taus[i], taus[i + 1]), bool(f[i + 1] < r)))
    # narrow features between grid points: a local minimum with both neighbours outside
    # may hide an interval, a local maximum with both neighbours inside a gap
    for i in range(1, n - 1):
        inside = bool(f[i] < r)
        if not np.isfinite(f[i]) or (f[i - 1] < r) != inside or (f[i + 1] < r) != inside:
            continue
        is_min = f[i] <= f[i - 1] and f[i] <= f[i + 1]
        is_max = f[i] >= f[i - 1] and f[i] >= f[i + 1]
        if not ((not inside and is_min) or (inside and is_max)):
            continue
        sign = -1.0 if inside else 1.0
        res = optimize.minimize_scalar(lambda u: sign * min(rad(math.exp(u)), 1e6),
                                       bounds=(math.log(taus[i - 1]), math.log(taus[i + 1])),
                                       method="bounded", options={"xatol": 1e-9})
        t_ext = math.exp(float(res.x))
        if (rad(t_ext) < r) != inside:
            edges.append((edge(taus[i - 1], t_ext), not inside))
            edges.append((edge(t_ext, taus[i + 1]), inside))
    edges.sort()
    intervals: list[tuple[float, float]] = []
    start = float(lo) if f[0] < r else None
    for t, opens in edges:
        if opens and start is None:
            start = t
        elif not opens and start is not None:
            intervals.append((start, t))
            start = None
    if start is not None:
        intervals.append((start, float(hi)))
    return TauIntervals(radius=r, intervals=tuple(intervals), examined=(float(lo), float(hi)),
                        n_determined=structure.n_determined, evaluations=count[0])


@dataclass(frozen=True)
class StabilityBound:
    """The smallest tau from which every larger examined tau keeps the determined poles
    inside ``radius``.

    Attributes
    ----------
    tau_bound : float
        The bound tau* [s] (determined-pole radius equals ``radius`` there).
    radius : float
        The radius asked for (1 = unit circle).
    determined_poles : numpy.ndarray
        Determined poles at tau_bound.
    iterations : int
        Determined-pole evaluations of the search.
    bracket : tuple of float
        (tau_bound (1 - 1e-9), tau_bound) [s]: outside, inside.
    intervals : TauIntervals
        Every interval found (the bound is the start of the last one).
    """

    tau_bound: float
    radius: float
    determined_poles: np.ndarray
    iterations: int
    bracket: tuple[float, float]
    intervals: TauIntervals


def stability_bound(structure: LensStructure, radius: float = 1.0,
                    tau_range: tuple[float, float] | None = None, rtol: float = 1e-9
                    ) -> StabilityBound:
    """The start of the last interval of :func:`tau_intervals`, when it reaches the end of
    the examined range.

    Raises
    ------
    ConfigError
        radius outside (0, 1], a bad tau_range.
    DesignError
        No determined poles (every tau is stable, there is no bound), or the largest
        examined tau is outside ``radius`` (the message lists the intervals).
    """
    iv = tau_intervals(structure, radius, tau_range, rtol=rtol)
    tb = iv.tau_bound
    if tb is None:
        raise DesignError(iv.describe())
    d = structure.design(tb)
    return StabilityBound(tau_bound=tb, radius=iv.radius, determined_poles=d.determined_poles,
                          iterations=iv.evaluations, bracket=(tb * (1 - rtol), tb),
                          intervals=iv)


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
