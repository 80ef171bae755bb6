"""Tustin baseline of Urakawa sec. 3.4: continuous pole placement, then s = (2/T)(z-1)/(z+1).

Continuous controller of Fig. 12 on the continuous plant P(s) = num(s)/den(s)::

    feedback     C(s)  = Kp (s^2 + b s + c) / (s (s + a))
    feedforward  Cf(s) = Kp (d s + e) / (s + a)     (subtracted in the reference path)

Kp, a, b, c place the closed-loop poles exactly: s(s+a) den(s) + Kp(s^2+bs+c) num(s) =
A(s) (for the paper's second-order lens all 4 poles; a higher-order plant goes through the
same LPP builder, with determined poles). d, e put the reference zeros
(1-d) s^2 + (b-e) s + c on a chosen pair (default the oscillatory CDM pair). The Tustin
images Kpz, az, bz, cz, dz, ez are then run in the digital loop of Fig. 6, whose delay
moves the poles: the closed-loop poles reported here are those of the digital loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from protocol.errors import DesignError
from protocol.plant import PlantModel
from tuner.design.analysis import lens_loop_poles
from tuner.design.cdm import (DEFAULT_GAMMA, cdm_poles, check_gamma, check_tau,
                              least_damped_pair, sort_poles)
from tuner.design.direct import zero_pair
from tuner.design.discrete import zoh
from tuner.design.lpp import design_lpp
from tuner.design.pzc import reference_zeros


@dataclass(frozen=True)
class TustinDesign:
    """Continuous Fig. 12 design and its Tustin transform.

    Attributes
    ----------
    Kp, a, b, c, d, e : float
        Continuous parameters (Fig. 12) [Kp: command per output unit; a, b: rad/s;
        c: (rad/s)^2; d: -; e: rad/s].
    s_poles : numpy.ndarray
        Assigned continuous poles [rad/s].
    s_determined : numpy.ndarray
        Continuous poles not assigned (empty for a second-order plant).
    s_zeros : numpy.ndarray
        Continuous reference zeros [rad/s].
    Kpz, az, bz, cz : float
        Tustin images, same structure as the LPP lens controller.
    dz, ez : float
        Normalised digital feedforward (Eq. 16/17 convention).
    dz_scaled, ez_scaled : float
        Kpz dz, Kpz ez (the values the paper prints).
    z_zeros : numpy.ndarray
        Digital reference zeros of the transformed controller.
    closed_loop_poles : numpy.ndarray
        Poles of the digital loop (ZOH plant, delay, Tustin controller).
    assigned_poles : numpy.ndarray
        exp(s_poles T): where LPP would have put them.
    tau : float
        CDM equivalent time constant [s].
    Ts : float
        Sample period [s].
    delay : int
        Delay [samples].
    """

    Kp: float
    a: float
    b: float
    c: float
    d: float
    e: float
    s_poles: np.ndarray
    s_determined: np.ndarray
    s_zeros: np.ndarray
    Kpz: float
    az: float
    bz: float
    cz: float
    dz: float
    ez: float
    dz_scaled: float
    ez_scaled: float
    z_zeros: np.ndarray
    closed_loop_poles: np.ndarray
    assigned_poles: np.ndarray
    tau: float
    Ts: float
    delay: int


def tustin_lens(Kp: float, a: float, b: float, c: float, d: float, e: float, Ts: float
                ) -> tuple[float, float, float, float, float, float]:
    """Tustin images (Kpz, az, bz, cz, Kpz dz, Kpz ez) of the Fig. 12 controller.

    With w = 2/T: s(s+a) -> w (z-1) ((w+a) z + (a-w)) / (z+1)^2,
    s^2+bs+c -> (w^2 (z-1)^2 + b w (z^2-1) + c (z+1)^2) / (z+1)^2,
    d s + e over s + a -> ((w d + e) z + (e - w d)) / ((w+a) z + (a-w)).
    """
    w = 2.0 / Ts
    n2 = w * w + b * w + c
    n1 = -2.0 * w * w + 2.0 * c
    n0 = w * w - b * w + c
    Kpz = Kp * n2 / (w * (w + a))
    az = (a - w) / (a + w)
    return (Kpz, az, n1 / n2, n0 / n2, Kp * (w * d + e) / (w + a),
            Kp * (e - w * d) / (w + a))


def design_tustin(model: PlantModel, tau: float, gamma: Sequence[float] = DEFAULT_GAMMA,
                  zeros: Sequence[complex] | complex | None = None) -> TustinDesign:
    """Continuous Fig. 12 pole placement on ``model``, Tustin transform, digital poles.

    Parameters
    ----------
    model : PlantModel
        Continuous plant, with Ts and delay of the digital loop.
    tau : float
        CDM equivalent time constant [s].
    gamma : sequence of float
        CDM stability indices (3 for the 4 parameters Kp, a, b, c).
    zeros : complex or pair, optional
        Continuous reference zeros [rad/s]; default the oscillatory CDM pair.

    Raises
    ------
    DesignError
        Wrong number of stability indices, singular placement.
    """
    tau = check_tau(tau)
    g = check_gamma(gamma)
    s_poles = cdm_poles(tau, g)
    num, den = model.tf(0)
    # fixed part num(s) / (s den(s)); alpha = s + a (monic), beta = Kp (s^2 + b s + c).
    # Solved in sigma = s tau, where every coefficient is O(1) (conditioning):
    # den_s(sigma) = tau^n den(sigma/tau), num_s likewise, so P is unchanged and
    # C = Kp (sigma^2 + b tau sigma + c tau^2) / (sigma (sigma + a tau)).
    n_den, n_num = den.size - 1, num.size - 1
    den_s = den * tau ** np.arange(den.size, dtype=float)
    num_s = num * tau ** (n_den - n_num + np.arange(num.size, dtype=float))
    fixed_den = np.polymul(den_s, [1.0, 0.0])
    n_params = 4
    if s_poles.size != n_params:
        raise DesignError(f"the Fig. 12 controller has {n_params} parameters; the CDM target "
                          f"has {s_poles.size} poles (give {n_params - 1} stability indices)")
    sol = design_lpp(num_s, fixed_den, 1, 2, s_poles * tau)
    a1, a0 = sol.alpha
    b2, b1, b0 = sol.beta / a1
    a = a0 / a1 / tau
    Kp = b2
    b = b1 / b2 / tau
    c = b0 / b2 / tau ** 2
    s_det = sort_poles(sol.determined_poles / tau)
    if zeros is None:
        p = least_damped_pair(s_poles)
        zs = (p, p.conjugate())
    else:
        zs = zero_pair(zeros)
    S, P = (zs[0] + zs[1]).real, (zs[0] * zs[1]).real
    if P == 0.0:
        raise DesignError("a reference zero at s = 0 cannot be placed (c fixes the s^0 "
                          "coefficient)")
    d = 1.0 - c / P                                  # (1-d) s^2 + (b-e) s + c
    e = b + S * (1.0 - d)
    T = model.Ts
    Kpz, az, bz, cz, Dz, Ez = tustin_lens(Kp, a, b, c, d, e, T)
    dz, ez = Dz / Kpz, Ez / Kpz
    plant = zoh(model)
    cl = lens_loop_poles(plant, Kpz, az, bz, cz)
    Kpz, az, bz, cz, Dz, Ez = (float(v) for v in (Kpz, az, bz, cz, Dz, Ez))
    return TustinDesign(Kp=float(Kp), a=float(a), b=float(b), c=float(c), d=float(d),
                        e=float(e), s_poles=s_poles, s_determined=s_det,
                        s_zeros=sort_poles(np.array(zs)), Kpz=Kpz, az=az, bz=bz, cz=cz,
                        dz=dz, ez=ez, dz_scaled=Dz, ez_scaled=Ez,
                        z_zeros=reference_zeros(bz, cz, dz, ez), closed_loop_poles=cl,
                        assigned_poles=sort_poles(np.exp(s_poles * T)), tau=tau, Ts=T,
                        delay=plant.delay)
