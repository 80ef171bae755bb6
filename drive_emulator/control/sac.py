"""Simple adaptive control (SAC) with a parallel feedforward compensator (PFC).

Tanemura & Chida, Eqs. 2-9 (Fig. 1) and Sec. 5.5 (discrete implementation):

* reference model ``Gm`` (Eq. 2, controllable canonical form), PFC ``Gf`` (Eq. 10),
  augmented output error ``e_a = y_p + y_f - y_m`` (Eq. 4);
* ``u_p = k' z`` with ``z = [e_a, x_m', u_m]'`` (Eq. 5), ``k = k_P + k_I`` (Eq. 6),
  ``k_P = -Gamma_P z e_a`` (Eq. 7), ``dk_I/dt = -Gamma_I z e_a - sigma k_I`` (Eq. 8),
  ``sigma = e_a^2/(1 + e_a^2) sigma_1 + sigma_2`` (Eq. 9);
* discrete (Sec. 5.5): Gm and Gf by zero-order hold at ``Ts``, ``k_I`` by forward Euler.

:class:`SACParams` is the flat, validated parameter set (a dict of floats, as a drive
takes it as a staged set); :class:`SACLoop` is the per-sample law (pure: no clock, no
I/O; state in numpy arrays). The two ``simulate_*`` functions are reference harnesses
that close the loop around the paddle two-mass plant (torque input) with its minor PD
loop, continuous (``solve_ivp``) and digital at ``Ts`` (plant ZOH, Tustin of the
approximate derivative ``s/(tau s + 1)``), until the emulator's stepper hosts the loop.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from protocol.catalog import PaddleParams
from protocol.errors import ConfigError, UnknownNameError, require_finite

__all__ = ["SACParams", "SACLoop", "SACTrace", "square_wave", "simulate_sac_discrete",
           "simulate_sac_continuous"]

_KEY = re.compile(r"^(Gm_b|Gm_a|Gamma_P_|Gamma_I_|k_I0_|Gf_b|Gf_a)(\d+)$")
_SCALARS = ("sigma_1", "sigma_2", "ref_scale")


def _hurwitz_monic(a_low: np.ndarray) -> bool:
    """Is s^n + a_{n-1} s^{n-1} + ... + a_0 Hurwitz? (a_low ascending)."""
    return bool(np.all(np.roots(np.concatenate([[1.0], a_low[::-1]])).real < 0))


def _ccf(b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical form of (b_0 + ... + b_{n-1} s^{n-1}) / (s^n + a_{n-1}
    s^{n-1} + ... + a_0): x' = A x + B u, y = C x (states x_1, x_1', ...)."""
    n = a.size
    A = np.eye(n, n, 1)
    A[-1, :] = -a
    B = np.zeros(n)
    B[-1] = 1.0
    C = np.zeros(n)
    C[:b.size] = b
    return A, B, C


