"""Parallel feedforward compensator (PFC) design by LMI frequency-response fitting.

Tanemura & Chida, "PFC design method for SAC based on the stability theorem of the
descriptor system and frequency response fitting", Secs. 3-4 (docs/design-notes.md,
"The PFC paper"):

* the PFC ``Gf = nf/df`` (Eq. 10, ``m = n - 1``) is fitted so that the augmented plant
  ``Ga = Gp + Gf`` (Eq. 3) matches a desired model ``Gr`` at the frequencies ``w_k``,
  with the error ``E(w) = (Gr - Gp) df/d - nf/d`` (Eq. 19) affine in
  ``x = [a_0..a_{n-1}, b_0..b_{n-1}]`` and ``J = ||H x + g||^2`` (Eqs. 21, 33);
* ``Ga`` must be ASPR: relative degree 1, ``na = df np + dp nf`` (Eq. 13) Hurwitz,
  leading coefficient ``b_am > 0`` (Eq. 17); ``Gf`` must be stable;
* **conventional** method (Sec. 3.4): ``b_{n-1}`` fixed, minimum phase by the Lyapunov
  inequality on the companion matrix of the monic ``na`` (Eqs. 15-16, 24, 28);
* **descriptor** (proposed) method (Sec. 4.2): all coefficients free, minimum phase by
  the Uezato-Ikeda descriptor LMI (Eqs. 30-32, 34, 36) and ``b_am > 0`` (Eq. 38).

Each method alternates a normalisation step (Steps 2/2'/3: ``P`` fixed as the analytic
centre of ``{L(P) <= 0, 0 <= P <= I}``, computed by Newton's method in numpy) with the
gamma-minimisation (Step 4/4'), a cvxpy problem built once with ``cp.Parameter`` (DPP) and
re-solved by Clarabel. The numerics follow docs/design-notes.md ("Two numerical choices
the paper does not make"): the gamma-LMI is the
second-order cone ``||H x + g|| <= t`` with ``H``, ``g`` and ``x`` scaled, and the
Lyapunov/descriptor LMIs are written for the frequency-scaled polynomials
``s = Omega sigma``.

Polynomials in this module are numpy-style (descending powers) at the public API and
ascending (index = power) inside.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from protocol.errors import ConfigError, DesignError, UnknownNameError
from tuner.design.poly import Coeffs, as_poly

if TYPE_CHECKING:
    import cvxpy as cp

_Poly = tuple[np.ndarray, np.ndarray]      # (num, den), descending

__all__ = [
    "PAPER_FREQS_HZ", "paper_desired_model", "paper_initial_pfc", "InitialPFCError",
    "PFCSolverError", "ASPRCertificate", "SolverStats", "PFCResult", "PFCDesigner",
    "frequency_data", "pfc_cost", "fitting_rate", "least_squares_pfc", "mizumoto_pfc",
    "augmented_numerator", "aspr_certificate", "steady_state_offset", "analytic_centre",
    "MizumotoPFC", "LMIWitness",
]

# ----------------------------------------------------------------- paper inputs
#: Reference frequencies of Step (0e) [Hz].
PAPER_FREQS_HZ: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 0.5, 1.0, 2.0, 1e2, 1e3, 1e4)


def paper_desired_model() -> tuple[np.ndarray, np.ndarray]:
    """Desired model Gr of Eq. 44 as (num, den), descending powers of s."""
    return (np.array([6.371, 416.3, 1006.0]), np.array([1.0, 24.12, 211.9, 838.4]))


def paper_initial_pfc(b_lead: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """Initial PFC Gf0 of Eq. 45, ``b (s^2 + 2(20 pi) s + (20 pi)^2) / ((s + 10)
    (s^2 + 2(40 pi) s + (40 pi)^2))``; its denominator is also the weight d(s) (0d).

    Parameters
    ----------
    b_lead : float
        Leading numerator coefficient b_{n-1} [-] (Eq. 45 uses 20).
    """
    b = float(b_lead)
    w1, w2 = 20.0 * math.pi, 40.0 * math.pi
    num = b * np.array([1.0, 2.0 * w1, w1 * w1])
    den = np.polymul([1.0, 10.0], [1.0, 2.0 * w2, w2 * w2])
    return num, den


# ------------------------------------------------------------------- errors
class InitialPFCError(DesignError):
    """The initial PFC is not stable or does not make Ga ASPR (Step 0c): not iterated."""


class PFCSolverError(DesignError):
    """The conic solver crashed (an exception inside cvxpy/Clarabel)."""


# ------------------------------------------------------------------- helpers
def _asc(p: Coeffs) -> np.ndarray:
    """Descending numpy polynomial -> ascending coefficients (leading zeros trimmed)."""
    a = np.trim_zeros(np.atleast_1d(np.asarray(p, dtype=float)), "f")
    if a.size == 0:
        a = np.zeros(1)
    return a[::-1].copy()


def _desc(p: np.ndarray) -> np.ndarray:
    return np.asarray(p, dtype=float)[::-1].copy()


def _polymul_asc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.convolve(a, b)


def _polyadd_asc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(max(a.size, b.size))
    out[:a.size] += a
    out[:b.size] += b
    return out


def _check_tf(name: str, num: Coeffs, den: Coeffs
              ) -> tuple[np.ndarray, np.ndarray]:
    n = as_poly(f"{name} num", num)
    d = as_poly(f"{name} den", den)
    if n.size > d.size:
        raise ConfigError(f"{name}: num degree {n.size - 1} exceeds den degree "
                          f"{d.size - 1}; it must be proper")
    return n / d[0], d / d[0]


def _hurwitz(p_desc: np.ndarray) -> tuple[bool, np.ndarray]:
    r = np.roots(p_desc)
    return bool(np.all(r.real < 0.0)), r


def _x_from_pfc(num: np.ndarray, den: np.ndarray, n: int) -> np.ndarray:
    """x = [a_0..a_{n-1}, b_0..b_{n-1}] of a PFC (den monic, degree n)."""
    den = np.asarray(den, float)
    num = np.asarray(num, float)
    num, den = num / den[0], den / den[0]
    a = _asc(den)
    b = _asc(num)
    if a.size != n + 1:
        raise ConfigError(f"initial PFC den degree (={a.size - 1}) must equal n (={n})")
    if b.size > n:
        raise ConfigError(f"initial PFC num degree (={b.size - 1}) must be <= n-1 (={n - 1})")
    bb = np.zeros(n)
    bb[:b.size] = b
    return np.concatenate([a[:n], bb])


def _pfc_from_x(x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.concatenate([x[:n], [1.0]])
    b = x[n:2 * n]
    return _desc(b), _desc(a)


def augmented_numerator(gp_num: Coeffs, gp_den: Coeffs,
                        gf_num: Coeffs, gf_den: Coeffs) -> np.ndarray:
    """``na = df np + dp nf`` of Eq. 13 (descending powers, not normalised)."""
    na = _polyadd_asc(_polymul_asc(_asc(gf_den), _asc(gp_num)),
                      _polymul_asc(_asc(gp_den), _asc(gf_num)))
    return np.trim_zeros(_desc(na), "f")


# ------------------------------------------------------------- frequency data
def frequency_data(gp_num: Coeffs, gp_den: Coeffs,
                   gr_num: Coeffs, gr_den: Coeffs,
                   d: Coeffs, freqs_hz: Coeffs, n: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """H and g of Eqs. 22/33 for ``x = [a_0..a_{n-1}, b_0..b_{n-1}]``.

    ``E(w_k) = g_k + H_k x`` stacks the real parts of all frequencies above the
    imaginary parts (Eq. 20); ``J(x) = ||H x + g||^2`` (Eq. 33).

    Parameters
    ----------
    gp_num, gp_den, gr_num, gr_den : sequence of float
        Plant Gp and desired model Gr, descending powers of s.
    d : sequence of float
        Denominator of the weight ``M = df/d`` (degree n, Step 0d).
    freqs_hz : sequence of float
        Reference frequencies f_k [Hz]; ``w_k = 2 pi f_k``.
    n : int
        PFC order.

    Returns
    -------
    H : ndarray, shape (2N, 2n)
    g : ndarray, shape (2N,)
    """
    f = np.asarray(freqs_hz, dtype=float)
    s = 2j * np.pi * f
    dd = np.polyval(np.asarray(d, float), s)
    G = (np.polyval(gr_num, s) / np.polyval(gr_den, s)
         - np.polyval(gp_num, s) / np.polyval(gp_den, s))
    cols = [G * s ** i / dd for i in range(n)] + [-(s ** i) / dd for i in range(n)]
    Hc = np.array(cols).T
    gc = G * s ** n / dd
    return np.vstack([Hc.real, Hc.imag]), np.concatenate([gc.real, gc.imag])


def pfc_cost(gp_num: Coeffs, gp_den: Coeffs,
             gr_num: Coeffs, gr_den: Coeffs,
             gf_num: Coeffs, gf_den: Coeffs,
             d: Coeffs, freqs_hz: Coeffs) -> float:
    """J of Eq. 21/33 for a given PFC (den normalised to monic first)."""
    gf_den = np.asarray(gf_den, float)
    n = np.trim_zeros(gf_den, "f").size - 1
    x = _x_from_pfc(np.asarray(gf_num, float), gf_den, n)
    H, g = frequency_data(gp_num, gp_den, gr_num, gr_den, d, freqs_hz, n)
    r = H @ x + g
    return float(r @ r)


def fitting_rate(gp_num: Coeffs, gp_den: Coeffs,
                 gf_num: Coeffs, gf_den: Coeffs,
                 gr_num: Coeffs, gr_den: Coeffs,
                 f_lo: float = 0.01, f_hi: float = 100.0, n_points: int = 2000) -> float:
    """Fitting rate [%] of the gain of ``Ga = Gp + Gf`` to ``Gr`` (Table 3).

    ``FIT = (1 - ||y - yhat|| / ||y - mean(y)||) * 100`` with ``y = 20 log10 |Gr(jw)|``,
    ``yhat = 20 log10 |Gp(jw) + Gf(jw)|`` on ``n_points`` log-spaced frequencies in
    ``[f_lo, f_hi]`` [Hz]: the definition closest to the paper's rates
    (docs/design-notes.md, "Fitting rate").
    """
    if not (0.0 < f_lo < f_hi) or n_points < 2:
        raise ConfigError(f"fitting band (f_lo={f_lo!r}, f_hi={f_hi!r}, n_points="
                          f"{n_points!r}) needs 0 < f_lo < f_hi and n_points >= 2")
    s = 2j * np.pi * np.logspace(math.log10(f_lo), math.log10(f_hi), int(n_points))
    y = 20 * np.log10(np.abs(np.polyval(gr_num, s) / np.polyval(gr_den, s)))
    ga = np.polyval(gp_num, s) / np.polyval(gp_den, s) \
        + np.polyval(gf_num, s) / np.polyval(gf_den, s)
    yhat = 20 * np.log10(np.abs(ga))
    return float((1.0 - np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean())) * 100.0)


def steady_state_offset(gp_num: Coeffs, gp_den: Coeffs,
                        gf_num: Coeffs, gf_den: Coeffs) -> float:
    """``Gp(0) / Ga(0)``: SAC drives ``e_a = y_p + y_f - y_m`` to 0, so ``y_p`` settles at
    this fraction of ``y_m`` (docs/design-notes.md, "The steady-state offset"). Raises
    DesignError when Ga(0) = 0."""
    gp0 = np.polyval(gp_num, 0.0) / np.polyval(gp_den, 0.0)
    gf0 = np.polyval(gf_num, 0.0) / np.polyval(gf_den, 0.0)
    if gp0 + gf0 == 0.0 or not math.isfinite(gp0 + gf0):
        raise DesignError(f"Ga(0) (={gp0 + gf0!r}) must be finite and non-zero")
    return float(gp0 / (gp0 + gf0))


@dataclass(frozen=True)
class MizumotoPFC:
    """Mizumoto et al. (2010) baseline ``Gf = Gr - Gp`` after cancelling common factors."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    order: int


