"""The digital 2DOF PID of Urakawa sec. 4.2 (Fig. 18/20).

    u = Kp [ Ki T (z + 1) / (2 (z - 1)) (r - y) + ((1 - alpha) r - y)
             + Kd (z - 1) / (T z) ((1 - beta) r - y) ]

trapezoidal integrator, backward-difference derivative. Over the common denominator
z (z - 1) the law is u = (num_r r - num_y y) / (z (z - 1)) with (h = Ki T / 2,
g = Kd / T)::

    num(a, b) = Kp [ h z (z + 1) + (1 - a) z (z - 1) + g (1 - b) (z - 1)^2 ]
    num_r = num(alpha, beta),   num_y = num(0, 0)

realised as ONE two-state system shared by both paths
(:func:`drive_emulator.control.base.shared_realization`): the integrator and the
one-sample memory of the derivative. Anti-windup: integrator clamping. Any finite set
is accepted when the loop with the declared model is stable; a set change is bumpless
(the drive sets the new states so that the command continues,
:func:`drive_emulator.control.base.rest_state`).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from drive_emulator.control.base import (LinearRealization, Structure, register_structure,
                                         require_finite_params, shared_realization)
from protocol.paramset import Structure as ParamStructure

PARAM_NAMES: tuple[str, ...] = ParamStructure.PID.param_names   # protocol.paramset


def validate(params: Mapping[str, float], Ts: float) -> None:
    """The whole set, finite values.

    Raises
    ------
    ConfigError / UnknownNameError
        A missing, unknown or non-finite value (named).
    """
    require_finite_params(params, PARAM_NAMES, "pid")


def polynomials(params: Mapping[str, float], Ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(num_r, num_y, den) of the module docstring, descending powers of z."""
    Kp, Ki, Kd, alpha, beta = (float(params[n]) for n in PARAM_NAMES)
    h = Ki * Ts / 2.0       # trapezoidal integrator gain
    g = Kd / Ts             # backward-difference derivative gain

    def num(a: float, b: float) -> np.ndarray:
        return Kp * (h * np.array([1.0, 1.0, 0.0]) + (1.0 - a) * np.array([1.0, -1.0, 0.0])
                     + g * (1.0 - b) * np.array([1.0, -2.0, 1.0]))
    return num(alpha, beta), num(0.0, 0.0), np.array([1.0, -1.0, 0.0])


def build(params: Mapping[str, float], Ts: float) -> LinearRealization:
    """The realisation of the module docstring (inputs ``[r, y, v]``, v unused)."""
    return shared_realization(*polynomials(params, Ts))


STRUCTURE = Structure(name="pid", param_names=PARAM_NAMES, validate=validate, build=build,
                      kind="linear", description="Urakawa sec. 4.2 digital 2DOF PID")
register_structure(STRUCTURE)
