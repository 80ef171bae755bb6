"""Reference trajectories: hold / step, trapezoidal velocity profile, velocity ramp
(profile velocity), linear segment (interpolated position), square wave, constant
velocity, and the stop ramp. Pure functions of time since the move start, vectorised over numpy
arrays so a block of reference samples is known in advance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from protocol.errors import ConfigError, require_finite as _finite, \
    require_positive as _positive

__all__ = ["Trajectory", "Hold", "Trapezoid", "VelocityRamp", "Segment", "Square",
           "Ramp", "Stop", "limit_stop"]


def limit_stop(x: float, v: float, lo: float, hi: float, decel: float,
               lookahead: float) -> float | None:
    """The deceleration that stops a demand at ``x`` moving at ``v`` exactly on the limit
    it heads for, when it must start braking now, else None.

    It must brake now when, at ``decel``, it would pass ``lo`` / ``hi`` if it went on
    for ``lookahead`` seconds first (the next decision comes one cycle later). The
    deceleration returned is ``v^2 / (2 d)`` for the distance ``d`` left, so the stop
    ends on the limit (about ``decel``; infinite when already on or past it).
    """
    if v == 0.0:
        return None
    limit = hi if v > 0 else lo
    left = (limit - x) * (1.0 if v > 0 else -1.0)
    if left - abs(v) * lookahead - v * v / (2.0 * decel) > 0.0:
        return None
    return math.inf if left <= 0.0 else v * v / (2.0 * left)



class Trajectory(Protocol):
    """Position and velocity as functions of t >= 0 [s] since the move start."""

    @property
    def duration(self) -> float: ...  # [s]; math.inf for periodic references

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
        Acceleration limit [unit/s^2], > 0.
    d_max : float, optional
        Deceleration limit [unit/s^2], > 0 (default ``a_max``: a symmetric profile).
    """

    x0: float
    distance: float
    v_max: float
    a_max: float
    d_max: float | None = None

    def __post_init__(self) -> None:
        _finite("x0", self.x0)
        _finite("distance", self.distance)
        _positive("v_max", self.v_max)
        _positive("a_max", self.a_max)
        d = self.a_max if self.d_max is None else _positive("d_max", self.d_max)
        object.__setattr__(self, "d_max", float(d))
        a, D, v = self.a_max, abs(self.distance), self.v_max
        if D <= 0.5 * v * v * (1.0 / a + 1.0 / d):      # triangular profile
            vp = math.sqrt(2.0 * D * a * d / (a + d))
            tc = 0.0
        else:
            vp = v
            tc = (D - 0.5 * v * v * (1.0 / a + 1.0 / d)) / v
        object.__setattr__(self, "_ta", vp / a)
        object.__setattr__(self, "_td", vp / d)
        object.__setattr__(self, "_tc", tc)
        object.__setattr__(self, "_vp", vp)

    @property
    def duration(self) -> float:
        return self._ta + self._tc + self._td  # type: ignore[attr-defined]

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        ta, tc, td, vp = self._ta, self._tc, self._td, self._vp  # type: ignore[attr-defined]
        a, d = self.a_max, float(self.d_max)  # type: ignore[arg-type]
        T = ta + tc + td
        D = abs(self.distance)
        s = np.where(t < ta, 0.5 * a * t * t,
                     np.where(t < ta + tc, 0.5 * a * ta * ta + vp * (t - ta),
                              np.where(t < T, D - 0.5 * d * (T - t) ** 2, D)))
        s = np.where(t <= 0.0, 0.0, s)
        return self.x0 + math.copysign(1.0, self.distance) * s

    def velocity(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        ta, tc, td, vp = self._ta, self._tc, self._td, self._vp  # type: ignore[attr-defined]
        a, d = self.a_max, float(self.d_max)  # type: ignore[arg-type]
        T = ta + tc + td
        v = np.where(t < ta, a * t, np.where(t < ta + tc, vp,
                                             np.where(t < T, d * (T - t), 0.0)))
        v = np.where(t <= 0.0, 0.0, v)
        return math.copysign(1.0, self.distance) * v


@dataclass(frozen=True)
class VelocityRamp:
    """From ``x0`` at velocity ``v0``, ramp the velocity to ``v1`` and hold it (the
    profile velocity mode): at ``accel`` while |v| grows, at ``decel`` while it
    shrinks, through zero (decel, then accel) when the sign changes.

    Parameters
    ----------
    x0, v0, v1 : float
        Start position [unit], start and target velocity [unit/s].
    accel, decel : float
        [unit/s^2], > 0.
    """

    x0: float
    v0: float
    v1: float
    accel: float
    decel: float

    def __post_init__(self) -> None:
        for name in ("x0", "v0", "v1"):
            _finite(name, getattr(self, name))
        _positive("accel", self.accel)
        _positive("decel", self.decel)
        v0, v1 = float(self.v0), float(self.v1)
        phases: list[tuple[float, float]] = []        # (velocity at start, acceleration)
        if v0 * v1 < 0.0:
            phases += [(v0, -math.copysign(self.decel, v0)), (0.0, math.copysign(
                self.accel, v1))]
        elif v1 != v0:
            grows = abs(v1) > abs(v0)
            phases.append((v0, math.copysign(self.accel if grows else self.decel, v1 - v0)))
        rows = []                                     # (t0, x_start, v_start, a, duration)
        t, x = 0.0, float(self.x0)
        for i, (vs, a) in enumerate(phases):
            ve = v1 if i + 1 == len(phases) else 0.0  # a sign change passes through 0
            dur = abs(ve - vs) / abs(a)
            rows.append((t, x, vs, a, dur))
            x += vs * dur + 0.5 * a * dur * dur
            t += dur
        object.__setattr__(self, "_rows", tuple(rows))
        object.__setattr__(self, "_end", (t, x))

    @property
    def duration(self) -> float:
        return float(self._end[0])  # type: ignore[attr-defined]

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        t_end, x_end = self._end  # type: ignore[attr-defined]
        out = x_end + self.v1 * (t - t_end)
        for t0, x0, vs, a, dur in self._rows:  # type: ignore[attr-defined]
            tau = t - t0
            out = np.where((tau >= 0.0) & (tau < dur), x0 + vs * tau + 0.5 * a * tau * tau,
                           out)
        return np.where(t <= 0.0, self.x0 + self.v0 * t, out)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.full(np.shape(t), float(self.v1))
        for t0, _, vs, a, dur in self._rows:  # type: ignore[attr-defined]
            tau = t - t0
            out = np.where((tau >= 0.0) & (tau < dur), vs + a * tau, out)
        return np.where(t <= 0.0, float(self.v0), out)


@dataclass(frozen=True)
class Segment:
    """From ``x0`` to ``x1`` at constant velocity in ``period`` seconds, then hold
    ``x1`` (one step of linear interpolation)."""

    x0: float
    x1: float
    period: float

    def __post_init__(self) -> None:
        _finite("x0", self.x0)
        _finite("x1", self.x1)
        _positive("period", self.period)

    @property
    def duration(self) -> float:
        return float(self.period)

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.period)
        return self.x0 + (self.x1 - self.x0) * t / self.period

    def velocity(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        v = (self.x1 - self.x0) / self.period
        return np.where((t >= 0.0) & (t < self.period), v, 0.0)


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
