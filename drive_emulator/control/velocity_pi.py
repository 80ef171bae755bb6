"""The velocity loop of the drive: a PI on the backward-difference velocity.

    v[k] = (y[k] - y[k-1]) / T                 measured velocity (y: the position)
    e[k] = r[k] - v[k]                         r: the velocity demand
    I[k] = I[k-1] + T e[k]                     backward-Euler integral
    u[k] = Kp (e[k] + Ki I[k])                 =  Kp (1 + Ki T z / (z - 1)) e

Realisation with states ``[I[k-1], y[k-1]]`` (inputs ``[r, y, v]``, v unused)::

    u   = Kp Ki I[k-1] + g y[k-1] + Kp (1 + Ki T) r - g y,     g = Kp (1 + Ki T) / T
    I'  = I[k-1] + T r - y + y[k-1],    y' = y

Seen from the position y the law is C(z) = Kp ((1 + Ki T) z - 1) / (T z): the
integrator of the velocity error cancels against the differentiation, so the loop's
characteristic polynomial (``fb_num``, ``fb_den``, the drive's stability check on the
declared model) has one root fewer than the realisation has states. The state it lacks
is I + y, which moves only with the integral of the demand: the position, which a
velocity loop leaves free (``docs/velocity-loop.md``). Anti-windup: integrator
clamping, I is held in a sample whose command is saturated.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from drive_emulator.control.base import (LinearRealization, Structure, check_param_set,
                                         register_structure, require_param)
from protocol.paramset import Structure as ParamStructure

PARAM_NAMES: tuple[str, ...] = ParamStructure.VELOCITY_PI.param_names   # protocol.paramset


def validate(params: Mapping[str, float], Ts: float) -> None:
    """Kp > 0 finite, Ki >= 0 finite [1/s].

    Raises
    ------
    ConfigError / UnknownNameError
        A missing, unknown, non-finite or out-of-range value (named).
    """
    check_param_set(params, PARAM_NAMES, "velocity-pi")
    require_param(params, "Kp", 0.0, 1e12, lo_open=True)
    require_param(params, "Ki", 0.0, 1e9)


def build(params: Mapping[str, float], Ts: float) -> LinearRealization:
    """The realisation of the module docstring."""
    Kp, Ki = (float(params[n]) for n in PARAM_NAMES)
    T = float(Ts)
    g = Kp * (1.0 + Ki * T) / T
    Ac = np.array([[1.0, 1.0], [0.0, 0.0]])
    Bc = np.array([[T, -1.0, 0.0], [0.0, 1.0, 0.0]])
    Cc = np.array([Kp * Ki, g])
    Dc = np.array([Kp * (1.0 + Ki * T), -g, 0.0])
    return LinearRealization(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, hold=np.array([1.0, 0.0]),
                             fb_num=np.array([g, -Kp / T]), fb_den=np.array([1.0, 0.0]))


STRUCTURE = Structure(name="velocity-pi", param_names=PARAM_NAMES, validate=validate,
                      build=build, kind="linear", loop="velocity",
                      description="PI on the backward-difference velocity")
register_structure(STRUCTURE)