def mizumoto_pfc(gp_num: Coeffs, gp_den: Coeffs,
                 gr_num: Coeffs, gr_den: Coeffs,
                 tol: float = 1e-6) -> MizumotoPFC:
    """``Gf = Gr - Gp = (nr dp - np dr) / (dr dp)`` in minimal form (pole-zero pairs
    closer than ``tol`` relative are cancelled)."""
    num = np.polysub(np.polymul(gr_num, gp_den), np.polymul(gp_num, gr_den))
    den = np.polymul(gr_den, gp_den)
    num = np.trim_zeros(num, "f")
    zeros = list(np.roots(num))
    poles = list(np.roots(den))
    keep_p = []
    for p in poles:
        j = next((k for k, z in enumerate(zeros)
                  if abs(z - p) <= tol * max(1.0, abs(p))), None)
        if j is None:
            keep_p.append(p)
        else:
            zeros.pop(j)
    k = num[0] / den[0]
    n_out = np.real(k * np.poly(zeros)) if zeros else np.array([k])
    d_out = np.real(np.poly(keep_p))
    return MizumotoPFC(tuple(float(v) for v in n_out), tuple(float(v) for v in d_out),
                       len(keep_p))


def least_squares_pfc(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Closed-form minimiser of ``||H x + g||^2`` (unconstrained). When it is feasible
    (Gf stable, Ga minimum phase, leading coefficient > 0) it is the optimum of the
    constrained problem, since J is a strictly convex quadratic."""
    x: np.ndarray = np.linalg.lstsq(H, -g, rcond=None)[0]
    return x


# ------------------------------------------------------------ analytic centre
def _sym_basis(k: int) -> np.ndarray:
    """Basis of symmetric k x k matrices, shape (k(k+1)/2, k, k)."""
    out = []
    for i in range(k):
        for j in range(i, k):
            E = np.zeros((k, k))
            E[i, j] = E[j, i] = 1.0
            out.append(E)
    return np.array(out)


def _chol(M: np.ndarray) -> np.ndarray | None:
    try:
        return np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return None


def analytic_centre(blocks: Sequence[tuple[np.ndarray, np.ndarray]], y0: np.ndarray,
                    tol: float = 1e-9, max_iter: int = 100) -> tuple[np.ndarray, int]:
    """Analytic centre of ``{y : M_j(y) = M_j0 + sum_i y_i M_ji > 0}`` by damped Newton.

    Minimises ``-sum_j log det M_j(y)`` from a strictly feasible ``y0``.

    Parameters
    ----------
    blocks : sequence of (M0 (k, k), Mi (N, k, k))
    y0 : ndarray, shape (N,), strictly feasible start.

    Returns
    -------
    y : ndarray, number of Newton iterations.

    Raises
    ------
    DesignError
        ``y0`` is not strictly feasible.
    """
    y = np.asarray(y0, dtype=float).copy()

    def factors(yv: np.ndarray) -> list[np.ndarray] | None:
        out = []
        for M0, Mi in blocks:
            Lc = _chol(M0 + np.tensordot(yv, Mi, axes=1))
            if Lc is None:
                return None
            out.append(Lc)
        return out

    fac = factors(y)
    if fac is None:
        raise DesignError("analytic centre: the start point is not strictly feasible")
    it = 0
    for it in range(1, max_iter + 1):
        grad = np.zeros(y.size)
        hess = np.zeros((y.size, y.size))
        for (M0, Mi), Lc in zip(blocks, fac):
            Linv = np.linalg.inv(Lc)
            G = np.einsum("ab,nbc,dc->nad", Linv, Mi, Linv)   # L^-1 M_i L^-T
            grad -= np.einsum("naa->n", G)
            Gf = G.reshape(G.shape[0], -1)
            hess += Gf @ Gf.T
        try:
            step = -np.linalg.solve(hess, grad)
        except np.linalg.LinAlgError as err:
            raise DesignError("analytic centre: singular Hessian (unbounded set?)") from err
        lam = math.sqrt(max(float(-grad @ step), 0.0))
        if lam * lam / 2.0 < tol:
            break
        t = 1.0 / (1.0 + lam) if lam > 0.25 else 1.0
        while True:
            f_new = factors(y + t * step)
            if f_new is not None:
                break
            t *= 0.5
            if t < 1e-12:
                raise DesignError("analytic centre: line search failed")
        y = y + t * step
        fac = f_new
    return y, it


# --------------------------------------------------------------- LMI blocks
def _shift(k: int) -> np.ndarray:
    """Ones on the superdiagonal (rows 0..k-2)."""
    return np.eye(k, k, 1)


def _companion(c_low: np.ndarray) -> np.ndarray:
    """Companion matrix (Eq. 15/25) of the monic polynomial sigma^m + sum c_i sigma^i."""
    m = c_low.size
    A = _shift(m)
    A[-1, :] = -c_low
    return A


def _lyap_blocks(A: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Blocks of {-(P A + A' P) >= 0, P >= 0, I - P >= 0} in the svec coordinates of P."""
    k = A.shape[0]
    Eb = _sym_basis(k)
    L = -(Eb @ A + np.transpose(A) @ Eb)
    Z = np.zeros((k, k))
    return [(Z, L), (Z, Eb), (np.eye(k), -Eb)]


def _svec(P: np.ndarray) -> np.ndarray:
    k = P.shape[0]
    return np.array([P[i, j] for i in range(k) for j in range(i, k)])


def _smat(y: np.ndarray, k: int) -> np.ndarray:
    P = np.zeros((k, k))
    idx = 0
    for i in range(k):
        for j in range(i, k):
            P[i, j] = P[j, i] = y[idx]
            idx += 1
    return P


def _descriptor_matrices(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """E_D, A_D (Eq. 31) and v_D = u_D = e_last for the polynomial with coefficients c
    (ascending, length m+1)."""
    k = c.size
    E_D = np.eye(k)
    E_D[-1, -1] = 0.0
    A_D = _shift(k)
    A_D[-1, :] = c
    e = np.zeros(k)
    e[-1] = 1.0
    return E_D, A_D, e


def _descriptor_L(A_D: np.ndarray, E_D: np.ndarray, e: np.ndarray, P_D: np.ndarray,
                  s_D: float) -> np.ndarray:
    """Left-hand side of Eq. 32: A_D (P_D E_D' + v s u') + (E_D P_D + u s v') A_D'."""
    X = P_D @ E_D.T + s_D * np.outer(e, e)
    M = A_D @ X
    L: np.ndarray = M + M.T
    return L


def _descriptor_blocks(A_D: np.ndarray, E_D: np.ndarray, e: np.ndarray
                       ) -> list[tuple[np.ndarray, np.ndarray]]:
    k = A_D.shape[0]
    Eb = _sym_basis(k)
    Xs = np.concatenate([Eb @ E_D.T, np.outer(e, e)[None]], axis=0)
    Ms = A_D @ Xs
    L = -(Ms + np.transpose(Ms, (0, 2, 1)))
    Pb = np.concatenate([Eb, np.zeros((1, k, k))], axis=0)
    Z = np.zeros((k, k))
    return [(Z, L), (Z, Pb), (np.eye(k), -Pb)]


# ---------------------------------------------------------------- result
@dataclass(frozen=True)
class ASPRCertificate:
    """ASPR conditions of Ga and stability of Gf, checked in numpy on the solution.

    Attributes
    ----------
    relative_degree : int
        Of Ga (condition I: must be 1).
    ga_zeros : tuple of complex
        Roots of na (condition II: open LHP).
    gf_poles : tuple of complex
        Roots of df (PFC stability).
    leading_coefficient : float
        b_am of Eq. 17 (condition III: > 0).
    lmi_min_phase_max_eig : float
        Largest eigenvalue of the minimum-phase LMI (Eq. 28 or Eq. 36) at the solution
        with the P used by the last Step 4 (must be < 0).
    lmi_pfc_max_eig : float
        Largest eigenvalue of Eq. 29/37 at the solution (< 0).
    p_min_eig : float
        Smallest eigenvalue of P_a / P_D and P_f (> 0).
    holds : bool
        All of the above.
    """

    relative_degree: int
    ga_zeros: tuple[complex, ...]
    gf_poles: tuple[complex, ...]
    leading_coefficient: float
    lmi_min_phase_max_eig: float
    lmi_pfc_max_eig: float
    p_min_eig: float
    max_zero_real: float
    max_pole_real: float
    holds: bool


@dataclass(frozen=True)
class LMIWitness:
    """The matrices that certify the solution, for re-evaluation in numpy.

    With ``sigma = s / omega``: ``row`` are the coefficients (ascending) of the scaled
    augmented numerator used in the minimum-phase LMI, ``row[i] = na_i omega^i / kappa``
    for the descriptor form (last row of A_D, Eq. 31; kappa > 0) or the monic
    ``na_i omega^(i - m_a) / b_am`` (i < m_a) of the Lyapunov form (Eq. 15); ``P`` is
    P_D (with ``s_D``) or P_a. ``row_f`` (monic ``a_i omega^(i - n)``) and ``P_f`` certify
    the PFC's stability (Eq. 25/29).
    """

    form: str
    omega: float
    row: tuple[float, ...]
    P: tuple[tuple[float, ...], ...]
    s_D: float
    row_f: tuple[float, ...]
    P_f: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class SolverStats:
    """Statistics of the Step-4 solves (Clarabel through cvxpy)."""

    solver: str
    n_solves: int
    solve_seconds: float
    setup_seconds: float
    solver_iterations: int
    newton_iterations: int
    statuses: tuple[str, ...]


@dataclass(frozen=True)
class PFCResult:
    """A PFC design.

    Attributes
    ----------
    method : str
        "descriptor", "conventional" or "closed-form".
    num, den : tuple of float
        Gf = num/den, descending powers of s, den monic.
    J : float
        Eq. 21/33 at the solution.
    J_history : tuple of float
        J of the initial PFC followed by J after each Step 4.
    iterations : int
        Step-4 solves that were accepted.
    status : str
        "converged", "iteration_limit", "infeasible_start" or "solver_failure".
    fit_percent : float
        Fitting rate [%] (:func:`fitting_rate`).
    certificate : ASPRCertificate
    stats : SolverStats
    seconds : float
        Wall time of the design [s].
    offset_ratio : float
        Gp(0)/Ga(0): where y_p settles relative to y_m under SAC.
    message : str
    t_history : tuple of float
        Wall time since the start of the design at each entry of ``J_history`` [s].
    witness : LMIWitness or None
        P matrices and scaled rows that certify the solution (None if not evaluated).
    """

    method: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    J: float
    J_history: tuple[float, ...]
    iterations: int
    status: str
    fit_percent: float
    certificate: ASPRCertificate
    stats: SolverStats
    seconds: float
    offset_ratio: float
    message: str = ""
    t_history: tuple[float, ...] = ()
    witness: LMIWitness | None = None


#: the smallest fitting rate a PFC design is accepted with [%] (the paper's case 2,
#: the conventional method at b_1 = 10, fits 87.2 %)
DEFAULT_MIN_FIT_PERCENT = 80.0


def fit_failure(res: PFCResult, min_fit_percent: float = DEFAULT_MIN_FIT_PERCENT,
                lead_given: bool = True) -> str | None:
    """Why a PFC result must not be used (None: it may): a fitting rate of Ga to Gr
    below ``min_fit_percent``. A converged LMI iteration only says that J stopped
    falling; with the lead b_{n-1} fixed (the conventional method) the optimum over the
    other coefficients can still be far from Gr.

    Raises
    ------
    ConfigError
        min_fit_percent outside [0, 100].
    """
    if not isinstance(min_fit_percent, (int, float)) or not math.isfinite(min_fit_percent) \
            or not 0.0 <= min_fit_percent <= 100.0:
        raise ConfigError(f"min fit (={min_fit_percent!r}) must be a percentage in [0, 100]")
    if res.fit_percent >= min_fit_percent:
        return None
    msg = (f"PFC ({res.method}, {res.status}) fits Ga to Gr at {res.fit_percent:.2f} %, "
           f"below {min_fit_percent:g} %")
    if res.method == "conventional":
        lead = res.num[0]
        msg += (f": the conventional method keeps the lead b_{{n-1}} fixed at {lead:g}"
                + ("" if lead_given else " (the default, no --b-lead given)")
                + "; give a lead that fits (the paper's 6.371 or 10) or use the descriptor "
                  "method, which optimises it")
    return msg


def aspr_certificate(gp_num: Coeffs, gp_den: Coeffs,
                     gf_num: Coeffs, gf_den: Coeffs,
                     lmi_min_phase_max_eig: float = float("nan"),
                     lmi_pfc_max_eig: float = float("nan"),
                     p_min_eig: float = float("nan")) -> ASPRCertificate:
    """Check the ASPR conditions I-III of Ga and the stability of Gf in numpy.

    The LMI figures are taken as given (evaluated by the designer); NaN means "not
    evaluated" and makes ``holds`` False.
    """
    na = augmented_numerator(gp_num, gp_den, gf_num, gf_den)
    da_deg = np.trim_zeros(np.asarray(gp_den, float), "f").size - 1 + \
        np.trim_zeros(np.asarray(gf_den, float), "f").size - 1
    rel = da_deg - (na.size - 1)
    zeros = np.roots(na)
    poles = np.roots(np.asarray(gf_den, float))
    lead = float(na[0] / (np.trim_zeros(np.asarray(gp_den, float), "f")[0]
                          * np.trim_zeros(np.asarray(gf_den, float), "f")[0]))
    mz = float(np.max(zeros.real)) if zeros.size else -math.inf
    mp = float(np.max(poles.real)) if poles.size else -math.inf
    holds = (rel == 1 and mz < 0 and mp < 0 and lead > 0 and lmi_min_phase_max_eig < 0
             and lmi_pfc_max_eig < 0 and p_min_eig > 0)
    return ASPRCertificate(int(rel), tuple(complex(z) for z in zeros),
                           tuple(complex(p) for p in poles), lead,
                           float(lmi_min_phase_max_eig), float(lmi_pfc_max_eig),
                           float(p_min_eig), mz, mp, bool(holds))


# ---------------------------------------------------------------- designer
_METHODS = ("descriptor", "conventional")


@dataclass
class _Setup:
    """Affine maps of one design problem (scaled coordinates)."""

    n: int
    m_a: int
    H: np.ndarray          # full-x H (2N, 2n)
    g: np.ndarray
    S: np.ndarray          # x_full = S x_free + s0
    s0: np.ndarray
    free_scale: np.ndarray  # x_free = free_scale * xs
    r_scale: float
    na_lin: np.ndarray     # na(x_full) = na_lin @ x_full + na_0 (ascending)
    na_0: np.ndarray
    omega: float
    kappa: float           # descriptor row normaliser
    b_lead: float | None   # conventional: fixed b_am


class PFCDesigner:
    """Iterative LMI design of a PFC (conventional Sec. 3.4 or descriptor Sec. 4.2).

    Parameters
    ----------
    method : {"descriptor", "conventional"}
        Proposed descriptor method (all coefficients free) or the conventional method
        (b_{n-1} fixed at its initial value).
    max_iterations : int
        Upper bound on Step-4 solves (Step 5).
    rtol : float
        Converged when the relative decrease of J over one iteration is below ``rtol``.
    omega_scale : float
        Frequency scaling s = Omega sigma of the LMIs [rad/s] (10 works: docs/design-notes.md,
        "Frequency scaling").
    margin : float
        Strictness margin: LMIs ``L <= -margin I`` in the scaled coordinates, and
        ``b_am >= margin * |b_am(x0)|`` (Eq. 38).
    solver_options : dict, optional
        Passed to Clarabel.
    shortcut : bool
        Try the closed-form least-squares point first; when it is feasible (Gf stable,
        Ga minimum phase, b_am > 0) it is the optimum and is returned after 0 iterations
        (method "closed-form"), with its certificate from the analytic-centre P.
    """

    def __init__(self, method: str = "descriptor", max_iterations: int = 200,
                 rtol: float = 1e-6, omega_scale: float = 10.0, margin: float = 1e-6,
                 solver_options: dict[str, Any] | None = None, shortcut: bool = False) -> None:
        if method not in _METHODS:
            raise UnknownNameError(f"unknown PFC method {method!r}; allowed: {list(_METHODS)}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) \
                or not 1 <= max_iterations <= 100000:
            raise ConfigError(f"max_iterations (={max_iterations!r}) must be an integer "
                              "in [1, 100000]")
        for name, v, lo, hi in (("rtol", rtol, 0.0, 1.0), ("omega_scale", omega_scale, 0.0, 1e9),
                                ("margin", margin, 0.0, 1.0)):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo < v < hi:
                raise ConfigError(f"{name} (={v!r}) must be in ({lo:g}, {hi:g})")
        self.method = method
        self.max_iterations = int(max_iterations)
        self.rtol = float(rtol)
        self.omega_scale = float(omega_scale)
        self.margin = float(margin)
        self.solver_options = dict(solver_options or {})
        self.shortcut = bool(shortcut)

    # ------------------------------------------------------------ set-up
    def _setup(self, gp: tuple[np.ndarray, np.ndarray], gr: tuple[np.ndarray, np.ndarray],
               d: np.ndarray, freqs: np.ndarray, n: int, x0: np.ndarray) -> _Setup:
        H, g = frequency_data(gp[0], gp[1], gr[0], gr[1], d, freqs, n)
        npa, dpa = _asc(gp[0]), _asc(gp[1])
        m_a = n + dpa.size - 2
        # na(x) affine in x_full (Eq. 13)
        def na_of(x: np.ndarray) -> np.ndarray:
            a = np.concatenate([x[:n], [1.0]])
            out = np.zeros(m_a + 1)
            v = _polyadd_asc(_polymul_asc(a, npa), _polymul_asc(dpa, x[n:]))
            out[:min(v.size, m_a + 1)] = v[:m_a + 1]
            return out
        na_0 = na_of(np.zeros(2 * n))
        na_lin = np.array([na_of(e) - na_0 for e in np.eye(2 * n)]).T
        if self.method == "descriptor":
            S, s0 = np.eye(2 * n), np.zeros(2 * n)
            b_lead = None
        else:
            # b_{n-1} fixed at its initial value (Step 1a), moved into g
            S = np.eye(2 * n)[:, :2 * n - 1]
            s0 = np.zeros(2 * n)
            s0[2 * n - 1] = x0[2 * n - 1]
            b_lead = float((na_lin @ (S @ (x0[:2 * n - 1]) + s0) + na_0)[m_a])
        Hf = H @ S
        colnorm = np.linalg.norm(Hf, axis=0)
        if np.any(colnorm == 0.0):
            raise DesignError("H has a zero column: the frequency set does not determine "
                              "every PFC coefficient")
        free_scale = 1.0 / colnorm
        x_ls = least_squares_pfc(Hf, g + H @ s0)
        r_ls = float(np.linalg.norm(Hf @ x_ls + g + H @ s0))
        r_scale = max(r_ls, 1e-12 * float(np.linalg.norm(g)), 1e-300)
        na_x0 = na_lin @ x0 + na_0
        kappa = abs(float(na_x0[m_a])) * self.omega_scale ** m_a
        return _Setup(n, m_a, H, g, S, s0, free_scale, r_scale, na_lin, na_0,
                      self.omega_scale, kappa, b_lead)

    # scaled polynomial coefficients for the LMIs (s = Omega sigma)
    def _na_scaled(self, su: _Setup, x_full: np.ndarray) -> np.ndarray:
        na = su.na_lin @ x_full + su.na_0
        pw = su.omega ** np.arange(su.m_a + 1)
        c: np.ndarray
        if self.method == "descriptor":
            c = na * pw / su.kappa                          # row of A_D (Eq. 31)
        else:
            c = (na * pw)[:su.m_a] / (su.b_lead * pw[su.m_a])  # monic, Eq. 15
        return c

    @staticmethod
    def _df_scaled(su: _Setup, x_full: np.ndarray) -> np.ndarray:
        df: np.ndarray = x_full[:su.n] * su.omega ** (np.arange(su.n) - su.n)
        return df

    # ------------------------------------------------------------ steps 2, 2', 3
    def _centre_min_phase(self, su: _Setup, x_full: np.ndarray,
                          y0: np.ndarray | None) -> tuple[np.ndarray, int]:
        c = self._na_scaled(su, x_full)
        if self.method == "descriptor":
            E_D, A_D, e = _descriptor_matrices(c)
            blocks = _descriptor_blocks(A_D, E_D, e)
            if y0 is None:
                y0 = self._descriptor_phase1(A_D, E_D, e)
            return analytic_centre(blocks, y0)
        A = _companion(c)
        blocks = _lyap_blocks(A)
        if y0 is None:
            y0 = _svec(self._lyap_start(A))
        return analytic_centre(blocks, y0)

    def _centre_pfc(self, su: _Setup, x_full: np.ndarray,
                    y0: np.ndarray | None) -> tuple[np.ndarray, int]:
        A = _companion(self._df_scaled(su, x_full))
        if y0 is None:
            y0 = _svec(self._lyap_start(A))
        return analytic_centre(_lyap_blocks(A), y0)

    @staticmethod
    def _lyap_start(A: np.ndarray) -> np.ndarray:
        from scipy.linalg import solve_continuous_lyapunov

        P: np.ndarray = solve_continuous_lyapunov(A.T, -np.eye(A.shape[0]))
        P = 0.5 * (P + P.T)
        return P / (2.0 * float(np.max(np.linalg.eigvalsh(P))))

    def _descriptor_phase1(self, A_D: np.ndarray, E_D: np.ndarray, e: np.ndarray
                           ) -> np.ndarray:
        """A strictly feasible (P_D, s_D) for {L < 0, 0 < P_D < I} (one small SDP)."""
        import cvxpy as cp

        k = A_D.shape[0]
        P = cp.Variable((k, k), symmetric=True)
        s = cp.Variable()
        lam = cp.Variable()
        M = A_D @ (P @ E_D.T + s * np.outer(e, e))
        cons = [-(M + M.T) >> lam * np.eye(k), P >> lam * np.eye(k), P << np.eye(k),
                lam <= 1.0]
        prob = cp.Problem(cp.Maximize(lam), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as err:
            raise PFCSolverError(f"descriptor phase I: solver failed: {err}") from err
        if prob.status not in ("optimal", "optimal_inaccurate") or lam.value is None \
                or lam.value <= 0:
            raise _InfeasibleStart("the descriptor LMI (Eq. 34) has no strictly feasible "
                                   f"point at the initial PFC (status {prob.status})")
        Pv, sv = np.asarray(P.value), float(np.asarray(s.value))
        return np.concatenate([_svec(0.5 * (Pv + Pv.T)), [sv]])

    # ------------------------------------------------------------ step 4 / 4'
    def _build_step4(self, su: _Setup) -> tuple[cp.Problem, cp.Variable, dict[str, Any]]:
        import cvxpy as cp

        n, m_a = su.n, su.m_a
        nfree = su.S.shape[1]
        xs = cp.Variable(nfree, name="x_s")
        t = cp.Variable(name="t")
        D = np.diag(su.free_scale)
        Hs = (su.H @ su.S @ D) / su.r_scale                 # scaled Eq. 33
        gs = (su.g + su.H @ su.s0) / su.r_scale
        # 1/||H x_k + g|| at the current iterate, so that t starts near 1 at every solve
        w_r = cp.Parameter(nonneg=True, name="w_r")
        cons = [cp.SOC(t, w_r * (Hs @ xs + gs))]           # ||H x + g|| <= t (Eq. 23/35)
        x_full = su.S @ D @ xs + su.s0
        pw = su.omega ** np.arange(m_a + 1)
        params: dict[str, Any] = {}
        if self.method == "descriptor":
            k = m_a + 1
            lin = (np.diag(pw) @ su.na_lin) / su.kappa
            c = lin @ x_full + (pw * su.na_0) / su.kappa    # row of A_D (Eq. 31)
            P_D = cp.Parameter((k, k), symmetric=True, name="P_D")
            s_D = cp.Parameter(name="s_D")
            e = np.zeros(k)
            e[-1] = 1.0
            E_D = np.eye(k)
            E_D[-1, -1] = 0.0
            X = P_D @ E_D.T + s_D * np.outer(e, e)
            M = _shift(k) @ X + np.outer(e, np.ones(1)) @ cp.reshape(c @ X, (1, k), order="C")
            cons.append(-(M + M.T) >> self.margin * np.eye(k))     # Eq. 36
            lead = su.na_lin[m_a] @ x_full + su.na_0[m_a]
            lead0 = su.kappa / su.omega ** m_a
            cons.append(lead / lead0 >= self.margin)              # Eq. 38
            params.update(P_D=P_D, s_D=s_D)
        else:
            m = m_a
            lin = (np.diag(pw[:m]) @ su.na_lin[:m]) / (su.b_lead * pw[m])
            c = lin @ x_full + (pw[:m] * su.na_0[:m]) / (su.b_lead * pw[m])
            P_a = cp.Parameter((m, m), symmetric=True, name="P_a")
            e = np.zeros(m)
            e[-1] = 1.0
            # P A + A' P with A = Shift - e c' (Eq. 15)
            M = P_a @ _shift(m) - cp.reshape(P_a @ e, (m, 1), order="C") @ \
                cp.reshape(c, (1, m), order="C")
            cons.append(-(M + M.T) >> self.margin * np.eye(m))     # Eq. 28
            params.update(P_a=P_a)
        # PFC stability (Eq. 29/37)
        cf = cp.multiply(su.omega ** (np.arange(n) - n), x_full[:n])
        P_f = cp.Parameter((n, n), symmetric=True, name="P_f")
        ef = np.zeros(n)
        ef[-1] = 1.0
        Mf = P_f @ _shift(n) - cp.reshape(P_f @ ef, (n, 1), order="C") @ \
            cp.reshape(cf, (1, n), order="C")
        cons.append(-(Mf + Mf.T) >> self.margin * np.eye(n))
        params["P_f"] = P_f
        params["w_r"] = w_r
        prob = cp.Problem(cp.Minimize(t), list(cons))
        if not prob.is_dpp():
            raise DesignError("internal: the Step-4 problem is not DPP")
        return prob, xs, params

    def _solve_step4(self, prob: cp.Problem, xs: cp.Variable, su: _Setup
                     ) -> tuple[np.ndarray | None, str, int, float]:
        import cvxpy as cp

        try:
            prob.solve(solver=cp.CLARABEL, **self.solver_options)
        except cp.error.SolverError as err:
            raise PFCSolverError(f"Clarabel failed in Step 4: {err}") from err
        st = prob.solver_stats
        it = int(st.num_iters or 0) if st is not None else 0
        secs = float(st.solve_time or 0.0) if st is not None else 0.0
        if prob.status not in ("optimal", "optimal_inaccurate") or xs.value is None:
            return None, prob.status, it, secs
        x_free = su.free_scale * np.asarray(xs.value)
        return su.S @ x_free + su.s0, prob.status, it, secs

    # ------------------------------------------------------------ evaluation
    def _lmi_values(self, su: _Setup, x_full: np.ndarray, y_a: np.ndarray,
                    y_f: np.ndarray) -> tuple[float, float, float]:
        c = self._na_scaled(su, x_full)
        if self.method == "descriptor":
            E_D, A_D, e = _descriptor_matrices(c)
            k = A_D.shape[0]
            P = _smat(y_a[:-1], k)
            L = _descriptor_L(A_D, E_D, e, P, float(y_a[-1]))
        else:
            A = _companion(c)
            P = _smat(y_a, A.shape[0])
            L = P @ A + A.T @ P
        Af = _companion(self._df_scaled(su, x_full))
        Pf = _smat(y_f, Af.shape[0])
        Lf = Pf @ Af + Af.T @ Pf
        pmin = min(float(np.min(np.linalg.eigvalsh(P))), float(np.min(np.linalg.eigvalsh(Pf))))
        return (float(np.max(np.linalg.eigvalsh(L))), float(np.max(np.linalg.eigvalsh(Lf))),
                pmin)

    # ------------------------------------------------------------ public
    def design(self, gp_num: Coeffs, gp_den: Coeffs,
               gr_num: Coeffs, gr_den: Coeffs,
               gf0_num: Coeffs, gf0_den: Coeffs,
               d: Coeffs | None = None,
               freqs_hz: Coeffs = PAPER_FREQS_HZ) -> PFCResult:
        """Design the PFC from an initial PFC ``Gf0`` (Steps 0-5 / 1'-4').

        Parameters
        ----------
        gp_num, gp_den : sequence of float
            Plant Gp (descending powers of s); relative degree >= 1.
        gr_num, gr_den : sequence of float
            Desired model Gr (Step 0a).
        gf0_num, gf0_den : sequence of float
            Initial PFC (Step 0c); its degree sets n, m = n - 1. The conventional method
            keeps its leading numerator coefficient b_{n-1}.
        d : sequence of float, optional
            Weight denominator (Step 0d); default ``gf0_den``. Degree n, Hurwitz.
        freqs_hz : sequence of float
            Reference frequencies [Hz] (Step 0e), at least n distinct, all > 0.

        Returns
        -------
        PFCResult

        Raises
        ------
        InitialPFCError
            Gf0 unstable, or Ga0 = Gp + Gf0 not ASPR (relative degree, minimum phase,
            leading coefficient).
        ConfigError
            Malformed polynomials or frequencies.
        PFCSolverError
            The solver raised.
        """
        t_start = time.perf_counter()
        gp = _check_tf("Gp", gp_num, gp_den)
        gr = _check_tf("Gr", gr_num, gr_den)
        gf0 = _check_tf("Gf0", gf0_num, gf0_den)
        n = gf0[1].size - 1
        if n < 1:
            raise ConfigError(f"initial PFC order n (={n}) must be >= 1")
        if gp[1].size - gp[0].size < 1:
            raise ConfigError(f"Gp relative degree (={gp[1].size - gp[0].size}) must be "
                              ">= 1 for a PFC of relative degree 1 to give Ga relative degree 1")
        dd = as_poly("d", gf0[1] if d is None else d)
        if dd.size - 1 != n:
            raise ConfigError(f"d degree (={dd.size - 1}) must equal the PFC order n (={n})")
        if not _hurwitz(dd)[0]:
            raise ConfigError(f"d (={list(dd)!r}) must be Hurwitz")
        freqs = np.asarray(freqs_hz, dtype=float)
        if freqs.ndim != 1 or freqs.size < n or not np.all(np.isfinite(freqs)) \
                or np.any(freqs <= 0) or np.unique(freqs).size != freqs.size:
            raise ConfigError(f"freqs_hz (={list(np.atleast_1d(freqs))!r}) must be at least "
                              f"n (={n}) distinct finite frequencies > 0 Hz")
        x0 = _x_from_pfc(gf0[0], gf0[1], n)
        self._check_initial(gp, gf0)

        su = self._setup(gp, gr, dd, freqs, n, x0)
        if self.shortcut:
            res = self._closed_form(gp, gr, su, x0, t_start)
            if res is not None:
                return res
        t_setup = time.perf_counter()
        prob, xs, params = self._build_step4(su)
        setup_seconds = time.perf_counter() - t_setup

        def J_of(x: np.ndarray) -> float:
            r = su.H @ x + su.g
            return float(r @ r)

        x = x0
        J_hist = [J_of(x)]
        t_hist = [time.perf_counter() - t_start]
        statuses: list[str] = []
        solver_iters = 0
        solve_secs = 0.0
        newton = 0
        status = "iteration_limit"
        message = ""
        try:
            y_a, it_a = self._centre_min_phase(su, x, None)
            y_f, it_f = self._centre_pfc(su, x, None)
            newton += it_a + it_f
        except _InfeasibleStart as err:
            return self._finish(gp, gr, su, x, x, J_hist, 0, "infeasible_start", str(err),
                                None, None, statuses, solver_iters, solve_secs, setup_seconds,
                                newton, t_start, t_hist)
        used = (y_a, y_f)
        k_done = 0
        for k in range(1, self.max_iterations + 1):
            self._set_params(su, params, y_a, y_f, x)
            x_new, st, it, secs = self._solve_step4(prob, xs, su)
            statuses.append(st)
            solver_iters += it
            solve_secs += secs
            if x_new is None:
                if k == 1 and st.startswith("infeasible"):
                    status, message = "infeasible_start", f"Step 4 at the initial PFC: {st}"
                else:
                    status, message = "solver_failure", f"Step 4 iteration {k}: {st}"
                break
            if st != "optimal" and not self._verified(su, x_new, y_a, y_f):
                status, message = "solver_failure", (
                    f"Step 4 iteration {k}: {st} and the LMIs do not hold at its point")
                break
            J_new = J_of(x_new)
            if J_new > J_hist[-1] * (1.0 + 1e-6):
                status, message = "solver_failure", (
                    f"Step 4 iteration {k}: {st}, J increased ({J_hist[-1]:.6g} -> "
                    f"{J_new:.6g})")
                break
            if J_new > J_hist[-1]:
                # no decrease beyond the solver's tolerance: keep the previous iterate
                status = "converged"
                break
            used = (y_a, y_f)
            x = x_new
            J_hist.append(J_new)
            t_hist.append(time.perf_counter() - t_start)
            k_done = k
            if J_hist[-2] - J_new <= self.rtol * J_new:
                status = "converged"
                break
            if k == self.max_iterations:
                break
            # Steps 2/2' and 3 at the new point, from the previous (still feasible) P
            try:
                y_a, it_a = self._centre_again(self._centre_min_phase, su, x, y_a)
                y_f, it_f = self._centre_again(self._centre_pfc, su, x, y_f)
            except DesignError as err:
                status, message = "solver_failure", f"normalisation after iteration {k}: {err}"
                break
            newton += it_a + it_f
        return self._finish(gp, gr, su, x, x0, J_hist, k_done, status, message, *used,
                            statuses, solver_iters, solve_secs, setup_seconds, newton, t_start,
                            t_hist)

    def _verified(self, su: _Setup, x: np.ndarray, y_a: np.ndarray, y_f: np.ndarray
                  ) -> bool:
        """An inaccurate solve is accepted only if its point passes the LMIs (Eqs.
        28/36 and 29/37) and Eq. 38 evaluated in numpy."""
        lm, lf, pm = self._lmi_values(su, x, y_a, y_f)
        lead = float((su.na_lin @ x + su.na_0)[su.m_a])
        return lm < 0 and lf < 0 and pm > 0 and lead > 0

    def _closed_form(self, gp: _Poly, gr: _Poly, su: _Setup, x0: np.ndarray, t_start: float
                     ) -> PFCResult | None:
        Hf = su.H @ su.S
        x = su.S @ least_squares_pfc(Hf, su.g + su.H @ su.s0) + su.s0
        num, den = _pfc_from_x(x, su.n)
        na = su.na_lin @ x + su.na_0
        lead0 = su.kappa / su.omega ** su.m_a
        if not (_hurwitz(den)[0] and _hurwitz(_desc(na))[0]
                and na[su.m_a] >= self.margin * lead0):
            return None
        try:
            y_a, _ = self._centre_min_phase(su, x, None)
            y_f, _ = self._centre_pfc(su, x, None)
        except DesignError:
            return None
        r = su.H @ x0 + su.g
        r1 = su.H @ x + su.g
        res = self._finish(gp, gr, su, x, x0, [float(r @ r), float(r1 @ r1)], 0, "converged",
                           "closed-form least-squares point is feasible, hence optimal",
                           y_a, y_f, [], 0, 0.0, 0.0, 0, t_start)
        return replace(res, method="closed-form")

    @staticmethod
    def _centre_again(centre: Callable[[_Setup, np.ndarray, np.ndarray | None],
                                       tuple[np.ndarray, int]],
                      su: _Setup, x: np.ndarray, y_prev: np.ndarray
                      ) -> tuple[np.ndarray, int]:
        # The previous P satisfies the LMI at the new x with the margin (Step 4); if the
        # solver's tolerance ate the margin, restart from a fresh feasible point.
        try:
            return centre(su, x, y_prev)
        except DesignError:
            return centre(su, x, None)

    def _set_params(self, su: _Setup, params: dict[str, Any], y_a: np.ndarray, y_f: np.ndarray,
                    x: np.ndarray) -> None:
        r = float(np.linalg.norm(su.H @ x + su.g)) / su.r_scale
        params["w_r"].value = 1.0 / max(r, 1e-12)
        if self.method == "descriptor":
            k = su.m_a + 1
            params["P_D"].value = _smat(y_a[:-1], k)
            params["s_D"].value = float(y_a[-1])
        else:
            params["P_a"].value = _smat(y_a, su.m_a)
        params["P_f"].value = _smat(y_f, su.n)

    def _check_initial(self, gp: tuple[np.ndarray, np.ndarray],
                       gf0: tuple[np.ndarray, np.ndarray]) -> None:
        ok, poles = _hurwitz(gf0[1])
        if not ok:
            raise InitialPFCError(
                f"initial PFC is unstable: pole(s) {np.round(poles[poles.real >= 0], 6).tolist()}"
                " in the closed right half plane (Step 0c needs a stable Gf0)")
        na = augmented_numerator(gp[0], gp[1], gf0[0], gf0[1])
        rel = (gp[1].size - 1 + gf0[1].size - 1) - (na.size - 1)
        if rel != 1:
            raise InitialPFCError(f"Ga0 = Gp + Gf0 has relative degree {rel}; ASPR condition "
                                  "I needs 1 (PFC numerator degree must be n - 1)")
        if na[0] <= 0:
            raise InitialPFCError(f"Ga0 leading coefficient b_am (={na[0]:.6g}) must be > 0 "
                                  "(ASPR condition III)")
        ok, zeros = _hurwitz(na)
        if not ok:
            raise InitialPFCError(
                "Ga0 = Gp + Gf0 is not minimum phase (ASPR condition II): zero(s) "
                f"{np.round(zeros[zeros.real >= 0], 6).tolist()} in the closed right half plane")

    def _finish(self, gp: _Poly, gr: _Poly, su: _Setup, x: np.ndarray, x0: np.ndarray,
                J_hist: Sequence[float], iterations: int, status: str, message: str,
                y_a: np.ndarray | None, y_f: np.ndarray | None, statuses: Sequence[str],
                solver_iters: int, solve_secs: float, setup_seconds: float, newton: int,
                t_start: float, t_hist: Coeffs = ()) -> PFCResult:
        num, den = _pfc_from_x(x, su.n)
        witness = None
        if y_a is None or y_f is None:
            lm, lf, pm = float("nan"), float("nan"), float("nan")
        else:
            lm, lf, pm = self._lmi_values(su, x, y_a, y_f)
            desc = self.method == "descriptor"
            k = su.m_a + 1 if desc else su.m_a
            P = _smat(y_a[:-1] if desc else y_a, k)
            witness = LMIWitness(
                "descriptor" if desc else "lyapunov", su.omega,
                tuple(float(v) for v in self._na_scaled(su, x)),
                tuple(tuple(float(v) for v in r) for r in P),
                float(y_a[-1]) if desc else float("nan"),
                tuple(float(v) for v in self._df_scaled(su, x)),
                tuple(tuple(float(v) for v in r) for r in _smat(y_f, su.n)))
        cert = aspr_certificate(gp[0], gp[1], num, den, lm, lf, pm)
        stats = SolverStats("CLARABEL", len(statuses), solve_secs, setup_seconds,
                            solver_iters, newton, tuple(statuses))
        try:
            offset = steady_state_offset(gp[0], gp[1], num, den)
        except DesignError:
            offset = float("nan")
        return PFCResult(self.method, tuple(float(v) for v in num), tuple(float(v) for v in den),
                         J_hist[-1], tuple(J_hist), iterations, status,
                         fitting_rate(gp[0], gp[1], num, den, gr[0], gr[1]), cert, stats,
                         time.perf_counter() - t_start, offset, message,
                         tuple(t_hist), witness)


class _InfeasibleStart(DesignError):
    pass
