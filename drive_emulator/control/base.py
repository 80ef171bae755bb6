"""Controller structures: the linear realisation every loop compiles to, the registry,
and the closed-loop stability check on the declared model.

A *structure* (``"lpp"``, ``"pid"``, ``"sac"``) turns a validated parameter set into
a controller. Two kinds exist:

* linear structures return a :class:`LinearRealization` (a discrete state space with
  inputs ``[r, y, v]``: total reference, measured position, and the output of an external
  per-sample controller, unused for linear structures). The stepper runs it exactly,
  per sample or, when nothing nonlinear is active, block-wise as one LTI closed loop;
* per-sample (nonlinear, e.g. adaptive) structures return an object with
  ``step(r: float, y: float) -> float`` and ``reset() -> None``; the stepper calls it once
  per servo sample (slow path only). The SAC law (``drive_emulator/control/sac.py``)
  plugs in here: a module that calls :func:`register_structure` with a
  :class:`Structure` whose ``build`` returns such an object (``kind = "sample"``).

Anti-windup: integrator clamping (conditional integration). Each realisation marks its
integrator states in ``hold``; in a sample whose command is saturated those states keep
their value instead of integrating. When the command is not saturated nothing changes,
so the loop stays linear (the condition of the block-wise fast path).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from protocol.errors import ConfigError, UnknownNameError

__all__ = ["LinearRealization", "SampleController", "Structure", "register_structure",
           "get_structure", "structure_names", "closed_loop_poly", "shared_realization",
           "rest_state", "check_param_set", "require_param", "require_finite_params"]


@dataclass(frozen=True, eq=False)
class LinearRealization:
    """A linear digital controller  x' = Ac x + Bc w,  u = Cc x + Dc w,  w = [r, y, v].

    Attributes
    ----------
    Ac : (nc, nc) array;  Bc : (nc, 3) array;  Cc : (nc,) array;  Dc : (3,) array
    hold : (nc,) array of 0/1
        Integrator states, held during a saturated sample (anti-windup).
    fb_num, fb_den : arrays
        Feedback transfer function C(z) = -U(z)/Y(z), descending powers of z, for the
        characteristic polynomial (Eq. 8).
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    hold: np.ndarray
    fb_num: np.ndarray
    fb_den: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.Ac.shape[0])


class SampleController(Protocol):
    """A per-sample controller (e.g. SAC): ``u = step(r, y)`` once per servo sample."""

    def step(self, r: float, y: float) -> float: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class Structure:
    """A controller structure.

    Attributes
    ----------
    name : str
    param_names : tuple of str
        The complete parameter set (never applied piecemeal).
    validate : callable(params, Ts) -> None
        Finite / range checks; raises :class:`ConfigError` naming the value.
    build : callable(params, Ts) -> LinearRealization | SampleController
    kind : "linear" | "sample"
    loop : "position" | "velocity"
        The loop a set of this structure closes: its reference is the position or the
        velocity demand (the measured input is the position in both).
    description : str
    """

    name: str
    param_names: tuple[str, ...]
    validate: Callable[[Mapping[str, float], float], None]
    build: Callable[[Mapping[str, float], float], Any]
    kind: str = "linear"
    loop: str = "position"
    description: str = ""


_STRUCTURES: dict[str, Structure] = {}
_LAZY: dict[str, str] = {"lpp": "drive_emulator.control.lpp",
                         "pid": "drive_emulator.control.pid",
                         "sac": "drive_emulator.control.sac_structure",
                         "velocity-pi": "drive_emulator.control.velocity_pi"}


def register_structure(s: Structure) -> None:
    """Add (or replace) a structure in the registry."""
    if s.kind not in ("linear", "sample"):
        raise ConfigError(f"structure kind (={s.kind!r}) must be 'linear' or 'sample'")
    if s.loop not in ("position", "velocity"):
        raise ConfigError(f"structure loop (={s.loop!r}) must be 'position' or 'velocity'")
    _STRUCTURES[s.name] = s


def get_structure(name: str) -> Structure:
    """The registered structure ``name`` (imports its module on first use).

    Raises
    ------
    UnknownNameError
        No such structure.
    """
    if name not in _STRUCTURES and name in _LAZY:
        import importlib

        try:
            importlib.import_module(_LAZY[name])
        except ImportError as err:
            raise UnknownNameError(f"structure {name!r} is not available ({err})") from err
    if name not in _STRUCTURES:
        raise UnknownNameError(f"unknown controller structure {name!r}; allowed: "
                               f"{sorted(set(_STRUCTURES) | set(_LAZY))}")
    return _STRUCTURES[name]


def structure_names() -> tuple[str, ...]:
    return tuple(sorted(set(_STRUCTURES) | set(_LAZY)))


