"""Reference trajectories: hold / step, trapezoidal velocity profile, square wave, and the
quick-stop ramp. Pure functions of time since the move start, vectorised over numpy
arrays so a block of reference samples is known in advance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from protocol.errors import ConfigError, require_finite as _finite, \
    require_positive as _positive

__all__ = ["Trajectory", "Hold", "Trapezoid", "Square", "Ramp", "Stop"]


class Trajectory(Protocol):
    """Position and velocity as functions of t >= 0 [s] since the move start."""

    duration: float  # [s]; math.inf for periodic references

    def position(self, t: np.ndarray) -> np.ndarray: ...

    def velocity(self, t: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Hold:
    """Constant reference ``x`` (a step when it replaces another reference)."""

    x: float
    duration: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _finite("x", self.x))

    def position(self, t: np.ndarray) -> np.ndarray:
        return np.full(np.shape(t), self.x)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(t))


@dataclass(frozen=True)
class Trapezoid:
    """Trapezoidal velocity profile from ``x0`` over ``distance`` (signed).

    Parameters
    ----------
    x0 : float
        Start position [unit].
    distance : float
        Signed distance [unit].
    v_max : float
        Velocity limit [unit/s], > 0.
    a_max : float
        Acceleration = deceleration limit [unit/s^2], > 0.
    """

    x0: float
    distance: float
    v_max: float
    a_max: float

    def __post_init__(self) -> None:
        _finite("x0", self.x0)
        _finite("distance", self.distance)
        _positive("v_max", self.v_max)
        _positive("a_max", self.a_max)
        D = abs(self.distance)
        if D <= self.v_max ** 2 / self.a_max:      # triangular profile
            ta = math.sqrt(D / self.a_max)
            vp, tc = self.a_max * ta, 0.0
        else:
            ta = self.v_max / self.a_max
            vp, tc = self.v_max, (D - self.v_max ** 2 / self.a_max) / self.v_max
        object.__setattr__(self, "_ta", ta)
        object.__setattr__(self, "_tc", tc)
        object.__setattr__(self, "_vp", vp)

    @property
    def duration(self) -> float:
        return 2.0 * self._ta + self._tc  # type: ignore[attr-defined]

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        ta, tc, vp, a = self._ta, self._tc, self._vp, self.a_max  # type: ignore[attr-defined]
        T = 2.0 * ta + tc
        D = abs(self.distance)
        s = np.where(t < ta, 0.5 * a * t * t,
                     np.where(t < ta + tc, 0.5 * a * ta * ta + vp * (t - ta),
                              np.where(t < T, D - 0.5 * a * (T - t) ** 2, D)))
        s = np.where(t <= 0.0, 0.0, s)
        return self.x0 + math.copysign(1.0, self.distance) * s

    def velocity(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        ta, tc, vp, a = self._ta, self._tc, self._vp, self.a_max  # type: ignore[attr-defined]
        T = 2.0 * ta + tc
        v = np.where(t < ta, a * t, np.where(t < ta + tc, vp,
                                             np.where(t < T, a * (T - t), 0.0)))
        v = np.where(t <= 0.0, 0.0, v)
        return math.copysign(1.0, self.distance) * v


@dataclass(frozen=True)
class Square:
    """Square wave: ``center + amplitude`` for the first half period, then
    ``center - amplitude``; ``cycles`` periods (None: forever), then ``center``."""

    center: float
    amplitude: float
    period: float
    cycles: int | None = None

    def __post_init__(self) -> None:
        _finite("center", self.center)
        _finite("amplitude", self.amplitude)
        _positive("period", self.period)
        if self.cycles is not None and (not isinstance(self.cycles, int) or self.cycles < 1):
            raise ConfigError(f"cycles (={self.cycles!r}) must be an integer >= 1 or None")

    @property
    def duration(self) -> float:
        return math.inf if self.cycles is None else self.cycles * self.period

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        phase = np.mod(t, self.period)
        x = np.where(phase < 0.5 * self.period, self.center + self.amplitude,
                     self.center - self.amplitude)
        if self.cycles is not None:
            x = np.where(t >= self.duration, self.center, x)
        return x

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return np.zeros(np.shape(t))


@dataclass(frozen=True)
class Ramp:
    """Constant-velocity ramp x0 + v t (e.g. a jog), unbounded."""

    x0: float
    v: float
    duration: float = math.inf

    def position(self, t: np.ndarray) -> np.ndarray:
        return self.x0 + self.v * np.asarray(t, dtype=float)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return np.full(np.shape(t), float(self.v))


@dataclass(frozen=True)
class Stop:
    """Quick stop: from ``x0`` at velocity ``v0``, decelerate at ``decel`` to standstill."""

    x0: float
    v0: float
    decel: float

    def __post_init__(self) -> None:
        _finite("x0", self.x0)
        _finite("v0", self.v0)
        _positive("decel", self.decel)

    @property
    def duration(self) -> float:
        return abs(self.v0) / self.decel

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        return self.x0 + self.v0 * t - 0.5 * math.copysign(self.decel, self.v0) * t * t

    def velocity(self, t: np.ndarray) -> np.ndarray:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        return self.v0 - math.copysign(self.decel, self.v0) * t
