"""The LPP-structured digital controller of Urakawa Fig. 6, with its feedforward (Eq. 15).

    u = Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)) (r - y)  -  Kpz (dz z + ez) / (z + az) r

``dz``, ``ez`` are the NORMALISED feedforward coefficients of Eqs. 16/17 (the paper
prints Kpz*dz, Kpz*ez; see DESIGN.md). ``dz = ez = 0`` is the loop without feedforward.

Realisation: partial fractions, so that the integrator is one state of its own::

    (z^2 + bz z + cz) / ((z - 1)(z + az)) = 1 + K_I / (z - 1) + K_F / (z + az)
    K_I = (1 + bz + cz) / (1 + az),   K_F = (az^2 - bz az + cz) / -(1 + az)
    (dz z + ez) / (z + az) = dz + (ez - dz az) / (z + az)

    states  I[k+1] = I[k] + e[k],  F[k+1] = -az F[k] + e[k],  G[k+1] = -az G[k] + r[k]
    u[k] = Kpz (e + K_I I + K_F F) - Kpz (dz r + (ez - dz az) G),   e = r - y

Anti-windup: integrator clamping, I is held in a sample whose command is saturated.
``az = -1`` (a double pole at z = 1) is refused.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from protocol.paramset import Structure as ParamStructure
from drive_emulator.control.base import (LinearRealization, Structure, check_param_set,
                                         register_structure, require_param)
from protocol.errors import ConfigError

PARAM_NAMES: tuple[str, ...] = ParamStructure.LPP.param_names   # protocol.paramset
COEF_LIMIT = 100.0  # |az|, |bz|, |cz|, |dz|, |ez| bound (a sanity range, not a design rule)
KPZ_MAX = 1e9


def validate(params: Mapping[str, float], Ts: float) -> None:
    """Finite values and ranges: Kpz in (0, 1e9], the others in [-100, 100], az != -1.

    Raises
    ------
    ConfigError
        Naming the offending value and its range.
    """
    check_param_set(params, PARAM_NAMES, "lpp")
    require_param(params, "Kpz", 0.0, KPZ_MAX, lo_open=True)
    for n in PARAM_NAMES[1:]:
        require_param(params, n, -COEF_LIMIT, COEF_LIMIT)
    if abs(1.0 + float(params["az"])) < 1e-9:
        raise ConfigError(f"az (={params['az']!r}) must differ from -1 (z + az = z - 1 "
                          "would make a double integrator)")


def build(params: Mapping[str, float], Ts: float) -> LinearRealization:
    """The realisation of the module docstring (inputs ``[r, y, v]``, v unused)."""
    Kpz, az, bz, cz, dz, ez = (float(params[n]) for n in PARAM_NAMES)
    K_I = (1.0 + bz + cz) / (1.0 + az)
    K_F = (az * az - bz * az + cz) / -(1.0 + az)
    K_G = ez - dz * az
    # states [I, F, G]
    Ac = np.diag([1.0, -az, -az])
    Bc = np.array([[1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    Cc = Kpz * np.array([K_I, K_F, -K_G])
    Dc = Kpz * np.array([1.0 - dz, -1.0, 0.0])
    fb_num = Kpz * np.array([1.0, bz, cz])          # Eq. 7 numerator
    fb_den = np.polymul([1.0, -1.0], [1.0, az])     # (z - 1)(z + az)
    return LinearRealization(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, hold=np.array([1.0, 0.0, 0.0]),
                             fb_num=fb_num, fb_den=fb_den)


STRUCTURE = Structure(name="lpp", param_names=PARAM_NAMES, validate=validate, build=build,
                      kind="linear",
                      description="Urakawa Fig. 6 LPP controller with Eq. 15 feedforward")
register_structure(STRUCTURE)
