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

from protocol.errors import ConfigError, DesignError, UnknownNameError

__all__ = ["LinearRealization", "SampleController", "Structure", "register_structure",
           "get_structure", "structure_names", "closed_loop_poly", "check_stability",
           "check_param_set", "require_param"]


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
    description : str
    """

    name: str
    param_names: tuple[str, ...]
    validate: Callable[[Mapping[str, float], float], None]
    build: Callable[[Mapping[str, float], float], Any]
    kind: str = "linear"
    description: str = ""


_STRUCTURES: dict[str, Structure] = {}
_LAZY: dict[str, str] = {"lpp": "drive_emulator.control.lpp",
                         "pid": "drive_emulator.control.pid",
                         "sac": "drive_emulator.control.sac_structure"}


def register_structure(s: Structure) -> None:
    """Add (or replace) a structure in the registry."""
    if s.kind not in ("linear", "sample"):
        raise ConfigError(f"structure kind (={s.kind!r}) must be 'linear' or 'sample'")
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


def closed_loop_poly(fb_num: np.ndarray, fb_den: np.ndarray, plant_num: np.ndarray,
                     plant_den: np.ndarray, delay_samples: int) -> np.ndarray:
    """gamma(z) = den_C(z) den_P(z) z^n + num_C(z) num_P(z)  (Eq. 8 with the delay)."""
    a = np.polymul(np.polymul(fb_den, plant_den),
                   np.r_[1.0, np.zeros(int(delay_samples))])
    b = np.polymul(fb_num, plant_num)
    return np.polyadd(a, b)


def check_stability(real: LinearRealization, plant_num: np.ndarray, plant_den: np.ndarray,
                    delay_samples: int) -> float:
    """Max |root| of the closed-loop characteristic polynomial; DesignError when >= 1.

    Raises
    ------
    DesignError
        ``closed loop unstable on the declared model: max |pole| = ...``.
    """
    gamma = closed_loop_poly(real.fb_num, real.fb_den, plant_num, plant_den, delay_samples)
    gamma = np.trim_zeros(gamma, "f")
    roots = np.roots(gamma) if gamma.size > 1 else np.zeros(0)
    if not np.all(np.isfinite(roots)):
        raise DesignError("closed-loop characteristic polynomial has non-finite roots")
    rmax = float(np.max(np.abs(roots))) if roots.size else 0.0
    if rmax >= 1.0:
        raise DesignError(f"closed loop unstable on the declared model: max |pole| = "
                          f"{rmax:.6g} (must be < 1)")
    return rmax
