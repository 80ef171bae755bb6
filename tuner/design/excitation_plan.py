"""Excitation planning for frequency-response identification (the ``identify`` model step
of a commissioning: docs/axis.md, "Identifying the true plant").

A plan parameterises the drive's excitation generator (``drive_emulator/control/
excitation.py``, OD 0x2300), injected at the torque command, for ``duration_s`` at the
loop period ``Ts``.

Kinds
-----
``multisine``
    Sum of cosines on the FFT bins ``k`` of one period of ``period_samples`` samples
    (``f_k = k / (period_samples Ts)``), every bin of ``[f0, f1]`` (what the drive
    generates) or a quasi-logarithmic subset (``lines_per_decade``, tuner-side only) with
    every bin kept near the expected modes (``dense_hz``). Schroeder phases
    (``phi_i = -pi i (i-1) / L``, low crest factor) or seeded uniform random phases
    (``numpy.random.default_rng(seed).uniform(0, 2 pi, L)``). Scaled so that the peak
    equals ``amplitude``. Repeated ``n_periods`` times: with two or more periods left
    after ``transient_periods`` the estimator averages period by period, leakage free.
``chirp-lin`` / ``chirp-log``
    One linear / logarithmic sweep ``f0 -> f1`` over the whole duration,
    ``amplitude * sin(phase)`` (as the drive's generator does); estimated by Welch.

Single-period plans (``n_periods == 1``) are estimated by Welch with
``n_samples // WELCH_SEGMENT_DIVISOR`` samples per segment. Only ``kind``, ``f0``,
``f1``, ``amplitude``, injection point, duration and seed are objects of 0x2300; a plan
with ``n_periods > 1``, Schroeder phases or a log sweep also needs the generator's
``period_s`` / ``phases`` / ``sweep`` settings (:attr:`ExcitationPlan.od_representable`
tells). :func:`drive_excitation_args` gives the generator's configure() arguments.

:func:`excitation_signal` is the reference definition of the injected samples (the tests
check it against the drive's generator sample by sample). Pure: no I/O.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from protocol.errors import ConfigError, require_finite, require_positive

KINDS = ("multisine", "chirp-lin", "chirp-log")
PHASES = ("schroeder", "random")
PLANT_KINDS = ("stable", "integrating")
INJECTIONS = ("torque",)

#: fraction of the Nyquist frequency used as default upper band edge
F1_FRACTION = 0.25
#: upper band edge never above this fraction of Nyquist (ZOH gain, anti-alias margin)
F1_MAX_FRACTION = 0.9
#: the band must extend this factor below/above every expected mode
MODE_MARGIN = 3.0
#: relative half width of the all-bins region kept around an expected mode
DENSE_HALF_WIDTH = 0.3
#: a single-period record is estimated by Welch with n_samples // this per segment
WELCH_SEGMENT_DIVISOR = 4


def _int_in(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} (={value!r}) must be an integer in [{lo}, {hi}]")
    if not lo <= int(value) <= hi:
        raise ConfigError(f"{name} (={value!r}) must be in [{lo}, {hi}]")
    return int(value)


def _choice(name: str, value: Any, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise ConfigError(f"{name} (={value!r}) must be one of {list(allowed)}")
    return str(value)


@dataclass(frozen=True)
class ExcitationPlan:
    """Parameters of an excitation injected at the torque command.

    Construct with :func:`plan_excitation` (which chooses the band); the constructor
    only checks. ``duration_s`` (property) is ``n_periods * period_samples * Ts``.

    Parameters
    ----------
    kind : {"multisine", "chirp-lin", "chirp-log"}
    Ts : float
        Loop sample period [s].
    f0, f1 : float
        Band edges [Hz], ``0 < f0 < f1 < 1/(2 Ts)``.
    amplitude : float
        Peak of the injected torque command [input unit].
    period_samples : int
        Samples of one period (multisine line spacing ``1/(period_samples Ts)`` [Hz]);
        the whole sweep for a chirp.
    n_periods : int
        Periods generated (transient ones included); 1 for a chirp (one sweep).
    transient_periods : int
        Leading periods discarded by the per-period estimator (0 for a single period).
    seed : int
        Seed of the random phases (``phase == "random"``); kept for the record otherwise.
    phase : {"schroeder", "random"}
        Multisine phase rule.
    lines_per_decade : int
        0: every bin of the band is excited; > 0: quasi-logarithmic grid with at least this
        many lines per decade (multisine only).
    dense_hz : tuple of float
        Expected modes [Hz]: every bin within +/-30 % of each is excited (multisine).
    injection : {"torque"}
        Where the drive adds the signal.
    closed_loop : bool
        True when the experiment runs under a stabilising controller (integrating plant);
        then estimate with the excitation as instrument (``S_ry / S_ru``).
    """

    kind: str
    Ts: float
    f0: float
    f1: float
    amplitude: float
    period_samples: int
    n_periods: int = 4
    transient_periods: int = 1
    seed: int = 0
    phase: str = "schroeder"
    lines_per_decade: int = 0
    dense_hz: tuple[float, ...] = ()
    injection: str = "torque"
    closed_loop: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        _choice("kind", self.kind, KINDS)
        _choice("phase", self.phase, PHASES)
        _choice("injection", self.injection, INJECTIONS)
        Ts = require_positive("Ts", self.Ts)
        set_(self, "Ts", Ts)
        N = _int_in("period_samples", self.period_samples, 8, 1 << 24)
        set_(self, "period_samples", N)
        set_(self, "n_periods", _int_in("n_periods", self.n_periods, 1, 10_000))
        set_(self, "transient_periods",
             _int_in("transient_periods", self.transient_periods, 0, self.n_periods - 1))
        if self.kind != "multisine" and self.n_periods != 1:
            raise ConfigError(f"n_periods (={self.n_periods!r}) must be 1 for a "
                              f"{self.kind}: the drive sweeps once over the duration")
        set_(self, "seed", _int_in("seed", self.seed, 0, 2**63 - 1))
        set_(self, "lines_per_decade",
             _int_in("lines_per_decade", self.lines_per_decade, 0, 100_000))
        amp = require_positive("amplitude", self.amplitude)
        set_(self, "amplitude", amp)
        f_nyq = 0.5 / Ts
        if not self.is_periodic and self.welch_nperseg < 8:
            raise ConfigError(f"a single-period record of {self.n_samples} samples is too "
                              f"short for a Welch estimate (>= {8 * WELCH_SEGMENT_DIVISOR})")
        f0 = require_positive("f0", self.f0)
        f1 = require_positive("f1", self.f1)
        if f1 >= f_nyq:
            raise ConfigError(f"f1 (={f1!r} Hz) must be below the Nyquist frequency "
                              f"{f_nyq:g} Hz of Ts = {Ts:g} s")
        if not f0 < f1:
            raise ConfigError(f"f0 (={f0!r} Hz) must be below f1 (={f1!r} Hz)")
        df = self.resolution_hz
        if f0 < df * (1.0 - 1e-9):
            raise ConfigError(f"f0 (={f0!r} Hz) must be >= the resolution {df:g} Hz of the "
                              f"estimate ({self.estimator} over {self.n_samples} samples at "
                              f"Ts = {Ts:g} s)")
        set_(self, "f0", f0)
        set_(self, "f1", f1)
        dense = tuple(require_positive("dense_hz[]", v) for v in self.dense_hz)
        set_(self, "dense_hz", dense)
        set_(self, "closed_loop", bool(self.closed_loop))
        if self.kind == "multisine" and self.harmonics().size == 0:
            raise ConfigError(f"band [{f0:g}, {f1:g}] Hz holds no FFT bin of a "
                              f"{N}-sample period (bin spacing {1.0 / (N * Ts):g} Hz)")

    # ------------------------------------------------------------------ views
    @property
    def n_samples(self) -> int:
        """Samples of the whole experiment (all periods)."""
        return self.n_periods * self.period_samples

    @property
    def duration_s(self) -> float:
        """Duration of the whole experiment [s]."""
        return self.n_samples * self.Ts

    @property
    def is_periodic(self) -> bool:
        """At least two periods remain after the transient: per-period averaging."""
        return self.n_periods - self.transient_periods >= 2

    @property
    def estimator(self) -> str:
        """``"periodic"`` or ``"welch"``: how :func:`tuner.design.ident.estimate_frf`
        treats this plan's record."""
        return "periodic" if self.is_periodic else "welch"

    @property
    def welch_nperseg(self) -> int:
        """Welch segment length of a single-period plan [samples]."""
        return self.n_samples // WELCH_SEGMENT_DIVISOR

    @property
    def resolution_hz(self) -> float:
        """Frequency resolution of the estimate [Hz]: one period, or one Welch segment."""
        n = self.period_samples if self.is_periodic else self.welch_nperseg
        return 1.0 / (n * self.Ts)

    @property
    def od_representable(self) -> bool:
        """The plan needs only the objects of 0x2300 (type, band, amplitude, point,
        duration, seed): a single random-phase multisine period or a linear chirp."""
        if self.kind == "multisine":
            return (self.n_periods == 1 and self.phase == "random"
                    and self.lines_per_decade == 0)
        return self.kind == "chirp-lin"

    def harmonics(self) -> np.ndarray:
        """FFT bin indices (of one period) that carry excitation, ascending.

        For a chirp: every bin of ``[f0, f1]`` of the record (its energy is spread).
        """
        N, df = self.period_samples, 1.0 / (self.period_samples * self.Ts)
        k0 = max(1, math.ceil(self.f0 / df - 1e-9))
        k1 = min(N // 2 - 1, math.floor(self.f1 / df + 1e-9))
        if k1 < k0:
            return np.zeros(0, dtype=int)
        every = np.arange(k0, k1 + 1)
        if self.kind != "multisine" or self.lines_per_decade == 0:
            return every
        ratio = 10.0 ** (1.0 / self.lines_per_decade)
        picked = [k0]
        while True:
            k = max(picked[-1] + 1, int(round(picked[-1] * ratio)))
            if k > k1:
                break
            picked.append(k)
        keep = set(picked)
        f = every * df
        for fm in self.dense_hz:
            near = np.abs(f - fm) <= DENSE_HALF_WIDTH * fm
            keep.update(int(k) for k in every[near])
        return np.array(sorted(keep), dtype=int)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able record (with the derived ``duration_s``)."""
        d = asdict(self)
        d["dense_hz"] = list(self.dense_hz)
        d["duration_s"] = self.duration_s
        d["n_lines"] = int(self.harmonics().size)
        d["estimator"] = self.estimator
        d["od_representable"] = self.od_representable
        return d


def plan_excitation(Ts: float, record_samples: int, plant_kind: str, amplitude: float, *,
                    kind: str = "multisine", n_periods: int | None = None,
                    transient_periods: int | None = None,
                    band: tuple[float, float] | None = None,
                    modes_hz: Sequence[float] = (), lines_per_decade: int = 0,
                    phase: str = "schroeder", seed: int = 0) -> ExcitationPlan:
    """Choose band and signal parameters from the loop rate and the recorder size.

    The recorder holds the whole experiment: ``record_samples`` samples. A multisine has
    ``n_periods`` (default 4) periods of ``record_samples // n_periods`` samples, the
    first ``transient_periods`` (default 1, 0 for a single period) discarded; a chirp
    sweeps once over the record. Default band: from two resolution steps of the estimate
    (:attr:`ExcitationPlan.resolution_hz`) up to 0.25 of Nyquist, widened so that it
    reaches a factor 3 above every expected mode (never above 0.9 Nyquist).

    Parameters
    ----------
    Ts : float
        Loop sample period [s].
    record_samples : int
        Samples per channel the drive's recorder holds (>= 64).
    plant_kind : {"stable", "integrating"}
        An integrating plant (e.g. the arm, motor angle output) is identified in closed
        loop under a low-bandwidth stabilising controller (``closed_loop=True``).
    amplitude : float
        Peak torque command of the excitation [input unit].
    kind : {"multisine", "chirp-lin", "chirp-log"}
    n_periods, transient_periods : int, optional
        Multisine periods in the record and leading ones discarded.
    band : (float, float), optional
        Explicit band ``(f0, f1)`` [Hz]; checked, not widened.
    modes_hz : sequence of float
        Expected resonances / anti-resonances [Hz] (e.g. of the declared model): the band
        must reach a factor 3 below and above them, and multisine lines are dense there.
    lines_per_decade : int
        0 (every bin) or the quasi-log line density of a multisine.
    phase : {"schroeder", "random"}
    seed : int
        Seed of random phases.

    Returns
    -------
    ExcitationPlan

    Raises
    ------
    ConfigError
        A value out of range, a band at or above Nyquist, or a record too short to resolve
        the lowest expected mode.
    """
    Ts = require_positive("Ts", Ts)
    record_samples = _int_in("record_samples", record_samples, 64, 1 << 28)
    _choice("plant_kind", plant_kind, PLANT_KINDS)
    _choice("kind", kind, KINDS)
    if kind == "multisine":
        n_periods = _int_in("n_periods", 4 if n_periods is None else n_periods, 1, 10_000)
    elif n_periods not in (None, 1):
        raise ConfigError(f"n_periods (={n_periods!r}) must be 1 for a {kind}: one sweep "
                          "over the record")
    else:
        n_periods = 1
    if transient_periods is None:
        transient_periods = 1 if n_periods >= 3 else 0
    transient_periods = _int_in("transient_periods", transient_periods, 0,
                                max(0, n_periods - 2) if n_periods > 1 else 0)
    N = record_samples // n_periods
    if N < 8:
        raise ConfigError(f"record_samples (={record_samples}) too short for n_periods "
                          f"(={n_periods}): one period would be {N} < 8 samples")
    f_nyq = 0.5 / Ts
    periodic = n_periods - transient_periods >= 2
    df = 1.0 / ((N if periodic else (N * n_periods) // WELCH_SEGMENT_DIVISOR) * Ts)
    modes = tuple(require_positive("modes_hz[]", v) for v in modes_hz)
    if band is not None:
        try:
            f0, f1 = (require_finite("band[0]", band[0]), require_finite("band[1]", band[1]))
        except (TypeError, IndexError) as err:
            raise ConfigError(f"band (={band!r}) must be a pair (f0, f1) in Hz") from err
        if f1 >= f_nyq:
            raise ConfigError(f"band upper edge f1 (={f1!r} Hz) must be below the Nyquist "
                              f"frequency {f_nyq:g} Hz of Ts = {Ts:g} s")
    else:
        f0 = 2.0 * df
        f1 = F1_FRACTION * f_nyq
        if modes:
            f1 = max(f1, MODE_MARGIN * max(modes))
            if f1 > F1_MAX_FRACTION * f_nyq:
                raise ConfigError(f"modes_hz (max {max(modes):g} Hz) too close to the "
                                  f"Nyquist frequency {f_nyq:g} Hz: need f1 = "
                                  f"{MODE_MARGIN:g} x mode <= {F1_MAX_FRACTION:g} Nyquist")
    for fm in modes:
        if not f0 * MODE_MARGIN <= fm * (1 + 1e-9):
            raise ConfigError(
                f"modes_hz entry {fm:g} Hz is not resolved: the band starts at {f0:g} Hz "
                f"(record_samples = {record_samples}, n_periods = {n_periods} at Ts = "
                f"{Ts:g} s); need f0 <= mode / {MODE_MARGIN:g}")
        if fm > f1:
            raise ConfigError(f"modes_hz entry {fm:g} Hz lies above the band edge "
                              f"f1 = {f1:g} Hz")
    return ExcitationPlan(kind=kind, Ts=Ts, f0=f0, f1=f1, amplitude=amplitude,
                          period_samples=N, n_periods=n_periods,
                          transient_periods=transient_periods, seed=seed, phase=phase,
                          lines_per_decade=lines_per_decade, dense_hz=modes,
                          closed_loop=(plant_kind == "integrating"))


def excitation_period(plan: ExcitationPlan) -> np.ndarray:
    """One period of the excitation (``plan.period_samples`` samples) [input unit]."""
    N = plan.period_samples
    n = np.arange(N)
    if plan.kind == "multisine":
        k = plan.harmonics()
        L = k.size
        if plan.phase == "schroeder":
            phi = -np.pi * np.arange(1, L + 1) * np.arange(L) / L
        else:
            phi = np.random.default_rng(plan.seed).uniform(0.0, 2.0 * np.pi, L)
        spec = np.zeros(N // 2 + 1, dtype=complex)
        spec[k] = np.exp(1j * phi)
        x = np.fft.irfft(spec, n=N)          # sum_k cos(2 pi k n / N + phi_k), scaled
        u: np.ndarray = plan.amplitude * x / np.max(np.abs(x))
        return u
    t = n * plan.Ts
    Tp = N * plan.Ts
    if plan.kind == "chirp-lin":
        ph = 2.0 * np.pi * (plan.f0 * t + 0.5 * (plan.f1 - plan.f0) * t * t / Tp)
    else:
        lr = math.log(plan.f1 / plan.f0)
        ph = 2.0 * np.pi * plan.f0 * Tp / lr * (np.exp(t * lr / Tp) - 1.0)
    return plan.amplitude * np.sin(ph)


def excitation_signal(plan: ExcitationPlan) -> np.ndarray:
    """The whole injected signal: one period tiled ``plan.n_periods`` times."""
    return np.tile(excitation_period(plan), plan.n_periods)


def drive_excitation_args(plan: ExcitationPlan) -> dict[str, Any]:
    """Keyword arguments of the drive generator's ``configure()`` for this plan.

    ``kind``, ``f0``, ``f1``, ``amplitude``, ``point``, ``duration_s`` and ``seed`` are
    objects of 0x2300; ``sweep``, ``phases`` and ``period_s`` are generator settings that
    0x2300 does not carry (see :attr:`ExcitationPlan.od_representable`).

    Raises
    ------
    ConfigError
        A thinned multisine grid (``lines_per_decade > 0``): the drive excites every bin.
    """
    if plan.kind == "multisine" and plan.lines_per_decade:
        raise ConfigError(f"lines_per_decade (={plan.lines_per_decade}) must be 0 for the "
                          "drive's generator, which excites every bin of the band")
    return {"kind": "multisine" if plan.kind == "multisine" else "chirp",
            "f0": plan.f0, "f1": plan.f1, "amplitude": plan.amplitude,
            "point": plan.injection, "duration_s": plan.duration_s, "seed": plan.seed,
            "sweep": "log" if plan.kind == "chirp-log" else "linear",
            "phases": plan.phase, "period_s": plan.period_samples * plan.Ts}
