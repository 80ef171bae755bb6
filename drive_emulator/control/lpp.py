"""The LPP-structured digital controller of Urakawa Fig. 6, with its feedforward (Eq. 15).

    u = Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)) (r - y)  -  Kpz (dz z + ez) / (z + az) r

``dz``, ``ez`` are the NORMALISED feedforward coefficients of Eqs. 16/17 (the paper
prints Kpz*dz, Kpz*ez). ``dz = ez = 0`` is the loop without feedforward.

Realisation: the law as designed, u = (num_r r - num_y y) / ((z - 1)(z + az)) with

    num_y = Kpz (z^2 + bz z + cz),   num_r = num_y - Kpz (dz z + ez)(z - 1)

over ONE shared denominator (:func:`drive_emulator.control.base.shared_realization`):
two states, the integrator and the pole -az, common to the feedback and the
feedforward path. A separate feedforward filter state with the pole -az would run open
loop and diverge for |az| > 1 even when the designed closed loop is stable.

Anti-windup: integrator clamping, the integrator state is held in a sample whose
command is saturated. Any finite set is accepted when the loop it makes with the
declared model is stable (the drive's whole-set check); az = -1 (a double pole at
z = 1) is realised in observer form with every state held in saturation.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from drive_emulator.control.base import (LinearRealization, Structure, register_structure,
                                         require_finite_params, shared_realization)
from protocol.paramset import Structure as ParamStructure

PARAM_NAMES: tuple[str, ...] = ParamStructure.LPP.param_names   # protocol.paramset


def validate(params: Mapping[str, float], Ts: float) -> None:
    """The whole set, finite values.

    Raises
    ------
    ConfigError / UnknownNameError
        A missing, unknown or non-finite value (named).
    """
    require_finite_params(params, PARAM_NAMES, "lpp")


def polynomials(params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(num_r, num_y, den) of the module docstring, descending powers of z."""
    Kpz, az, bz, cz, dz, ez = (float(params[n]) for n in PARAM_NAMES)
    num_y = Kpz * np.array([1.0, bz, cz])                           # Eq. 7 numerator
    num_r = np.polysub(num_y, Kpz * np.polymul([dz, ez], [1.0, -1.0]))  # Eq. 15
    return num_r, num_y, np.polymul([1.0, -1.0], [1.0, az])


def build(params: Mapping[str, float], Ts: float) -> LinearRealization:
    """The realisation of the module docstring (inputs ``[r, y, v]``, v unused)."""
    return shared_realization(*polynomials(params))


STRUCTURE = Structure(name="lpp", param_names=PARAM_NAMES, validate=validate, build=build,
                      kind="linear",
                      description="Urakawa Fig. 6 LPP controller with Eq. 15 feedforward")
register_structure(STRUCTURE)