@dataclass(frozen=True, eq=False)
class SACParams:
    """SAC parameter set: Gm, Gamma_P, Gamma_I (diagonals), sigma_1, sigma_2, k_I(0),
    the PFC and a reference scale.

    Attributes
    ----------
    gm_b, gm_a : ndarray
        Gm numerator (ascending, up to degree n_m - 1) and monic denominator
        coefficients a_0..a_{n_m-1} (Eq. 49).
    gamma_p, gamma_i : ndarray, shape (n_m + 2,)
        Diagonals of Gamma_P and Gamma_I (Eq. 50), ordered like z = [e_a, x_m, u_m].
    sigma_1, sigma_2 : float
        Eq. 9 / Eq. 51.
    k_i0 : ndarray, shape (n_m + 2,)
        k_I(0) of Eq. 52.
    gf_b, gf_a : ndarray
        PFC numerator b_0..b_{n-1} and monic denominator a_0..a_{n-1} (Eq. 10).
    ref_scale : float
        u_m = ref_scale * command (1/offset ratio compensates Gp(0)/Ga(0)).
    """

    gm_b: np.ndarray
    gm_a: np.ndarray
    gamma_p: np.ndarray
    gamma_i: np.ndarray
    sigma_1: float
    sigma_2: float
    k_i0: np.ndarray
    gf_b: np.ndarray
    gf_a: np.ndarray
    ref_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gm_b", "gm_a", "gamma_p", "gamma_i", "k_i0", "gf_b", "gf_a"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)                      # frozen all the way down
            object.__setattr__(self, name, arr)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SACParams) and self.to_dict() == other.to_dict()

    @property
    def n_z(self) -> int:
        return self.gm_a.size + 2

    @classmethod
    def from_dict(cls, d: Mapping[str, float]) -> "SACParams":
        """Validate a whole flat parameter set and build it (nothing half-applied).

        Keys: ``Gm_b<i>``, ``Gm_a<i>`` (i = 0..n_m-1), ``Gamma_P_<i>``, ``Gamma_I_<i>``,
        ``k_I0_<i>`` (i = 0..n_m+1), ``sigma_1``, ``sigma_2``, ``Gf_b<i>``, ``Gf_a<i>``
        (i = 0..n-1), ``ref_scale`` (optional, default 1).

        Raises
        ------
        UnknownNameError
            A key that is not a SAC parameter.
        ConfigError
            A missing, non-finite or out-of-range value (Gammas > 0, sigma_1 > 0,
            sigma_2 >= 0, ref_scale > 0, Gm and Gf Hurwitz, Gf strictly proper).
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"SAC parameters must be a mapping, got {type(d).__name__}")
        groups: dict[str, dict[int, float]] = {}
        scalars: dict[str, float] = {}
        for key, raw in d.items():
            v = require_finite(f"SAC parameter {key}", raw)
            if key in _SCALARS:
                scalars[key] = v
                continue
            m = _KEY.match(str(key))
            if m is None:
                raise UnknownNameError(
                    f"unknown SAC parameter {key!r}; allowed: Gm_b<i>, Gm_a<i>, Gamma_P_<i>, "
                    f"Gamma_I_<i>, k_I0_<i>, Gf_b<i>, Gf_a<i>, {', '.join(_SCALARS)}")
            groups.setdefault(m.group(1), {})[int(m.group(2))] = v

        def vec(prefix: str, size: int | None = None) -> np.ndarray:
            g = groups.get(prefix, {})
            n = size if size is not None else len(g)
            missing = [f"{prefix}{i}" for i in range(n) if i not in g]
            extra = sorted(f"{prefix}{i}" for i in g if i >= n)
            if n == 0 or missing:
                raise ConfigError(f"SAC parameters lack {missing or [prefix + '0']}")
            if extra:
                raise ConfigError(f"SAC parameters {extra} exceed the expected size {n}")
            return np.array([g[i] for i in range(n)])

        gm_a = vec("Gm_a")
        n_m = gm_a.size
        gm_b = np.array([groups.get("Gm_b", {}).get(i, 0.0) for i in range(n_m)])
        if any(i >= n_m for i in groups.get("Gm_b", {})):
            raise ConfigError(f"Gm numerator degree must be < n_m (={n_m})")
        if not np.any(gm_b):
            raise ConfigError("Gm numerator (Gm_b<i>) must not be zero")
        nz = n_m + 2
        gamma_p = vec("Gamma_P_", nz)
        gamma_i = vec("Gamma_I_", nz)
        k_i0 = vec("k_I0_", nz)
        gf_a = vec("Gf_a")
        gf_b = vec("Gf_b", gf_a.size)
        for name, arr in (("Gamma_P", gamma_p), ("Gamma_I", gamma_i)):
            bad = [f"{name}_{i} (={v!r})" for i, v in enumerate(arr) if v <= 0.0]
            if bad:
                raise ConfigError(f"{', '.join(bad)} must be > 0 (Gamma = Gamma' > 0, Eq. 9)")
        for name in ("sigma_1", "sigma_2"):
            if name not in scalars:
                raise ConfigError(f"SAC parameters lack {name!r}")
        if scalars["sigma_1"] <= 0.0:
            raise ConfigError(f"sigma_1 (={scalars['sigma_1']!r}) must be > 0 (Eq. 9)")
        if scalars["sigma_2"] < 0.0:
            raise ConfigError(f"sigma_2 (={scalars['sigma_2']!r}) must be >= 0 (Eq. 9)")
        ref_scale = scalars.get("ref_scale", 1.0)
        if ref_scale <= 0.0:
            raise ConfigError(f"ref_scale (={ref_scale!r}) must be > 0")
        if not _hurwitz_monic(gm_a):
            raise ConfigError(f"Gm denominator (Gm_a = {gm_a.tolist()}) must be Hurwitz")
        if not _hurwitz_monic(gf_a):
            raise ConfigError(f"PFC denominator (Gf_a = {gf_a.tolist()}) must be Hurwitz")
        if not np.any(gf_b):
            raise ConfigError("PFC numerator (Gf_b<i>) must not be zero")
        return cls(gm_b, gm_a, gamma_p, gamma_i, scalars["sigma_1"], scalars["sigma_2"],
                   k_i0, gf_b, gf_a, ref_scale)

    def to_dict(self) -> dict[str, float]:
        """The flat set (inverse of :meth:`from_dict`)."""
        d: dict[str, float] = {}
        for prefix, arr in (("Gm_b", self.gm_b), ("Gm_a", self.gm_a),
                            ("Gamma_P_", self.gamma_p), ("Gamma_I_", self.gamma_i),
                            ("k_I0_", self.k_i0), ("Gf_b", self.gf_b), ("Gf_a", self.gf_a)):
            d.update({f"{prefix}{i}": float(v) for i, v in enumerate(arr)})
        d.update(sigma_1=self.sigma_1, sigma_2=self.sigma_2, ref_scale=self.ref_scale)
        return d

    def gm_ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous Gm in controllable canonical form (A_m, b_m, c_m)."""
        return _ccf(self.gm_b, self.gm_a)

    def gf_ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous PFC in controllable canonical form (A_f, b_f, c_f)."""
        return _ccf(self.gf_b, self.gf_a)


def _zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of x' = A x + B u."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = B
    E = expm(M * Ts)
    return E[:n, :n], E[:n, n]


def _sigma(e_a: float, sigma_1: float, sigma_2: float) -> float:
    e2 = e_a * e_a
    return e2 / (1.0 + e2) * sigma_1 + sigma_2              # Eq. 9


class SACLoop:
    """Discrete SAC law (Sec. 5.5), one call of :meth:`step` per sample.

    Parameters
    ----------
    params : SACParams
    Ts : float
        Sample period [s] (the paper uses 2 ms).

    Attributes
    ----------
    x_m : ndarray, shape (n_m,)
        Reference-model state (ZOH of Gm).
    x_f : ndarray, shape (n,)
        PFC state (ZOH of Gf).
    k_I : ndarray, shape (n_m + 2,)
        Integral adaptive gains (forward Euler of Eq. 8).
    e_a, y_m, y_f, u_m : float
        Values of the last sample.
    k : ndarray
        Total gains k = k_P + k_I of the last sample (Eq. 6).
    """

    def __init__(self, params: SACParams, Ts: float) -> None:
        if not isinstance(params, SACParams):
            raise ConfigError(f"params must be SACParams, got {type(params).__name__}")
        if not isinstance(Ts, (int, float)) or not math.isfinite(Ts) or not 0 < Ts <= 1.0:
            raise ConfigError(f"Ts (={Ts!r}) must be a sample period in (0, 1] s")
        self.params = params
        self.Ts = float(Ts)
        A_m, b_m, self.c_m = params.gm_ss()
        A_f, b_f, self.c_f = params.gf_ss()
        self.Ad_m, self.Bd_m = _zoh(A_m, b_m, self.Ts)
        self.Ad_f, self.Bd_f = _zoh(A_f, b_f, self.Ts)
        self.reset()

    @classmethod
    def from_parameter_set(cls, d: Mapping[str, float], Ts: float) -> "SACLoop":
        """Build from a flat staged set (validated as a whole by SACParams.from_dict)."""
        return cls(SACParams.from_dict(d), Ts)

    def reset(self) -> None:
        """Zero the model and PFC states; k_I back to k_I(0)."""
        p = self.params
        self.x_m = np.zeros(p.gm_a.size)
        self.x_f = np.zeros(p.gf_a.size)
        self.k_I = p.k_i0.astype(float).copy()
        self.k = self.k_I.copy()
        self._z = np.zeros(p.n_z)
        self.e_a = self.y_m = self.y_f = self.u_m = 0.0

    def step(self, y_p: float, command: float) -> float:
        """One sample: measured plant output ``y_p`` and the command at this sample;
        returns the control input ``u_p`` held until the next sample.

        Parameters
        ----------
        y_p : float
            Plant output at this sample [rad].
        command : float
            Reference command r; the model input is ``u_m = ref_scale * r``.

        Returns
        -------
        u_p : float
        """
        p = self.params
        u_m = p.ref_scale * float(command)
        y_m = float(self.c_m @ self.x_m)
        y_f = float(self.c_f @ self.x_f)
        e_a = float(y_p) + y_f - y_m                         # Eq. 4 with y_a = y_p + y_f
        z = self._z                                           # Eq. 5: [e_a, x_m, u_m]
        z[0] = e_a
        z[1:-1] = self.x_m
        z[-1] = u_m
        k = -p.gamma_p * z * e_a + self.k_I                  # Eqs. 6-7
        u_p = float(k @ z)                                   # Eq. 5
        sig = _sigma(e_a, p.sigma_1, p.sigma_2)
        self.k_I = self.k_I + self.Ts * (-p.gamma_i * z * e_a - sig * self.k_I)  # Eq. 8
        self.x_m = self.Ad_m @ self.x_m + self.Bd_m * u_m
        self.x_f = self.Ad_f @ self.x_f + self.Bd_f * u_p
        self.k, self.e_a, self.y_m, self.y_f, self.u_m = k, e_a, y_m, y_f, u_m
        return u_p


# ------------------------------------------------------------- harnesses
@dataclass(frozen=True)
class SACTrace:
    """Signals of a SAC simulation at the sample instants.

    Attributes
    ----------
    t : ndarray [s]
    u_p : ndarray
        SAC output (command of the PD loop) [rad].
    u : ndarray
        Torque of the PD loop [N m].
    y_p, y_m, y_f, e_a : ndarray [rad]
    k : ndarray, shape (N, n_z)
        Adaptive gains k = k_P + k_I.
    """

    t: np.ndarray
    u_p: np.ndarray
    u: np.ndarray
    y_p: np.ndarray
    y_m: np.ndarray
    y_f: np.ndarray
    e_a: np.ndarray
    k: np.ndarray


def square_wave(t: np.ndarray | float, period: float = 50.0, amplitude: float = 1.0
                ) -> np.ndarray:
    """+amplitude for the first half of each period, -amplitude for the second (u_m of
    Sec. 5.4)."""
    ph = np.mod(np.asarray(t, dtype=float), period)
    return np.where(ph < period / 2.0, amplitude, -amplitude)


def _check_sim(t_end: float, Ts: float, tau: float) -> int:
    for name, v in (("t_end", t_end), ("Ts", Ts)):
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{name} (={v!r}) must be > 0 s")
    if not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau < 0:
        raise ConfigError(f"tau (={tau!r}) must be >= 0 s")
    return int(round(t_end / Ts))


def simulate_sac_discrete(params: SACParams, plant: PaddleParams, t_end: float,
                          Ts: float = 2e-3, tau: float = 1e-3, period: float = 50.0,
                          amplitude: float = 1.0) -> SACTrace:
    """Digital SAC at ``Ts`` on the paddle (Sec. 5.5).

    Per sample k: ``u_p[k] = SAC(theta_1[k], r[k])``; the PD loop
    ``u = kp (u_p - theta_1) - kd D theta_1`` with ``D`` the Tustin discretisation of
    ``s/(tau s + 1)``; the torque is held (ZOH) over the sample and the two-mass plant
    (Eqs. 39-40) advances by its exact ZOH discretisation.

    Parameters
    ----------
    params : SACParams
    plant : PaddleParams
        Physical plant (J1, J2, K, D1, D2) and the PD gains kp, kd.
    t_end : float
        Simulated time [s].
    Ts : float
        Sample period [s].
    tau : float
        Time constant of the approximate derivative [s]; 0 gives the backward difference.
    period, amplitude : float
        Square-wave command r (Sec. 5.4).
    """
    N = _check_sim(t_end, Ts, tau)
    A, B, C, _ = plant.ss_open()
    Ad, Bd = _zoh(A, B[:, 0], Ts)
    c1 = C[0]
    alpha = 2.0 * tau / Ts                                 # Tustin of s/(tau s + 1)
    g0 = (2.0 / Ts) / (1.0 + alpha)
    g1 = (1.0 - alpha) / (1.0 + alpha)
    loop = SACLoop(params, Ts)
    t = np.arange(N) * Ts
    r = square_wave(t, period, amplitude)
    out = np.zeros((N, 6))
    ks = np.zeros((N, params.n_z))
    x = np.zeros(4)
    th_prev = 0.0
    v = 0.0
    kp, kd = plant.kp, plant.kd
    for i in range(N):
        th = float(c1 @ x)
        u_p = loop.step(th, r[i])
        v = g0 * (th - th_prev) - g1 * v
        th_prev = th
        u = kp * (u_p - th) - kd * v                       # Fig. 8: P on error, D on output
        x = Ad @ x + Bd * u
        out[i] = (u_p, u, th, loop.y_m, loop.y_f, loop.e_a)
        ks[i] = loop.k
    return SACTrace(t, out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4], out[:, 5], ks)


def simulate_sac_continuous(params: SACParams, plant: PaddleParams, t_end: float,
                            Ts: float = 2e-3, tau: float = 1e-3, period: float = 50.0,
                            amplitude: float = 1.0, rtol: float = 1e-7,
                            atol: float = 1e-9) -> SACTrace:
    """Continuous-time SAC (Eqs. 2-9) on the paddle with the PD loop
    ``u = kp (u_p - theta_1) - kd s/(tau s + 1) theta_1`` (``tau = 0``: ideal
    derivative), integrated by ``solve_ivp`` (RK45) piecewise between the square-wave
    edges; signals returned on the grid ``k Ts``.
    """
    from scipy.integrate import solve_ivp

    N = _check_sim(t_end, Ts, tau)
    A, B, C, _ = plant.ss_open()
    b = B[:, 0]
    A_m, b_m, c_m = params.gm_ss()
    A_f, b_f, c_f = params.gf_ss()
    nm, nf, nz = A_m.shape[0], A_f.shape[0], params.n_z
    i_d = 4
    i_m = 5
    i_f = i_m + nm
    i_k = i_f + nf
    n_x = i_k + nz
    p = params
    kp, kd = plant.kp, plant.kd

    def signals(x: np.ndarray, u_m: float):
        th = x[0]
        y_m = c_m @ x[i_m:i_f]
        y_f = c_f @ x[i_f:i_k]
        e_a = th + y_f - y_m
        z = np.concatenate([[e_a], x[i_m:i_f], [u_m]])
        k = -p.gamma_p * z * e_a + x[i_k:]
        u_p = k @ z
        dth = (th - x[i_d]) / tau if tau > 0 else x[1]
        u = kp * (u_p - th) - kd * dth
        return th, y_m, y_f, e_a, z, k, u_p, dth, u

    def rhs(_t: float, x: np.ndarray, u_m: float) -> np.ndarray:
        th, y_m, y_f, e_a, z, k, u_p, dth, u = signals(x, u_m)
        dx = np.empty(n_x)
        dx[:4] = A @ x[:4] + b * u
        dx[i_d] = dth if tau > 0 else 0.0
        dx[i_m:i_f] = A_m @ x[i_m:i_f] + b_m * u_m
        dx[i_f:i_k] = A_f @ x[i_f:i_k] + b_f * u_p
        dx[i_k:] = -p.gamma_i * z * e_a - _sigma(e_a, p.sigma_1, p.sigma_2) * x[i_k:]
        return dx

    t_grid = np.arange(N) * Ts
    x0 = np.zeros(n_x)
    x0[i_k:] = p.k_i0
    X = np.zeros((N, n_x))
    half = period / 2.0
    t_stop = N * Ts
    t0 = 0.0
    while t0 < t_stop - 0.5 * Ts:
        t1 = min((math.floor(t0 / half + 1e-9) + 1) * half, t_stop)   # next square-wave edge
        mask = (t_grid >= t0 - 1e-12) & (t_grid < t1 - 1e-12)
        u_m = p.ref_scale * float(square_wave(t0 + 1e-9, period, amplitude))
        t_eval = np.concatenate([t_grid[mask], [t1]])
        sol = solve_ivp(rhs, (t0, t1), x0, t_eval=t_eval, args=(u_m,), rtol=rtol,
                        atol=atol, method="RK45")
        if not sol.success:
            raise ConfigError(f"continuous SAC simulation failed: {sol.message}")
        X[mask] = sol.y[:, :-1].T
        x0 = sol.y[:, -1]
        t0 = t1
    r = square_wave(t_grid, period, amplitude) * p.ref_scale
    sig = [signals(X[i], r[i]) for i in range(N)]
    th = np.array([s[0] for s in sig])
    return SACTrace(t_grid, np.array([s[6] for s in sig]), np.array([s[8] for s in sig]), th,
                    np.array([s[1] for s in sig]), np.array([s[2] for s in sig]),
                    np.array([s[3] for s in sig]), np.array([s[5] for s in sig]))
