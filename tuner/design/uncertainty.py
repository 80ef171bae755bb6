"""Model uncertainty: perturbed copies of any plant model, and the uncertainty set.

A :class:`~protocol.plant.PlantModel` (transfer function or state space) is perturbed
through the poles and zeros of its feedback transfer function
G(s) = k prod(s - z_i) / prod(s - p_i):

* ``gain``: k times the factor (the whole frequency response scales);
* ``frequency`` / ``zero_frequency``: every complex pole pair (a resonance) and every
  complex zero pair (an anti-resonance) keeps its damping ratio and has its natural
  frequency scaled, poles and zeros by their own factors. k is kept, so the
  high-frequency asymptote (the inertia) stays and the static gain moves as a stiffness
  change would move it;
* ``damping``: every complex pair's damping ratio times the factor (a pair pushed past
  critical damping becomes two real roots);
* ``extra_delay``: samples added to the loop delay.

Real poles and zeros (integrators, first-order lags) are not modes and stay. The
uncertainty set of the design defaults is gain +/-20 %, mode frequencies +/-10 %,
damping x0.5 and one extra sample of delay (``docs/robust-design.md``).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from protocol.errors import ConfigError, ModelError
from protocol.plant import PlantModel

__all__ = ["Perturbation", "UncertaintySet", "perturb", "DEFAULT_UNCERTAINTY"]


@dataclass(frozen=True)
class Perturbation:
    """One member of an uncertainty set (factors, 1 = nominal).

    Attributes
    ----------
    gain : float
        Factor on the plant gain (> 0).
    frequency : float
        Factor on the natural frequency of every complex pole pair (> 0).
    zero_frequency : float
        Factor on the natural frequency of every complex zero pair (> 0).
    damping : float
        Factor on the damping ratio of every complex pair, poles and zeros (> 0).
    extra_delay : int
        Samples added to the loop delay (>= 0).
    """

    gain: float = 1.0
    frequency: float = 1.0
    zero_frequency: float = 1.0
    damping: float = 1.0
    extra_delay: int = 0

    def __post_init__(self) -> None:
        for name in ("gain", "frequency", "zero_frequency", "damping"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"perturbation {name} (={v!r}) must be a finite factor > 0")
        d = self.extra_delay
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= 100:
            raise ConfigError(f"perturbation extra_delay (={d!r}) must be an integer in "
                              "[0, 100] samples")

    @property
    def nominal(self) -> bool:
        return self == Perturbation()

    def label(self) -> str:
        parts = []
        if self.gain != 1.0:
            parts.append(f"gain x{self.gain:g}")
        if self.frequency != 1.0:
            parts.append(f"modes x{self.frequency:g}")
        if self.zero_frequency != 1.0:
            parts.append(f"anti-resonances x{self.zero_frequency:g}")
        if self.damping != 1.0:
            parts.append(f"damping x{self.damping:g}")
        if self.extra_delay:
            parts.append(f"+{self.extra_delay} sample delay")
        return ", ".join(parts) or "nominal"


def _move_roots(roots: np.ndarray, freq: float, damp: float) -> list[complex]:
    out: list[complex] = []
    scale = max([1.0] + [abs(r) for r in roots])
    for r in roots:
        r = complex(r)
        if r.imag < -1e-12 * scale:
            continue                                   # the conjugate is handled with +imag
        if r.imag <= 1e-12 * scale:
            out.append(complex(r.real, 0.0))
            continue
        w = abs(r) * freq
        zeta = -r.real / abs(r) * damp
        if abs(zeta) < 1.0:
            p = complex(-zeta * w, w * math.sqrt(1.0 - zeta * zeta))
            out += [p, p.conjugate()]
        else:                                          # past critical damping: real pair
            h = w * math.sqrt(zeta * zeta - 1.0)
            out += [complex(-zeta * w + h, 0.0), complex(-zeta * w - h, 0.0)]
    return out


def perturb(model: PlantModel, p: Perturbation) -> PlantModel:
    """``model``'s feedback transfer function with the perturbation ``p`` applied.

    Returns a transfer-function model (the feedback output only) at the same Ts with
    delay ``model.delay_samples + p.extra_delay``.

    Raises
    ------
    ModelError
        The perturbed model is not a valid plant (e.g. a delay beyond 1000 samples).
    """
    if p.nominal:
        return model
    num, den = model.tf(0)
    num = np.trim_zeros(np.asarray(num, dtype=float), "f")
    den = np.asarray(den, dtype=float)
    k = float(num[0]) / float(den[0]) * p.gain
    zs = _move_roots(np.roots(num), p.zero_frequency, p.damping) if num.size > 1 else []
    ps = _move_roots(np.roots(den), p.frequency, p.damping)
    new_num = k * np.real(np.poly(zs)) if zs else np.array([k])
    new_den = np.real(np.poly(ps))
    try:
        return PlantModel(name=f"{model.name} ({p.label()})", variant=model.variant,
                          Ts=model.Ts, delay_samples=model.delay_samples + p.extra_delay,
                          num=tuple(new_num), den=tuple(new_den),
                          input_unit=model.input_unit,
                          output_units=model.output_units[:1],
                          output_names=model.output_names[:1],
                          description=f"{model.description} [{p.label()}]")
    except ModelError as err:
        raise ModelError(f"perturbing {model.name!r} by {p.label()}: {err}") from err


@dataclass(frozen=True)
class UncertaintySet:
    """The models a design must stay stable on: every combination of the extremes.

    Attributes
    ----------
    gain : float
        Relative gain uncertainty: factors 1 - gain, 1, 1 + gain; in [0, 1).
    frequency : float
        Relative mode-frequency uncertainty, poles and zeros independently:
        factors 1 - frequency, 1, 1 + frequency; in [0, 1).
    damping : float
        Damping factor of the lightly damped corner, in (0, 1] (1: no damping
        uncertainty).
    extra_delay : int
        Extra samples of delay of the late corner, >= 0.
    """

    gain: float = 0.2
    frequency: float = 0.1
    damping: float = 0.5
    extra_delay: int = 1

    def __post_init__(self) -> None:
        for name in ("gain", "frequency"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v < 1:
                raise ConfigError(f"uncertainty {name} (={v!r}) must be a relative "
                                  "uncertainty in [0, 1)")
        if not isinstance(self.damping, (int, float)) or not math.isfinite(self.damping) \
                or not 0 < self.damping <= 1:
            raise ConfigError(f"uncertainty damping (={self.damping!r}) must be a factor in "
                              "(0, 1]")
        d = self.extra_delay
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= 100:
            raise ConfigError(f"uncertainty extra_delay (={d!r}) must be an integer in "
                              "[0, 100] samples")

    def perturbations(self, model: PlantModel | None = None) -> tuple[Perturbation, ...]:
        """Every combination (the nominal first). With ``model``, factors that cannot
        change it (no complex pole or zero pair) are left out."""
        has_modes = has_zero_modes = True
        if model is not None:
            num, den = model.tf(0)
            num = np.trim_zeros(np.asarray(num, dtype=float), "f")

            def cplx(c: np.ndarray) -> bool:
                r = np.roots(c) if c.size > 1 else np.zeros(0)
                if r.size == 0:
                    return False
                return bool(np.any(np.abs(r.imag) > 1e-12 * max(1.0, np.max(np.abs(r)))))
            has_modes, has_zero_modes = cplx(np.asarray(den, dtype=float)), cplx(num)

        def levels(rel: float, active: bool = True) -> tuple[float, ...]:
            return (1.0, 1.0 - rel, 1.0 + rel) if rel and active else (1.0,)
        damp = (1.0, self.damping) if self.damping != 1.0 and (has_modes or has_zero_modes) \
            else (1.0,)
        delay = (0, self.extra_delay) if self.extra_delay else (0,)
        out = [Perturbation(g, f, fz, d, n) for g, f, fz, d, n in itertools.product(
            levels(self.gain), levels(self.frequency, has_modes),
            levels(self.frequency, has_zero_modes), damp, delay)]
        return tuple(out)


#: gain +/-20 %, mode frequencies +/-10 %, damping x0.5, one extra sample of delay
DEFAULT_UNCERTAINTY = UncertaintySet()