def require_param(params: Mapping[str, float], name: str, lo: float = -math.inf,
                  hi: float = math.inf, lo_open: bool = False, hi_open: bool = False) -> float:
    """``float(params[name])`` checked finite and in the range; else :class:`ConfigError`."""
    v = params[name]
    try:
        fv = float(v)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name} (={v!r}) must be a real number") from err
    lo_s = "(" if lo_open else "["
    hi_s = ")" if hi_open else "]"
    rng = f"{lo_s}{lo:g}, {hi:g}{hi_s}"
    if not math.isfinite(fv):
        raise ConfigError(f"{name} (={v!r}) must be finite, in {rng}")
    if fv < lo or fv > hi or (lo_open and fv == lo) or (hi_open and fv == hi):
        raise ConfigError(f"{name} (={fv!r}) must be in {rng}")
    return fv


def check_param_set(params: Mapping[str, float], names: tuple[str, ...],
                    structure: str) -> None:
    """The set has exactly ``names``: no missing, no unknown keys."""
    if not isinstance(params, Mapping):
        raise ConfigError(f"a parameter set must be a mapping name -> value, got "
                          f"{type(params).__name__}")
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise UnknownNameError(f"unknown parameter(s) {unknown} for structure "
                               f"{structure!r}; allowed: {list(names)}")
    missing = [n for n in names if n not in params]
    if missing:
        raise ConfigError(f"parameter set for {structure!r} lacks {missing} (a set is "
                          f"applied whole, never piecemeal)")


def require_finite_params(params: Mapping[str, float], names: tuple[str, ...],
                          structure: str) -> tuple[float, ...]:
    """The whole set, each value a finite real number (no range: whatever the
    realisation can run is accepted, stability on the declared model decides)."""
    check_param_set(params, names, structure)
    return tuple(require_param(params, n) for n in names)


def _trim(c: np.ndarray) -> np.ndarray:
    c = np.trim_zeros(np.asarray(c, dtype=float), "f")
    return c if c.size else np.zeros(1)


def shared_realization(num_r: np.ndarray, num_y: np.ndarray, den: np.ndarray
                       ) -> LinearRealization:
    """The 2DOF law u = (num_r r - num_y y) / den as ONE minimal state space.

    Both paths share the states of ``den`` (degree m, m states), so the realised loop
    has exactly the poles of the designed one: a feedforward pole is never a state of
    its own (an unstable controller pole, e.g. the PZC's -az with |az| > 1, is then a
    pole the closed loop moves, not a free-running filter).

    When ``den`` has a simple root at z = 1 (integral action), it is split off::

        u = d_r r - d_y y + I + C_q x_q,     I[k+1] = I[k] + rho_r r[k] - rho_y y[k]
        rho = num'(1) / q(1),  den = (z - 1) q(z)

    with the rest S(z)/q(z) in observer canonical form (states x_q); the integrator I
    is the state held during a saturated sample (anti-windup). Without a simple root at
    1 the whole law is in observer canonical form, and a repeated root at 1 holds every
    state.

    Parameters
    ----------
    num_r, num_y, den : array_like
        Descending powers of z, degrees <= deg den (causal), den not zero.
    """
    d = _trim(den)
    if d[0] == 0.0 or not np.all(np.isfinite(d)):
        raise ConfigError(f"controller denominator (={list(den)!r}) must be finite, non-zero")
    m = d.size - 1
    nr, ny = _trim(num_r), _trim(num_y)
    for name, v in (("num_r", nr), ("num_y", ny)):
        if v.size - 1 > m:
            raise ConfigError(f"controller {name} has degree {v.size - 1} > {m}: not causal")
        if not np.all(np.isfinite(v)):
            raise ConfigError(f"controller {name} (={v.tolist()!r}) must be finite")
    nr = np.r_[np.zeros(m + 1 - nr.size), nr] / d[0]
    ny = np.r_[np.zeros(m + 1 - ny.size), ny] / d[0]
    d = d / d[0]
    nr, ny, d = _cancel_common(nr, ny, d)
    m = d.size - 1
    Dc = np.array([nr[0], -ny[0], 0.0])
    rr, ry = nr - nr[0] * d, ny - ny[0] * d            # strictly proper remainders
    rr, ry = rr[1:], ry[1:]                            # degree <= m - 1, length m
    scale = max(1.0, float(np.max(np.abs(d))))
    split = bool(m >= 1 and abs(np.polyval(d, 1.0)) <= 1e-12 * scale)
    if split:
        q, _ = np.polydiv(d, [1.0, -1.0])
        q1 = float(np.polyval(q, 1.0))
        split = bool(abs(q1) > 1e-9 * max(1.0, float(np.max(np.abs(q)))))
    if split:
        rho_r, rho_y = np.polyval(rr, 1.0) / q1, np.polyval(ry, 1.0) / q1
        # S = (R - rho q) / (z - 1), exact: R(1) = rho q(1)
        sr = np.polydiv(np.polysub(rr, rho_r * q), [1.0, -1.0])[0] if m > 1 else np.zeros(0)
        sy = np.polydiv(np.polysub(ry, rho_y * q), [1.0, -1.0])[0] if m > 1 else np.zeros(0)
        Aq, Bq, Cq = _observer(q, sr, sy)
        n = m
        Ac = np.zeros((n, n))
        Ac[0, 0] = 1.0
        Ac[1:, 1:] = Aq
        Bc = np.zeros((n, 3))
        Bc[0, :2] = [rho_r, -rho_y]
        Bc[1:, :2] = Bq
        Cc = np.r_[1.0, Cq]
        hold = np.r_[1.0, np.zeros(n - 1)]
    else:
        Ac, Bq, Cc = _observer(d, rr, ry)
        Bc = np.zeros((m, 3))
        Bc[:, :2] = Bq
        repeated = m >= 2 and abs(np.polyval(d, 1.0)) <= 1e-12 * scale
        hold = np.ones(m) if repeated else np.zeros(m)
    return LinearRealization(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, hold=hold, fb_num=ny.copy(),
                             fb_den=d.copy())


