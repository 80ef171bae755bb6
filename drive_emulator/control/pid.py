"""The digital 2DOF PID of Urakawa sec. 4.2 (Fig. 18/20).

    u = Kp [ Ki T (z + 1) / (2 (z - 1)) (r - y) + ((1 - alpha) r - y)
             + Kd (z - 1) / (T z) ((1 - beta) r - y) ]

trapezoidal integrator, backward-difference derivative. Realisation with states
``[I[k-1], r[k-1], y[k-1]]``::

    I[k] = I[k-1] + (Ki T / 2) (e[k] + e[k-1]),   e = r - y
    D[k] = (Kd / T) ((1 - beta)(r[k] - r[k-1]) - (y[k] - y[k-1]))
    u[k] = Kp (I[k] + (1 - alpha) r[k] - y[k] + D[k])

Anti-windup: integrator clamping, I is held in a sample whose command is saturated. The derivative uses the signals, not (1 - beta) r - y, so a new alpha /
beta takes over without a derivative kick.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from protocol.paramset import Structure as ParamStructure
from drive_emulator.control.base import (LinearRealization, Structure, check_param_set,
                                         register_structure, require_param)

PARAM_NAMES: tuple[str, ...] = ParamStructure.PID.param_names   # protocol.paramset


def validate(params: Mapping[str, float], Ts: float) -> None:
    """Kp in (0, 1e9], Ki in [0, 1e6] 1/s, Kd in [0, 1e3] s, alpha, beta in [-100, 100].

    Raises
    ------
    ConfigError
        Naming the offending value and its range.
    """
    check_param_set(params, PARAM_NAMES, "pid")
    require_param(params, "Kp", 0.0, 1e9, lo_open=True)
    require_param(params, "Ki", 0.0, 1e6)
    require_param(params, "Kd", 0.0, 1e3)
    require_param(params, "alpha", -100.0, 100.0)
    require_param(params, "beta", -100.0, 100.0)


def build(params: Mapping[str, float], Ts: float) -> LinearRealization:
    """The realisation of the module docstring (inputs ``[r, y, v]``, v unused)."""
    Kp, Ki, Kd, alpha, beta = (float(params[n]) for n in PARAM_NAMES)
    h = Ki * Ts / 2.0       # trapezoidal integrator gain
    g = Kd / Ts             # backward-difference derivative gain
    Cc = Kp * np.array([1.0, h - g * (1.0 - beta), -h + g])
    Dc = Kp * np.array([h + 1.0 - alpha + g * (1.0 - beta), -h - 1.0 - g, 0.0])
    Ac = np.array([[1.0, h, -h], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    Bc = np.array([[h, -h, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    hold = np.array([1.0, 0.0, 0.0])
    # C(z) = Kp [h (z+1)/(z-1) + 1 + g (z-1)/z] = Kp [h z(z+1) + z(z-1) + g (z-1)^2]/(z(z-1))
    fb_num = Kp * (h * np.array([1.0, 1.0, 0.0]) + np.array([1.0, -1.0, 0.0])
                   + g * np.array([1.0, -2.0, 1.0]))
    fb_den = np.array([1.0, -1.0, 0.0])
    return LinearRealization(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, hold=hold, fb_num=fb_num,
                             fb_den=fb_den)


STRUCTURE = Structure(name="pid", param_names=PARAM_NAMES, validate=validate, build=build,
                      kind="linear", description="Urakawa sec. 4.2 digital 2DOF PID")
register_structure(STRUCTURE)
