"""The papers' nominal plants, from their physical parameters.

``get_model(name, variant=None, **overrides)`` returns a :class:`PlantModel`; physical
parameters can be overridden by keyword (perturbation studies, a drive running L = 435 mm
while the tuner designs for 290 mm). docs/design-notes.md says where each number comes
from and which printed values are read differently.

=============  ==========================================================  ======  =====
name           model                                                       Ts      delay
=============  ==========================================================  ======  =====
lens           gain / (s^2 + 2 zeta w s + w^2), w = 2 pi f0 (Urakawa 3.1)   100 us  3
arm-onemass    Gp / (s (T0 s + 1)), Gp = 71.07, T0 = 0.2067 (Urakawa 4.1)   500 us  1
sec23          Gp / (s (T0 s + 1)), Gp = 745.3, T0 = 0.2268 (Urakawa 2.3)   500 us  1
arm            two-mass robot arm, motor + arm angle (variants default,    500 us  1
               exact); ``arm-exact`` is the exact-fit variant
paddle         two-mass paddle with its minor PD loop (Tanemura-Chida       2 ms    0
               Eqs. 39-43), variants P1 / P2 / P3 or any L [m]
=============  ==========================================================  ======  =====
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, ClassVar, Mapping

import numpy as np

from protocol.errors import ModelError, UnknownNameError
from protocol.plant import PlantModel


def _check_params(obj: Any, positive: tuple[str, ...], nonneg: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, str):
            continue
        try:
            fv = float(v)
        except (TypeError, ValueError) as err:
            raise ModelError(f"{f.name} (={v!r}) must be a number") from err
        if not math.isfinite(fv):
            raise ModelError(f"{f.name} (={v!r}) must be finite")
        if f.name in positive and fv <= 0.0:
            raise ModelError(f"{f.name} (={v!r}) must be > 0")
        if f.name in nonneg and fv < 0.0:
            raise ModelError(f"{f.name} (={v!r}) must be >= 0")


# ------------------------------------------------------------------------ lens
@dataclass(frozen=True)
class LensParams:
    """Spring-mass lens actuator: y/u = gain / (s^2 + 2 zeta w s + w^2), w = 2 pi f0."""

    gain: float = 3.8e5    # [um/s^2 per A]
    f0: float = 60.0       # resonance [Hz]
    zeta: float = 0.25     # damping ratio [-]

    RANGES: ClassVar[Mapping[str, tuple[float, float]]] = {
        "gain": (1e3, 1e7), "f0": (1.0, 1000.0), "zeta": (0.0, 2.0)}

    def __post_init__(self) -> None:
        _check_params(self, positive=("gain", "f0"), nonneg=("zeta",))

    @property
    def w0(self) -> float:
        return 2.0 * math.pi * self.f0

    def ss(self) -> tuple[np.ndarray, ...]:
        """States [position, velocity]; output position."""
        w = self.w0
        A = np.array([[0.0, 1.0], [-w * w, -2.0 * self.zeta * w]])
        B = np.array([[0.0], [self.gain]])
        C = np.array([[1.0, 0.0]])
        return A, B, C, np.zeros((1, 1))


# ------------------------------------------------------------------ one-mass
@dataclass(frozen=True)
class OneMassParams:
    """Gp / (s (T0 s + 1)): the one-mass motor model of Urakawa Fig. 2."""

    Gp: float = 71.07      # [rad/s per unit command]
    T0: float = 0.2067     # mechanical time constant [s]

    RANGES: ClassVar[Mapping[str, tuple[float, float]]] = {
        "Gp": (0.1, 1e4), "T0": (1e-3, 10.0)}

    def __post_init__(self) -> None:
        _check_params(self, positive=("Gp", "T0"))


# ------------------------------------------------------------------ two-mass arm
@dataclass(frozen=True)
class TwoMassParams:
    """Two-mass arm: motor inertia Jm, arm inertia JL, shaft k and c, frictions Bm, BL.

    Jm dwm/dt = u - Bm wm - k (thm - thL) - c (wm - wL)
    JL dwL/dt = -BL wL + k (thm - thL) + c (wm - wL)
    """

    Jm: float = 1.4542e-3
    JL: float = 1.4542e-3
    k: float = 15.58
    c: float = 9.999e-3
    Bm: float = 1.4071e-2
    BL: float = 0.0

    RANGES: ClassVar[Mapping[str, tuple[float, float]]] = {
        "Jm": (1e-6, 1.0), "JL": (1e-6, 1.0), "k": (1e-2, 1e4), "c": (0.0, 10.0),
        "Bm": (0.0, 10.0), "BL": (0.0, 10.0)}

    def __post_init__(self) -> None:
        _check_params(self, positive=("Jm", "JL", "k"), nonneg=("c", "Bm", "BL"))
        if self.Bm + self.BL <= 0.0:
            raise ModelError(f"Bm + BL (={self.Bm + self.BL!r}) must be > 0 (the model "
                             "is normalised to Gp = 1/(Bm+BL))")

    def ss(self) -> tuple[np.ndarray, ...]:
        """States [thm, wm, thL, wL]; outputs motor angle, arm angle."""
        Jm, JL, k, c, Bm, BL = self.Jm, self.JL, self.k, self.c, self.Bm, self.BL
        A = np.array([
            [0.0, 1.0, 0.0, 0.0],
            [-k / Jm, -(Bm + c) / Jm, k / Jm, c / Jm],
            [0.0, 0.0, 0.0, 1.0],
            [k / JL, c / JL, -k / JL, -(BL + c) / JL],
        ])
        B = np.array([[0.0], [1.0 / Jm], [0.0], [0.0]])
        C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        return A, B, C, np.zeros((2, 1))

    @property
    def antiresonance_hz(self) -> float:
        return math.sqrt(self.k / self.JL) / (2 * math.pi)

    @property
    def resonance_hz(self) -> float:
        return math.sqrt(self.k * (self.Jm + self.JL) / (self.Jm * self.JL)) / (2 * math.pi)


ARM_VARIANTS: dict[str, TwoMassParams] = {
    "default": TwoMassParams(),
    "exact": TwoMassParams(Jm=8.394e-4, JL=2.069e-3, k=22.62, c=5.33e-4, Bm=9.26e-4,
                           BL=1.314e-2),
}


# ------------------------------------------------------------------ paddle
@dataclass(frozen=True)
class PaddleParams:
    """Two-mass paddle of Tanemura-Chida Eqs. 39-40 and its minor PD loop (Fig. 8).

    J1 th1'' + K th1 - K th2 + (D1 + D2) th1' - D2 th2' = u
    J2 th2'' + K th2 - K th1 + D2 th2' - D2 th1' = 0
    u = kp (u_p - th1) - kd th1'
    """

    J1: float = 0.0432
    J2: float = 0.10805
    K: float = 14.8986
    D1: float = 0.05
    D2: float = 1.0e-4
    kp: float = 3.5
    kd: float = 1.0
    L: float = 0.290       # mass position [m] (informational unless built from L)

    RANGES: ClassVar[Mapping[str, tuple[float, float]]] = {
        "J1": (1e-3, 10.0), "J2": (1e-3, 10.0), "K": (0.1, 1e3), "D1": (0.0, 10.0),
        "D2": (0.0, 10.0), "kp": (1e-2, 1e3), "kd": (0.0, 1e2), "L": (0.0, 1.0)}

    def __post_init__(self) -> None:
        _check_params(self, positive=("J1", "J2", "K", "kp"),
                      nonneg=("D1", "D2", "kd", "L"))

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "PaddleParams":
        """The paddle of a model's parameters (any other entries left aside)."""
        return cls(**{f.name: float(params[f.name]) for f in fields(cls)})

    @classmethod
    def from_length(cls, L: float, **kw: float) -> "PaddleParams":
        """Smooth model for any L [m] (docs/design-notes.md): J2 = 0.0579 + 0.5823 L^2,
        1/K = 0.05807 + 1.2940 L^4."""
        if not math.isfinite(L) or not 0.0 <= L <= 1.0:
            raise ModelError(f"L (={L!r}) must be a mass position in [0, 1] m")
        J2 = 0.0579 + 0.5823 * L * L
        K = 1.0 / (0.05807 + 1.2940 * L ** 4)
        return cls(J2=J2, K=K, L=L, **kw)

    def ss_open(self) -> tuple[np.ndarray, ...]:
        """Torque input u; states [th1, w1, th2, w2]; outputs th1, th2."""
        J1, J2, K, D1, D2 = self.J1, self.J2, self.K, self.D1, self.D2
        A = np.array([
            [0.0, 1.0, 0.0, 0.0],
            [-K / J1, -(D1 + D2) / J1, K / J1, D2 / J1],
            [0.0, 0.0, 0.0, 1.0],
            [K / J2, D2 / J2, -K / J2, -D2 / J2],
        ])
        B = np.array([[0.0], [1.0 / J1], [0.0], [0.0]])
        C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        return A, B, C, np.zeros((2, 1))

    def ss(self) -> tuple[np.ndarray, ...]:
        """With the minor PD loop: input u_p (position command of the PD loop)."""
        A, B, C, D = self.ss_open()
        # u = kp u_p - kp th1 - kd w1
        K_fb = np.array([[self.kp, self.kd, 0.0, 0.0]])
        return A - B @ K_fb, B * self.kp, C, D


