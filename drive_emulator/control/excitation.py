"""Excitation signals for identification: linear / logarithmic chirp and multisine
(chosen band, amplitude, seeded random or Schroeder phases), added at the torque command
or at the position reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from protocol.errors import ConfigError

__all__ = ["ExcitationSpec", "excitation_signal", "ExcitationGenerator", "KINDS", "POINTS"]

KINDS = ("chirp", "multisine")
POINTS = ("torque", "reference")
MAX_SAMPLES = 20_000_000


@dataclass(frozen=True)
class ExcitationSpec:
    """An excitation signal.

    Parameters
    ----------
    kind : "chirp" | "multisine"
    f0, f1 : float
        Band [Hz], 0 <= f0 < f1 <= Nyquist (f0 > 0 for a log chirp).
    amplitude : float
        Chirp: sine amplitude; multisine: peak value [input or reference unit].
    duration_s : float
        Length [s]; the multisine period equals ``period_s`` (default: the duration).
    point : "torque" | "reference"
        Where the signal is added.
    sweep : "linear" | "log"
        Chirp frequency law.
    seed : int
        Seed of the multisine's random phases.
    phases : "random" | "schroeder"
    period_s : float, optional
        Multisine period [s] (frequency grid 1/period_s).
    """

    kind: str = "chirp"
    f0: float = 1.0
    f1: float = 100.0
    amplitude: float = 0.1
    duration_s: float = 1.0
    point: str = "torque"
    sweep: str = "linear"
    seed: int = 0
    phases: str = "random"
    period_s: float | None = None

    def validate(self, Ts: float) -> None:
        """Raises ConfigError naming the value and its range."""
        if self.kind not in KINDS:
            raise ConfigError(f"excitation kind (={self.kind!r}) must be one of {KINDS}")
        if self.point not in POINTS:
            raise ConfigError(f"excitation point (={self.point!r}) must be one of {POINTS}")
        if self.sweep not in ("linear", "log"):
            raise ConfigError(f"sweep (={self.sweep!r}) must be 'linear' or 'log'")
        if self.phases not in ("random", "schroeder"):
            raise ConfigError(f"phases (={self.phases!r}) must be 'random' or 'schroeder'")
        nyq = 0.5 / Ts
        for name in ("f0", "f1", "amplitude", "duration_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{name} (={v!r}) must be finite")
        lo = 0.0 if not (self.kind == "chirp" and self.sweep == "log") else 1e-12
        if not (lo <= self.f0 < self.f1 <= nyq):
            raise ConfigError(f"band f0 (={self.f0!r}) .. f1 (={self.f1!r}) Hz must satisfy "
                              f"{'0 <' if lo else '0 <='} f0 < f1 <= Nyquist {nyq:g} Hz")
        if self.amplitude < 0.0:
            raise ConfigError(f"amplitude (={self.amplitude!r}) must be >= 0")
        n = self.duration_s / Ts
        if self.duration_s <= 0.0 or n > MAX_SAMPLES:
            raise ConfigError(f"duration_s (={self.duration_s!r}) must be > 0 and at most "
                              f"{MAX_SAMPLES * Ts:g} s at Ts = {Ts:g} s")
        if self.period_s is not None and (not math.isfinite(self.period_s)
                                          or not Ts * 2 <= self.period_s <= self.duration_s):
            raise ConfigError(f"period_s (={self.period_s!r}) must be in "
                              f"[{2 * Ts:g}, duration_s={self.duration_s:g}] s")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool):
            raise ConfigError(f"seed (={self.seed!r}) must be an integer")


def excitation_signal(spec: ExcitationSpec, Ts: float) -> np.ndarray:
    """The whole excitation sequence, one value per servo sample (t = k Ts)."""
    spec.validate(Ts)
    n = max(1, int(round(spec.duration_s / Ts)))
    t = np.arange(n) * Ts
    if spec.kind == "chirp":
        T = spec.duration_s
        if spec.sweep == "linear":
            phase = 2 * np.pi * (spec.f0 * t + (spec.f1 - spec.f0) * t * t / (2 * T))
        else:
            k = math.log(spec.f1 / spec.f0) / T
            phase = 2 * np.pi * spec.f0 * (np.expm1(k * t)) / k
        return spec.amplitude * np.sin(phase)
    Tp = spec.period_s or spec.duration_s
    n_p = max(2, int(round(Tp / Ts)))
    df = 1.0 / (n_p * Ts)
    k_lo = max(1, math.ceil(spec.f0 / df - 1e-9))
    k_hi = min(n_p // 2, math.floor(spec.f1 / df + 1e-9))
    if k_hi < k_lo:
        raise ConfigError(f"band {spec.f0:g}..{spec.f1:g} Hz holds no line of the "
                          f"multisine grid (resolution {df:g} Hz = 1/period)")
    lines = np.arange(k_lo, k_hi + 1)
    K = lines.size
    if spec.phases == "schroeder":
        i = np.arange(1, K + 1)
        phi = -np.pi * i * (i - 1) / K
    else:
        phi = np.random.default_rng(spec.seed).uniform(0.0, 2 * np.pi, K)
    tp = np.arange(n_p) * Ts
    period = np.cos(2 * np.pi * df * np.outer(tp, lines) + phi).sum(axis=1) \
        if K * n_p <= 4_000_000 else _multisine_fft(n_p, lines, phi)
    peak = float(np.max(np.abs(period)))
    period = period * (spec.amplitude / peak if peak > 0 else 0.0)
    reps = -(-n // n_p)
    return np.tile(period, reps)[:n]


def _multisine_fft(n_p: int, lines: np.ndarray, phi: np.ndarray) -> np.ndarray:
    X = np.zeros(n_p // 2 + 1, dtype=complex)
    X[lines] = np.exp(1j * phi) * (n_p / 2.0)
    return np.fft.irfft(X, n_p)


class ExcitationGenerator:
    """The drive's excitation generator: configure, start (at the next sample), stop.

    Parameters
    ----------
    Ts : float
        Servo sample period [s].
    clock : callable() -> int
        The drive's sample index (the next sample to run).
    on_start : callable(int) -> None, optional
        Told the start sample (the recorder's "excitation" trigger).
    """

    def __init__(self, Ts: float, clock: Callable[[], int],
                 on_start: Callable[[int], None] | None = None) -> None:
        self.Ts = Ts
        self._clock = clock
        self._on_start = on_start
        self.spec: ExcitationSpec | None = None
        self._signal = np.zeros(0)
        self._start: int | None = None

    def configure(self, kind: str = "chirp", f0: float = 1.0, f1: float = 100.0,
                  amplitude: float = 0.1, point: str = "torque", duration_s: float = 1.0,
                  seed: int = 0, sweep: str = "linear", phases: str = "random",
                  period_s: float | None = None) -> ExcitationSpec:
        """Validate and precompute a new signal (stops a running one). Raises ConfigError."""
        spec = ExcitationSpec(kind=kind, f0=f0, f1=f1, amplitude=amplitude,
                              duration_s=duration_s, point=point, sweep=sweep, seed=seed,
                              phases=phases, period_s=period_s)
        sig = excitation_signal(spec, self.Ts)
        self.spec, self._signal, self._start = spec, sig, None
        return spec

    def start(self) -> int:
        """Start at the next servo sample; returns that sample index."""
        if self.spec is None:
            raise ConfigError("excitation is not configured (configure() first)")
        self._start = self._clock()
        if self._on_start is not None:
            self._on_start(self._start)
        return self._start

    def stop(self) -> None:
        self._start = None

    @property
    def point(self) -> str:
        return self.spec.point if self.spec is not None else "torque"

    @property
    def active(self) -> bool:
        return self._start is not None and self._clock() < self._start + self._signal.size

    @property
    def length(self) -> int:
        return int(self._signal.size)

    def values(self, k0: int, n: int) -> np.ndarray | None:
        """Values for samples k0 .. k0+n-1, or None when all zero."""
        if self._start is None:
            return None
        i0 = k0 - self._start
        lo, hi = max(i0, 0), min(i0 + n, self._signal.size)
        if hi <= lo:
            return None
        out = np.zeros(n)
        out[lo - i0:hi - i0] = self._signal[lo:hi]
        return out
