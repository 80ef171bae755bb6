"""Plants as the drive simulates them: exact ZOH state space at the loop rate.

The physics lives in :mod:`protocol.catalog` (physical parameter dataclasses) and
:class:`protocol.plant.PlantModel`; this module only chooses the *simulated* form of a
catalog plant and discretises it.

Plant names accepted by :func:`plant_model`
-------------------------------------------
``lens``        lens actuator, input current [A], output ``lens_position`` [um]
``arm``         two-mass robot arm (variants ``default``, ``exact``), input command,
                outputs ``motor_angle`` (the feedback) and ``arm_angle`` [rad]
``arm-exact``   the exact-fit arm variant
``paddle``      two-mass paddle with TORQUE input (Tanemura-Chida Eqs. 39-40, built from
                :meth:`protocol.catalog.PaddleParams.ss_open`), variants ``P1``/``P2``/
                ``P3`` or ``L=<metres>``, override ``L=...``; outputs ``theta_1`` (feedback)
                and ``theta_2`` [rad]. The minor PD loop of Fig. 8 is then part of the
                drive's control (:mod:`drive_emulator.control.minor_pd`).
``paddle-pd``   the catalog paddle *with* its continuous minor PD loop (input u_p [rad]),
                i.e. ``protocol.catalog.get_model("paddle")``
``arm-onemass``, ``sec23``  the one-mass models of the catalog
any :class:`PlantModel` (e.g. from a user's JSON file via :func:`plant_from_json`)

Discretisation (exact ZOH): with M = [[A, B], [0, 0]] * Ts, expm(M) = [[Ad, Bd], [0, I]],
Cd = C, Dd = D.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.linalg import expm

from protocol.catalog import PaddleParams, get_model
from protocol.errors import ModelError, UnknownNameError
from protocol.plant import PlantModel

__all__ = ["DiscretePlant", "discretize_zoh", "plant_model", "plant_from_json",
           "check_emulatable", "PLANT_NAMES", "MAX_ORDER"]

PLANT_NAMES: tuple[str, ...] = ("lens", "arm", "arm-exact", "paddle", "paddle-pd",
                                "arm-onemass", "sec23")


@dataclass(frozen=True, eq=False)
class DiscretePlant:
    """Exact ZOH discretisation of a :class:`PlantModel` at ``Ts``.

    Attributes
    ----------
    Ad, Bd, Cd, Dd : numpy.ndarray
        x[k+1] = Ad x[k] + Bd u[k];  y[k] = Cd x[k] + Dd u[k]  (Bd n x 1, Cd n_out x n).
    Ts : float
        Sample period [s].
    output_names : tuple of str
        One per row of ``Cd``; the first is the feedback.
    model : PlantModel
        The continuous model discretised.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    Ts: float
    output_names: tuple[str, ...]
    model: PlantModel

    @property
    def n_states(self) -> int:
        return int(self.Ad.shape[0])

    def tf(self, output: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Discrete transfer function (num, den) in descending powers of z, den monic."""
        from scipy import signal

        num, den = signal.ss2tf(self.Ad, self.Bd, self.Cd[output:output + 1],
                                self.Dd[output:output + 1])
        num = np.asarray(num[0], dtype=float)
        scale = max(np.max(np.abs(num)), 1e-300)
        num[np.abs(num) < 1e-13 * scale] = 0.0
        return num / den[0], np.asarray(den, dtype=float) / den[0]



def _rows(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """A matrix as the rows :class:`~protocol.plant.PlantModel` stores."""
    return tuple(tuple(float(x) for x in row) for row in np.atleast_2d(m))

def discretize_zoh(model: PlantModel, Ts: float | None = None) -> DiscretePlant:
    """Exact zero-order-hold discretisation of ``model`` at ``Ts`` (default ``model.Ts``).

    Parameters
    ----------
    model : PlantModel
        Continuous plant (TF or state space).
    Ts : float, optional
        Sample period [s]; must be finite and > 0.

    Raises
    ------
    ModelError
        ``Ts`` not finite / not positive.
    """
    T = model.Ts if Ts is None else Ts
    try:
        T = float(T)
    except (TypeError, ValueError) as err:
        raise ModelError(f"Ts (={Ts!r}) must be a number of seconds") from err
    if not np.isfinite(T) or T <= 0.0:
        raise ModelError(f"Ts (={Ts!r}) must be a finite sample period > 0 s")
    A, B, C, D = (np.asarray(m, dtype=float) for m in model.ss())
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * T
    M[:n, n:] = B * T
    E = expm(M)  # ZOH: [[Ad, Bd], [0, 1]]
    return DiscretePlant(Ad=E[:n, :n].copy(), Bd=E[:n, n:].copy(), Cd=C.copy(), Dd=D.copy(),
                         Ts=T, output_names=tuple(model.output_names), model=model)


def _paddle_torque(variant: str | None, overrides: Mapping[str, float]) -> PlantModel:
    pd = get_model("paddle", variant, **dict(overrides))
    p = PaddleParams.from_params(pd.params)
    A, B, C, D = p.ss_open()
    return PlantModel(name="paddle", variant=pd.variant, Ts=pd.Ts, delay_samples=0,
                      A=_rows(A), B=_rows(B), C=_rows(C), D=_rows(D), input_unit="N m",
                      output_units=("rad", "rad"),
                      output_names=("theta_1", "theta_2"), params=pd.params,
                      description=f"two-mass paddle, torque input, L = {p.L * 1e3:.0f} mm")


def plant_model(name: str, variant: str | None = None,
                overrides: Mapping[str, float] | None = None) -> PlantModel:
    """The continuous model the emulator simulates for ``name`` (see module docstring).

    Parameters
    ----------
    name : str
        One of :data:`PLANT_NAMES`.
    variant : str, optional
        Catalog variant (``"exact"``, ``"P1"``, ``"L=0.435"``, ...).
    overrides : mapping, optional
        Physical parameters to perturb (e.g. ``{"L": 0.435}`` or ``{"zeta": 0.3}``).

    Raises
    ------
    UnknownNameError
        Unknown plant, variant or parameter name.
    ModelError
        A parameter is non-finite or unphysical (e.g. a negative inertia).
    """
    ov = dict(overrides or {})
    if name == "paddle":
        return _paddle_torque(variant, ov)
    if name == "paddle-pd":
        return get_model("paddle", variant, **ov)
    if name not in PLANT_NAMES:
        raise UnknownNameError(f"unknown plant {name!r}; allowed: {list(PLANT_NAMES)}")
    return get_model(name, variant, **ov)


#: the highest plant order a drive runs (states of the true plant)
MAX_ORDER = 12


def check_emulatable(model: PlantModel) -> PlantModel:
    """``model`` if a drive can run it as its plant: order <= :data:`MAX_ORDER`, units of
    the input and of the feedback named (PlantModel itself checks schema, Ts > 0,
    finite coefficients and properness).

    Raises
    ------
    ModelError
        Naming the field and what is allowed.
    """
    if model.order > MAX_ORDER:
        raise ModelError(f"order {model.order} (len(den) - 1 or rows of A) must be <= "
                         f"{MAX_ORDER}")
    if model.order < 1:
        raise ModelError("order 0 (a static gain) is not a plant a position loop can run: "
                         "den needs degree >= 1")
    if not model.input_unit:
        raise ModelError("input_unit must name the unit of the command (A, N m, cmd, ...)")
    if not model.output_units[0]:
        raise ModelError("output_units[0] must name the unit of the feedback (um, mm, m, "
                         "rad, ...)")
    return model


def plant_from_json(text: str | bytes) -> PlantModel:
    """A user's plant from its JSON text (``servotwin.plant/1``); the caller reads the file.

    Raises
    ------
    ModelError
        Malformed JSON or model.
    """
    return PlantModel.from_json(text)
