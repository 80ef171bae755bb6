"""Design of the drive's velocity loop (structure ``velocity-pi``).

The law (the drive's ``drive_emulator/control/velocity_pi.py``, docs/velocity-loop.md)::

    u = Kp (e + Ki I),  e = r_v - (y[k] - y[k-1]) / T,  I[k] = I[k-1] + T e[k]

Seen from the position y it is C(z) = Kp ((1 + Ki T) z - 1) / (T z). On the one-mass
axis Gp / (s (T0 s + 1)) the velocity plant is Gp / (T0 s + 1); the pole placement of
the papers' method gives, with the PI zero on the plant pole (Ki = 1 / T0), the loop
gain Kp Gp / (T0 s) and one closed-loop pole at -Kp Gp / T0: placed at -1 / tau,
Kp = T0 / (Gp tau). The digital loop the drive runs (ZOH plant, backward difference,
computation delay) has the characteristic polynomial

    gamma(z) = T z den_P(z) z^d + Kp ((1 + Ki T) z - 1) num_P(z)

whose roots are returned (the free position's root at z = 1 is not among them: the
law sees only differences of y).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.errors import ConfigError
from protocol.plant import PlantModel
from tuner.design.discrete import zoh

__all__ = ["VelocityPi", "design_velocity_pi", "velocity_loop_poles", "velocity_step"]


@dataclass(frozen=True)
class VelocityPi:
    """A velocity-pi set and its digital closed loop.

    Attributes
    ----------
    Kp, Ki : float
        [command per (unit/s)], [1/s].
    tau : float
        The continuous design's closed-loop time constant [s].
    poles : numpy.ndarray
        Roots of gamma(z) on the ZOH plant with the delay.
    Ts : float
    delay : int
    """

    Kp: float
    Ki: float
    tau: float
    poles: np.ndarray
    Ts: float
    delay: int

    @property
    def params(self) -> dict[str, float]:
        return {"Kp": self.Kp, "Ki": self.Ki}

    @property
    def max_pole(self) -> float:
        return float(np.max(np.abs(self.poles))) if self.poles.size else 0.0


def velocity_loop_poles(model: PlantModel, Kp: float, Ki: float, Ts: float | None = None,
                        delay: int | None = None) -> tuple[np.ndarray, float, int]:
    """Roots of gamma(z) (module docstring) on the ZOH of ``model``; (roots, Ts, delay)."""
    p = zoh(model, Ts, delay)
    T = p.Ts
    a = np.polymul(np.polymul([T, 0.0], p.den), np.r_[1.0, np.zeros(p.delay)])
    b = np.polymul(Kp * np.array([1.0 + Ki * T, -1.0]), p.num)
    return np.roots(np.polyadd(a, b)), T, p.delay


def design_velocity_pi(model: PlantModel, tau: float, Ts: float | None = None,
                       delay: int | None = None) -> VelocityPi:
    """Ki = 1 / T0, Kp = T0 / (Gp tau) on Gp / (s (T0 s + 1)) (module docstring).

    Raises
    ------
    ConfigError
        tau not finite and > 0, or the model not of the form Gp / (s (T0 s + 1)).
    """
    if not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau <= 0:
        raise ConfigError(f"tau (={tau!r}) must be a finite time constant > 0 [s]")
    num, den = model.tf(0)
    ok = den.size == 3 and num.size == 1 and abs(den[2]) <= 1e-12 * abs(den[1]) \
        and den[1] > 0 and num[0] > 0
    if not ok:
        raise ConfigError(f"the velocity-pi design needs a plant Gp/(s(T0 s+1)); plant "
                          f"{model.name!r} has num {num.tolist()} and den {den.tolist()}")
    T0 = float(den[0] / den[1])
    Gp = float(num[0] / den[1])
    Kp, Ki = T0 / (Gp * float(tau)), 1.0 / T0
    poles, T, d = velocity_loop_poles(model, Kp, Ki, Ts, delay)
    return VelocityPi(Kp=Kp, Ki=Ki, tau=float(tau), poles=poles, Ts=T, delay=d)


def velocity_step(model: PlantModel, Kp: float, Ki: float, n: int, Ts: float | None = None,
                  delay: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The digital loop's velocity (backward difference of y, as the law sees it) for a
    unit step of the velocity demand at k = 0, on the ZOH of ``model`` with the
    computation delay: ``(t, v)``, ``n`` samples."""
    from scipy import signal

    p = zoh(model, Ts, delay)
    T = p.Ts
    num = np.polymul(Kp * np.array([1.0 + Ki * T, -1.0]), p.num)
    den = np.polyadd(np.polymul(np.polymul([T, 0.0], p.den), np.r_[1.0, np.zeros(p.delay)]),
                     num)
    t, (v,) = signal.dstep((num, den, T), n=n)
    return np.asarray(t, dtype=float), np.asarray(v, dtype=float).ravel()