def _cancel_common(nr: np.ndarray, ny: np.ndarray, d: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Divide out the roots of ``d`` that are roots of both numerators (a PID with
    Ki = 0 has no integrator; its pole at z = 1 would be a state nothing drives), so the
    realisation is minimal. Same length m + 1 in, shorter out."""
    while d.size > 1:
        for p in np.roots(d):
            p = complex(p)
            if abs(p.imag) > 1e-9 * max(1.0, abs(p)):
                factor = np.real(np.poly([p, p.conjugate()]))
            else:
                factor = np.array([1.0, -p.real])
            k = factor.size - 1
            if d.size - 1 < k:
                continue
            scale = max(1.0, abs(p)) ** (d.size - 1)
            # relative to each numerator's own size: a gain scaled by 1e-100 has the
            # same factors as the unscaled one
            small = all(abs(np.polyval(c, p)) <= 1e-12 * scale * float(np.max(np.abs(c)))
                        for c in (nr, ny))
            if small:
                d = np.polydiv(d, factor)[0]
                nr = np.polydiv(nr, factor)[0] if nr.size > k else np.zeros(1)
                ny = np.polydiv(ny, factor)[0] if ny.size > k else np.zeros(1)
                nr = np.r_[np.zeros(d.size - nr.size), nr][-d.size:]
                ny = np.r_[np.zeros(d.size - ny.size), ny][-d.size:]
                break
        else:
            break
    return nr, ny, d


def _observer(q: np.ndarray, sr: np.ndarray, sy: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observer canonical form of (sr r - sy y) / q, q monic of degree k, sr and sy of
    degree < k (given with k coefficients, or fewer)."""
    k = q.size - 1
    A = np.zeros((k, k))
    if k:
        A[:, 0] = -q[1:]
        A[np.arange(k - 1), np.arange(1, k)] = 1.0
    B = np.zeros((k, 2))
    if k:
        B[:, 0] = np.r_[np.zeros(k - sr.size), sr] if sr.size else 0.0
        B[:, 1] = -(np.r_[np.zeros(k - sy.size), sy] if sy.size else 0.0)
    C = np.zeros(k)
    if k:
        C[0] = 1.0
    return A, B, C


def rest_state(real: LinearRealization, w: np.ndarray, u: float) -> np.ndarray:
    """A controller state that outputs ``u`` for the inputs ``w = [r, y, v]`` and keeps
    every state that is not an integrator at rest: (I - Ac) x = Bc w on those rows,
    Cc x + Dc w = u (least squares when that system is not square).

    At standstill this is the state the designed loop has at rest there, so a set
    taken over (or enabled) at rest behaves exactly as its design predicts; the command
    does not jump.
    """
    n = real.n_states
    if n == 0:
        return np.zeros(0)
    w = np.asarray(w, dtype=float)
    free = real.hold == 0.0
    M = np.vstack([(np.eye(n) - real.Ac)[free], real.Cc[None, :]])
    b = np.r_[(real.Bc @ w)[free], u - real.Dc @ w]
    x, *_ = np.linalg.lstsq(M, b, rcond=None)
    return x


def closed_loop_poly(fb_num: np.ndarray, fb_den: np.ndarray, plant_num: np.ndarray,
                     plant_den: np.ndarray, delay_samples: int) -> np.ndarray:
    """gamma(z) = den_C(z) den_P(z) z^n + num_C(z) num_P(z)  (Eq. 8 with the delay)."""
    a = np.polymul(np.polymul(fb_den, plant_den),
                   np.r_[1.0, np.zeros(int(delay_samples))])
    b = np.polymul(fb_num, plant_num)
    return np.asarray(np.polyadd(a, b), dtype=float)
