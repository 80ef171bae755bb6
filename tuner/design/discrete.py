"""Exact zero-order-hold discretisation of a :class:`PlantModel` at its loop rate.

The LPP design needs the discrete plant as a transfer function n_p(z)/d_p(z) (Eq. 5); the
loop simulator needs it as a state space. Both come from one matrix exponential of the
continuous state space (exact ZOH, no Tustin or series approximation).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from protocol.errors import ConfigError, ModelError
from protocol.plant import PlantModel


@dataclass(frozen=True)
class DiscretePlant:
    """ZOH plant at the sample period ``Ts``.

    Attributes
    ----------
    Ad, Bd, C, D : numpy.ndarray
        Discrete state space (x[k+1] = Ad x[k] + Bd u[k], y[k] = C x[k] + D u[k]).
    num, den : numpy.ndarray
        Transfer function of the feedback output (first output), descending powers of z,
        ``den`` monic: the P(z) of Eq. 5.
    Ts : float
        Sample period [s].
    delay : int
        Computation delay between controller output and plant input [samples].
    """

    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    D: np.ndarray
    num: np.ndarray
    den: np.ndarray
    Ts: float
    delay: int


def zoh(model: PlantModel, Ts: float | None = None, delay: int | None = None
        ) -> DiscretePlant:
    """Exact ZOH discretisation of ``model`` at ``Ts`` (default: the model's Ts).

    Parameters
    ----------
    model : PlantModel
        Continuous plant; the first output is the feedback.
    Ts : float, optional
        Sample period [s]; default ``model.Ts``.
    delay : int, optional
        Computation delay [samples]; default ``model.delay_samples``.

    Raises
    ------
    ConfigError
        Ts not finite and > 0, delay not an integer in [0, 1000].
    ModelError
        A plant with direct feedthrough on the feedback output (D != 0): the digital loops
        here sample y before computing u, a feedthrough plant would need an algebraic loop.
    """
    T = model.Ts if Ts is None else Ts
    if not isinstance(T, (int, float, np.floating)) or not math.isfinite(T) or T <= 0:
        raise ConfigError(f"Ts (={T!r}) must be a finite sample period > 0 s")
    n_del = model.delay_samples if delay is None else delay
    if isinstance(n_del, bool) or not isinstance(n_del, (int, np.integer)) \
            or not 0 <= n_del <= 1000:
        raise ConfigError(f"delay (={n_del!r}) must be an integer number of samples in "
                          "[0, 1000]")
    A, B, C, D = (np.asarray(m, dtype=float) for m in model.ss())
    if abs(D[0, 0]) > 0.0:
        raise ModelError(f"plant {model.name!r} has direct feedthrough D = {D[0, 0]!r} on "
                         "its feedback output; a strictly proper plant is required")
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * T
    M[:n, n:] = B * T
    Md = linalg.expm(M)
    Ad, Bd = Md[:n, :n], Md[:n, n:]
    num, den = signal.ss2tf(Ad, Bd, C[:1], D[:1])
    num = np.asarray(num[0], dtype=float)
    den = np.asarray(den, dtype=float)
    num[np.abs(num) < 1e-13 * np.max(np.abs(num))] = 0.0
    num = np.trim_zeros(num, "f")
    if num.size == 0:
        raise ModelError(f"plant {model.name!r} has a zero transfer function at Ts = {T}")
    den = den / den[0]
    for arr in (Ad, Bd, C, D, num, den):      # shared by cached structures: read-only
        arr.setflags(write=False)
    return DiscretePlant(Ad=Ad, Bd=Bd, C=C, D=D, num=num, den=den, Ts=float(T),
                         delay=int(n_del))
