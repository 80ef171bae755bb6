"""The paddle's minor PD loop (Tanemura-Chida Fig. 8) as part of the drive's control.

    u = kp (u_p - theta_1) - kd * D(z) theta_1,   D(z) = Tustin of s / (tau s + 1)

(P on the error, D on the output only; the discrete version uses Tustin with tau = 1 ms:
docs/design-notes.md, "The PFC paper".) With s = (2/T)(z-1)/(z+1):

    yd[k] = a yd[k-1] + b (y[k] - y[k-1]),   a = (2 tau - T)/(2 tau + T),  b = 2/(2 tau + T)

:func:`cascade` puts an outer controller (its output is u_p) in front of it, giving one
:class:`LinearRealization`; an outer per-sample controller (SAC) enters through the
realisation's ``v`` input (:func:`pd_realization` alone).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from drive_emulator.control.base import LinearRealization
from protocol.errors import ConfigError

__all__ = ["MinorPD", "pd_realization", "cascade"]


@dataclass(frozen=True)
class MinorPD:
    """Minor PD gains: kp [N m/rad], kd [N m s/rad], derivative filter tau [s]."""

    kp: float = 3.5
    kd: float = 1.0
    tau: float = 1e-3

    def __post_init__(self) -> None:
        for name, lo in (("kp", 0.0), ("kd", 0.0), ("tau", 0.0)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
                raise ConfigError(f"minor PD {name} (={v!r}) must be a finite number >= {lo}")
        if self.kp == 0.0:
            raise ConfigError("minor PD kp (=0) must be > 0")
        if self.tau == 0.0:
            raise ConfigError("minor PD tau (=0) must be > 0 (Tustin of a pure "
                              "derivative oscillates at Nyquist)")


def pd_realization(pd: MinorPD, Ts: float) -> LinearRealization:
    """u = kp (v - y) - kd yd; inputs ``[r, y, v]``, states ``[yd[k-1], y[k-1]]``."""
    a = (2.0 * pd.tau - Ts) / (2.0 * pd.tau + Ts)
    b = 2.0 / (2.0 * pd.tau + Ts)
    Ac = np.array([[a, -b], [0.0, 0.0]])
    Bc = np.array([[0.0, b, 0.0], [0.0, 1.0, 0.0]])
    Cc = np.array([-pd.kd * a, pd.kd * b])
    Dc = np.array([0.0, -pd.kp - pd.kd * b, pd.kp])
    # -u/y = kp + kd b (z - 1)/(z - a)
    fb_num = np.polyadd(pd.kp * np.array([1.0, -a]), pd.kd * b * np.array([1.0, -1.0]))
    fb_den = np.array([1.0, -a])
    return LinearRealization(Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, hold=np.zeros(2), fb_num=fb_num,
                             fb_den=fb_den)


def cascade(outer: LinearRealization, pd: MinorPD, Ts: float) -> LinearRealization:
    """Outer controller (output u_p) followed by the minor PD loop, as one realisation.

    The outer integrators stay the clamped ones (anti-windup).
    """
    inner = pd_realization(pd, Ts)
    no, ni = outer.n_states, inner.n_states
    Bi_v = inner.Bc[:, 2]
    Di_v = inner.Dc[2]
    Bi_w = inner.Bc.copy()
    Bi_w[:, 2] = 0.0
    Di_w = inner.Dc.copy()
    Di_w[2] = 0.0
    A = np.zeros((no + ni, no + ni))
    A[:no, :no] = outer.Ac
    A[no:, :no] = np.outer(Bi_v, outer.Cc)
    A[no:, no:] = inner.Ac
    B = np.vstack([outer.Bc, Bi_w + np.outer(Bi_v, outer.Dc)])
    C = np.r_[Di_v * outer.Cc, inner.Cc]
    D = Di_w + Di_v * outer.Dc
    hold = np.r_[outer.hold, np.zeros(ni)]
    num, den = signal.ss2tf(A, B[:, 1:2], C.reshape(1, -1), np.array([[D[1]]]))
    return LinearRealization(Ac=A, Bc=B, Cc=C, Dc=D, hold=hold, fb_num=-np.asarray(num[0]),
                             fb_den=np.asarray(den, dtype=float))