PADDLE_VARIANTS: dict[str, PaddleParams] = {
    "P1": PaddleParams(J2=0.16762, K=9.5766, D2=2.0e-3, L=0.435),
    "P2": PaddleParams(J2=0.10805, K=14.8986, D2=1.0e-4, L=0.290),
    "P3": PaddleParams(J2=0.06938, K=17.0295, D2=1.0e-4, L=0.145),
}


# ------------------------------------------------------------------ registry
def _override(base: Any, overrides: dict[str, float]) -> Any:
    allowed = {f.name for f in fields(base)}
    bad = sorted(set(overrides) - allowed)
    if bad:
        raise UnknownNameError(f"unknown parameter(s) {bad} for {type(base).__name__}; "
                               f"allowed: {sorted(allowed)}")
    return replace(base, **overrides)


def _as_params(p: Any) -> dict[str, float]:
    return {f.name: float(getattr(p, f.name)) for f in fields(p)}


def _lens(variant: str, ov: dict[str, float]) -> PlantModel:
    p = _override(LensParams(), ov)
    w = p.w0
    return PlantModel(name="lens", Ts=1e-4, delay_samples=3, num=(p.gain,),
                      den=(1.0, 2.0 * p.zeta * w, w * w), input_unit="A",
                      output_units=("um",), output_names=("lens_position",),
                      params=_as_params(p),
                      description=f"spring-mass lens actuator, {p.f0:g} Hz, zeta {p.zeta:g}")


