"""The LPP-structured digital controller of Urakawa Fig. 6, with its feedforward (Eq. 15).

    u = Kpz (z^2 + bz z + cz) / ((z - 1)(z + az)) (r - y)  -  Kpz (dz z + ez) / (z + az) r

``dz``, ``ez`` are the NORMALISED feedforward coefficients of Eqs. 16/17 (the paper
prints Kpz*dz, Kpz*ez; see DESIGN.md). ``dz = ez = 0`` is the loop without feedforward.

Realisation (incremental form, states ``[u[k-1], du[k-1], e[k-1], e[k-2], r[k-1],
r[k-2]]``)::

    du[k] = -az du[k-1] + Kpz (e[k] + bz e[k-1] + cz e[k-2])
            - Kpz (dz r[k] + (ez - dz) r[k-1] - ez r[k-2])
    u[k]  = u[k-1] + du[k]

The integrator (z - 1) is the output accumulator u[k-1]; anti-windup clamps it to the
applied (saturated) command. All states are signal memories, so a new parameter set
takes over bumplessly.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from drive_emulator.control.base import (LinearRealization, Structure, check_param_set,
                                         register_structure, require_param)

PARAM_NAMES: tuple[str, ...] = ("Kpz", "az", "bz", "cz", "dz", "ez")
COEF_LIMIT = 100.0  # |az|, |bz|, |cz|, |dz|, |ez| bound (a sanity range, not a design rule)
KPZ_MAX = 1e9


def validate(params: Mapping[str, float], Ts: float) -> None:
    """Finite values and ranges: Kpz in (0, 1e9], the others in [-100, 100].

    Raises
    ------
    ConfigError
        Naming the offending value and its range.
    """
    check_param_set(params, PARAM_NAMES, "lpp")
    require_param(params, "Kpz", 0.0, KPZ_MAX, lo_open=True)
    for n in PARAM_NAMES[1:]:
        require_param(params, n, -COEF_LIMIT, COEF_LIMIT)


def build(params: Mapping[str, float], Ts: float) -> LinearRealization:
    """The realisation of the module docstring (inputs ``[r, y, v]``, v unused)."""
    Kpz, az, bz, cz, dz, ez = (float(params[n]) for n in PARAM_NAMES)
    Cc = np.array([1.0, -az, Kpz * bz, Kpz * cz, -Kpz * (ez - dz), Kpz * ez])
    Dc = np.array([Kpz * (1.0 - dz), -Kpz, 0.0])
    Ac = np.zeros((6, 6))
    Bc = np.zeros((6, 3))
    Ac[0] = Cc                      # u[k]  -> accumulator
    Bc[0] = Dc
    Ac[1] = Cc
    Ac[1, 0] = 0.0                  # du[k] = u[k] - u[k-1]
    Bc[1] = Dc
    Bc[2] = (1.0, -1.0, 0.0)        # e[k]
    Ac[3, 2] = 1.0                  # e[k-1]
    Bc[4] = (1.0, 0.0, 0.0)         # r[k]
    Ac[5, 4] = 1.0                  # r[k-1]
    L_aw = np.zeros(6)
    L_aw[0] = 1.0
    fb_num = Kpz * np.array([1.0, bz, cz])          # Eq. 7 numerator
    fb_den = np.polymul([1.0, -1.0], [1.0, az])     # (z - 1)(z + az)
    return LinearRealization(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, L_aw=L_aw, fb_num=fb_num,
                             fb_den=fb_den)


STRUCTURE = Structure(name="lpp", param_names=PARAM_NAMES, validate=validate, build=build,
                      kind="linear",
                      description="Urakawa Fig. 6 LPP controller with Eq. 15 feedforward")
register_structure(STRUCTURE)
