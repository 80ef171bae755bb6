"""A model error on purpose: the plant a drive simulates, perturbed from the one it declares.

``--perturb gain=1.2,freq=0.9,damping=0.5,delay=+1`` turns the declared model G into the
true plant G' the emulator runs (the declared model 0x2002 stays G), so that a design
on the declared model meets a real model error and an identification can be judged
against a known truth. On the poles p, zeros z and gain k of every output
(``G(s) = k prod(s - z) / prod(s - p)``):

=========  ===================================================================
gain=g     k -> g k: the whole frequency response scaled by g
freq=f     p -> f p, z -> f z, k kept: every resonance / anti-resonance / corner
           moves by the factor f, the high-frequency gain stays (a spring f^2
           stiffer or softer on the same masses)
damping=d  every complex pair (poles and zeros) s^2 + 2 zeta w s + w^2 ->
           s^2 + 2 (d zeta) w s + w^2: damping ratios scaled by d, natural
           frequencies kept; real poles and zeros are untouched
delay=n    n more samples of delay in the loop than declared (n may be negative
           down to the declared delay)
=========  ===================================================================

The perturbed plant is rebuilt from these factors: one output as a transfer function,
several outputs (two-mass plants) as the controllable-form state space of the common
denominator with one numerator per output. Pure; no I/O.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from protocol.errors import ConfigError
from protocol.plant import PlantModel

#: an imaginary part this small (relative to |root|) counts as a real root
_REAL_TOL = 1e-9


@dataclass(frozen=True)
class Perturbation:
    """Factors from the declared to the true plant (see the module docstring).

    Parameters
    ----------
    gain : float
        > 0, multiplies the plant gain.
    freq : float
        > 0, multiplies every pole and zero.
    damping : float
        >= 0, multiplies the damping ratio of every complex pair.
    delay : int
        Extra loop delay [samples] (may be negative, not below the declared delay).
    """

    gain: float = 1.0
    freq: float = 1.0
    damping: float = 1.0
    delay: int = 0

    def __post_init__(self) -> None:
        for name, lo, strict in (("gain", 0.0, True), ("freq", 0.0, True),
                                 ("damping", 0.0, False)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or (v <= lo if strict else v < lo) or v > 100.0:
                rng = "(0, 100]" if strict else "[0, 100]"
                raise ConfigError(f"perturbation {name} (={v!r}) must be a factor in {rng}")
            object.__setattr__(self, name, float(v))
        d: object = self.delay
        if isinstance(d, float) and d.is_integer():
            d = int(d)
        if isinstance(d, bool) or not isinstance(d, int) or not -1000 <= d <= 1000:
            raise ConfigError(f"perturbation delay (={self.delay!r}) must be a whole number "
                              "of samples, e.g. +1")
        object.__setattr__(self, "delay", d)

    @property
    def is_identity(self) -> bool:
        return (self.gain, self.freq, self.damping, self.delay) == (1.0, 1.0, 1.0, 0)

    @classmethod
    def parse(cls, text: str) -> "Perturbation":
        """``"gain=1.2,freq=0.9,damping=0.5,delay=+1"`` (any subset, any order).

        Raises
        ------
        ConfigError
            Unknown key, a value that is no number, a factor out of range.
        """
        allowed = [f.name for f in fields(cls)]
        kw: dict[str, Any] = {}
        for item in str(text).split(","):
            item = item.strip()
            if not item:
                continue
            key, sep, val = item.partition("=")
            key = key.strip()
            if not sep or key not in allowed:
                raise ConfigError(f"--perturb item {item!r} must be KEY=VALUE with KEY one "
                                  f"of {allowed}, e.g. gain=1.2,freq=0.9,damping=0.5,delay=+1")
            if key in kw:
                raise ConfigError(f"--perturb gives {key} twice")
            try:
                kw[key] = int(val, 10) if key == "delay" else float(val)
            except ValueError as err:
                raise ConfigError(f"--perturb {key} (={val.strip()!r}) must be "
                                  f"{'a whole number of samples' if key == 'delay' else 'a number'}"
                                  ) from err
        return cls(**kw)

    @classmethod
    def from_value(cls, value: Any) -> "Perturbation":
        """A ``--perturb`` string or a config file object ``{"gain": 1.2, ...}``."""
        if isinstance(value, str):
            return cls.parse(value)
        if isinstance(value, Mapping):
            allowed = [f.name for f in fields(cls)]
            bad = sorted(set(value) - set(allowed))
            if bad:
                raise ConfigError(f"perturb key(s) {bad} unknown; allowed: {allowed}")
            return cls(**dict(value))
        raise ConfigError(f"perturb (={value!r}) must be a string like 'gain=1.2,delay=+1' "
                          "or an object")

    def to_dict(self) -> dict[str, Any]:
        return {"gain": self.gain, "freq": self.freq, "damping": self.damping,
                "delay": self.delay}

    def __str__(self) -> str:
        return f"gain={self.gain:g},freq={self.freq:g},damping={self.damping:g}," \
               f"delay={self.delay:+d}"

    # ------------------------------------------------------------------ apply
    def _roots(self, r: np.ndarray) -> np.ndarray:
        """Scaled roots: frequency by ``freq``, complex pairs' damping by ``damping``."""
        r = np.asarray(r, dtype=complex) * self.freq
        out: list[complex] = []
        for x in r:
            w = abs(x)
            if w == 0.0 or abs(x.imag) <= _REAL_TOL * w:
                out.append(complex(x.real, 0.0))
            elif x.imag > 0:                      # one per pair; the conjugate follows
                zeta = -x.real / w * self.damping
                out.extend(np.roots([1.0, 2.0 * zeta * w, w * w]).astype(complex))
        return np.asarray(out, dtype=complex)

    def apply(self, model: PlantModel) -> PlantModel:
        """The true plant for the declared ``model``.

        Raises
        ------
        ConfigError
            The extra delay would make the total delay negative.
        """
        if self.is_identity:
            return model
        delay = model.delay_samples + self.delay
        if delay < 0:
            raise ConfigError(f"perturbation delay (={self.delay:+d}) is below the declared "
                              f"delay of {model.delay_samples} samples")
        den = None
        nums = []
        for i in range(model.n_outputs):
            num_i, den_i = model.tf(i)
            if den is None:
                den = np.real(np.poly(self._roots(np.roots(den_i))))
            k = float(np.trim_zeros(num_i, "f")[0]) if np.any(num_i) else 0.0
            z: Any = np.roots(np.trim_zeros(num_i, "f")) if np.count_nonzero(num_i) else []
            nums.append(self.gain * k * np.atleast_1d(np.real(np.poly(self._roots(np.asarray(z))))))
        assert den is not None
        base = model.to_dict()
        for key in ("num", "den", "A", "B", "C", "D"):
            base.pop(key, None)
        base.update(delay_samples=delay,
                    description=(model.description + f", perturbed {self}").lstrip(", "))
        if model.n_outputs == 1:
            base.update(num=list(nums[0]), den=list(den))
        else:
            from scipy import signal

            n = len(den)
            numm = np.zeros((len(nums), n))
            for i, nu in enumerate(nums):
                numm[i, n - len(nu):] = nu
            with warnings.catch_warnings():      # the padded leading zeros of a strictly
                warnings.simplefilter("ignore", signal.BadCoefficients)   # proper row
                A, B, C, D = signal.tf2ss(numm, den)
            base.update(A=A.tolist(), B=B.tolist(), C=C.tolist(), D=D.tolist())
        return PlantModel.from_dict(base)