def _onemass(name: str, default: OneMassParams
             ) -> Callable[[str, dict[str, Any]], PlantModel]:
    def build(variant: str, ov: dict[str, float]) -> PlantModel:
        p = _override(default, ov)
        return PlantModel(name=name, Ts=5e-4, delay_samples=1, num=(p.Gp,),
                          den=(p.T0, 1.0, 0.0), input_unit="cmd",
                          output_units=("rad",), output_names=("motor_angle",),
                          params=_as_params(p),
                          description=f"one-mass motor Gp/(s(T0 s+1)), Gp={p.Gp:g}, "
                                      f"T0={p.T0:g}")
    return build


def _arm(variant: str, ov: dict[str, float]) -> PlantModel:
    key = variant or "default"
    if key not in ARM_VARIANTS:
        raise UnknownNameError(f"unknown arm variant {variant!r}; allowed: "
                               f"{sorted(ARM_VARIANTS)}")
    p = _override(ARM_VARIANTS[key], ov)
    A, B, C, D = p.ss()
    return PlantModel(name="arm", variant=key, Ts=5e-4, delay_samples=1, A=A, B=B, C=C, D=D,
                      input_unit="cmd", output_units=("rad", "rad"),
                      output_names=("motor_angle", "arm_angle"), params=_as_params(p),
                      description=f"two-mass robot arm ({key}): anti-resonance "
                                  f"{p.antiresonance_hz:.1f} Hz, resonance "
                                  f"{p.resonance_hz:.1f} Hz")


