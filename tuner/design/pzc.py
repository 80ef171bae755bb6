"""Digital pole zero cancellation for the lens loop (Urakawa Eqs. 15-17).

The feedforward Kpz (dz z + ez)/(z + az), subtracted in the reference path of Fig. 6,
turns the reference numerator into (Eq. 15)::

    Kpz ((1 - dz) z^2 + (bz + dz - ez) z + (cz + ez)) (n1 z + n0)

and Eqs. 16, 17 put its quadratic's zeros at p_z1, p_z2::

    dz = 1 - (1 + bz + cz) / (p_z1 p_z2 - (p_z1 + p_z2) + 1)
    ez = p_z1 p_z2 (1 - dz) - cz

These are the *normalised* coefficients. The paper prints Kpz dz and Kpz ez (the
feedforward written as (Dz z + Ez)/(z + az)); both are reported.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from protocol.errors import DesignError
from tuner.design.cdm import least_damped_pair, sort_poles
from tuner.design.direct import zero_pair

if TYPE_CHECKING:
    from tuner.design.lpp import LensDesign


@dataclass(frozen=True)
class PzcResult:
    """Feedforward coefficients of Fig. 6.

    Attributes
    ----------
    dz, ez : float
        Normalised coefficients of Eqs. 16, 17.
    dz_scaled, ez_scaled : float
        Kpz dz and Kpz ez (the values the paper prints).
    zeros : numpy.ndarray
        The z-plane reference zeros placed.
    """

    dz: float
    ez: float
    dz_scaled: float
    ez_scaled: float
    zeros: np.ndarray


def pzc_coefficients(bz: float, cz: float, zeros: Sequence[complex] | complex
                     ) -> tuple[float, float]:
    """Normalised dz, ez of Eqs. 16, 17 for a zero pair (z-plane)."""
    z1, z2 = zero_pair(zeros)
    S, P = (z1 + z2).real, (z1 * z2).real
    den = P - S + 1.0                                  # (z - z1)(z - z2) at z = 1
    if abs(den) < 1e-15:
        raise DesignError("a reference zero at z = 1 cannot be placed: the integrator "
                          "fixes the numerator's value at z = 1 (Eq. 16 divides by 0)")
    dz = 1.0 - (1.0 + bz + cz) / den                   # Eq. 16
    ez = P * (1.0 - dz) - cz                           # Eq. 17
    return float(dz), float(ez)


def digital_pzc(design: "LensDesign", zeros: Sequence[complex] | complex | None = None
                ) -> PzcResult:
    """Feedforward dz, ez for a lens LPP design (Eqs. 15-17).

    Parameters
    ----------
    design : LensDesign
        From :func:`tuner.design.lpp.design_lens` (or a Tustin design, anything with
        Kpz, bz, cz, assigned_poles, Ts).
    zeros : complex or pair, optional
        z-plane zeros; default the oscillatory assigned pair (cancelled).
    """
    if zeros is None:
        p = least_damped_pair(design.assigned_poles, design.Ts)
        zs = (p, p.conjugate())
    else:
        zs = zero_pair(zeros)
    dz, ez = pzc_coefficients(design.bz, design.cz, zs)
    if not (math.isfinite(dz) and math.isfinite(ez)):
        raise DesignError(f"non-finite feedforward dz = {dz}, ez = {ez}")
    return PzcResult(dz=dz, ez=ez, dz_scaled=design.Kpz * dz, ez_scaled=design.Kpz * ez,
                     zeros=sort_poles(np.array(zs, dtype=complex)))


def reference_zeros(bz: float, cz: float, dz: float = 0.0, ez: float = 0.0) -> np.ndarray:
    """Zeros of (1 - dz) z^2 + (bz + dz - ez) z + (cz + ez) (Eq. 15, normalised dz, ez)."""
    c = np.array([1.0 - dz, bz + dz - ez, cz + ez])
    c = np.trim_zeros(np.where(np.abs(c) < 1e-14, 0.0, c), "f")
    return sort_poles(np.roots(c)) if c.size > 1 else np.zeros(0, dtype=complex)