def _arm_exact(variant: str, ov: dict[str, float]) -> PlantModel:
    if variant not in ("", "exact"):
        raise UnknownNameError(f"arm-exact has no variant {variant!r}")
    return _arm("exact", ov)


def _paddle(variant: str, ov: dict[str, float]) -> PlantModel:
    key = variant or "P2"
    if key in PADDLE_VARIANTS:
        base = PADDLE_VARIANTS[key]
    elif key.startswith("L="):
        try:
            L = float(key[2:])
        except ValueError as err:
            raise UnknownNameError(f"paddle variant {variant!r}: L=<metres> expected") from err
        base = PaddleParams.from_length(L)
    else:
        raise UnknownNameError(f"unknown paddle variant {variant!r}; allowed: "
                               f"{sorted(PADDLE_VARIANTS)} or L=<metres>")
    if "L" in ov and key in PADDLE_VARIANTS:
        # a new L re-derives J2 and K from the smooth model, keeping the other values
        L = float(ov.pop("L"))
        smooth = PaddleParams.from_length(L)
        base = replace(base, J2=smooth.J2, K=smooth.K, L=L)
        key = f"L={L:g}"
    p = _override(base, ov)
    A, B, C, D = p.ss()
    return PlantModel(name="paddle", variant=key, Ts=2e-3, delay_samples=0, A=A, B=B, C=C,
                      D=D, input_unit="rad", output_units=("rad", "rad"),
                      output_names=("theta_1", "theta_2"), params=_as_params(p),
                      description=f"two-mass paddle with minor PD loop, L = "
                                  f"{p.L * 1e3:.0f} mm")


_REGISTRY: dict[str, tuple[Callable[[str, dict[str, Any]], PlantModel], tuple[str, ...]]] = {
    "lens": (_lens, ()),
    "arm-onemass": (_onemass("arm-onemass", OneMassParams()), ()),
    "sec23": (_onemass("sec23", OneMassParams(Gp=745.3, T0=0.2268)), ()),
    "arm": (_arm, tuple(ARM_VARIANTS)),
    "arm-exact": (_arm_exact, ()),
    "paddle": (_paddle, tuple(PADDLE_VARIANTS)),
}


#: The physical ranges of each catalog plant (the ``RANGES`` of its parameter record).
_RANGES: dict[str, Mapping[str, tuple[float, float]]] = {
    "lens": LensParams.RANGES, "arm-onemass": OneMassParams.RANGES,
    "sec23": OneMassParams.RANGES, "arm": TwoMassParams.RANGES,
    "arm-exact": TwoMassParams.RANGES, "paddle": PaddleParams.RANGES}


def names() -> tuple[str, ...]:
    """Catalog plant names."""
    return tuple(_REGISTRY)


def physical_ranges(name: str) -> Mapping[str, tuple[float, float]]:
    """The physical range [low, high] of each parameter of catalog plant ``name``: what
    a real actuator of this kind can have (a drive refuses a simulated plant outside it;
    design studies may go further). The nominal values of every variant lie inside.

    Raises
    ------
    UnknownNameError
        Unknown plant.
    """
    if name not in _RANGES:
        raise UnknownNameError(f"unknown plant {name!r}; allowed: {list(_REGISTRY)}")
    return dict(_RANGES[name])


def variants(name: str) -> tuple[str, ...]:
    """Named variants of a catalog plant (may be empty)."""
    if name not in _REGISTRY:
        raise UnknownNameError(f"unknown plant {name!r}; allowed: {list(_REGISTRY)}")
    return _REGISTRY[name][1]


def get_model(name: str, variant: str | None = None, **overrides: float) -> PlantModel:
    """The catalog model ``name`` (optionally a variant and overridden parameters).

    Raises
    ------
    UnknownNameError
        Unknown plant, variant or parameter name.
    ModelError
        A parameter is not finite or out of its physical range.
    """
    if name not in _REGISTRY:
        raise UnknownNameError(f"unknown plant {name!r}; allowed: {list(_REGISTRY)}")
    build, _ = _REGISTRY[name]
    return build(variant or "", dict(overrides))
