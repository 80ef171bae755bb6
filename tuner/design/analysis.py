"""Analysis of the designed discrete loops: poles, zeros, responses, metrics, margins.

The loop of Fig. 6 / Fig. 20 is simulated *block by block*, sample by sample::

    y[k]   = C x[k]                                (plant output, sampled)
    u_c[k] = controller difference equation in r[k..], y[k..], u_c[k-1..]
    u_p[k] = u_c[k - delay]                        (delay line)
    x[k+1] = Ad x[k] + Bd (u_p[k] + d[k])          (exact ZOH plant)

A combined closed-loop transfer function of degree 7+ with all poles near z = 1 loses
most of its digits in the coefficients; the blocks above keep each piece well
conditioned. Closed-loop poles come from the eigenvalues of the same block structure
written as one state matrix (:func:`loop_matrix`), not from polynomial roots.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from protocol.errors import ConfigError, DesignError
from protocol.plant import PlantModel
from tuner.design.cdm import least_damped_pair, sort_poles
from tuner.design.discrete import DiscretePlant, zoh


# ----------------------------------------------------------------------------- controller
@dataclass(frozen=True)
class DiscreteController:
    """u(z) = (num_r(z) r(z) - num_y(z) y(z)) / den(z), descending powers of z.

    ``den`` is monic of degree m; ``num_r``, ``num_y`` have degree <= m (causal).
    """

    num_r: np.ndarray
    num_y: np.ndarray
    den: np.ndarray

    def __post_init__(self) -> None:
        den = np.trim_zeros(np.asarray(self.den, dtype=float), "f")
        if den.size == 0 or not np.all(np.isfinite(den)):
            raise ConfigError(f"controller den (={self.den!r}) must be finite, non-zero")
        m = den.size - 1
        out = {}
        for name in ("num_r", "num_y"):
            v = np.trim_zeros(np.asarray(getattr(self, name), dtype=float), "f")
            if not np.all(np.isfinite(v)):
                raise ConfigError(f"controller {name} (={v!r}) must be finite")
            if v.size - 1 > m:
                raise ConfigError(f"controller {name} has degree {v.size - 1} > {m} (den): "
                                  "not causal")
            out[name] = np.concatenate((np.zeros(m + 1 - v.size), v)) / den[0]
        object.__setattr__(self, "den", den / den[0])
        object.__setattr__(self, "num_r", out["num_r"])
        object.__setattr__(self, "num_y", out["num_y"])

    @property
    def order(self) -> int:
        return self.den.size - 1


def lens_controller(Kpz: float, az: float, bz: float, cz: float, dz: float = 0.0,
                    ez: float = 0.0) -> DiscreteController:
    """Fig. 6: Kpz (z^2+bz z+cz)/((z-1)(z+az)) on the error, Kpz (dz z+ez)/(z+az)
    subtracted on the reference (normalised dz, ez of Eqs. 16/17)."""
    ny = Kpz * np.array([1.0, bz, cz])
    nr = ny - Kpz * np.array([dz, ez - dz, -ez])          # (dz z + ez)(z - 1)
    return DiscreteController(num_r=nr, num_y=ny, den=np.polymul([1.0, -1.0], [1.0, az]))


def pid_controller(Kp: float, Ki: float, Kd: float, alpha: float, beta: float, Ts: float
                   ) -> DiscreteController:
    """Sec. 4.2 digital 2DOF PID over the common denominator z (z - 1):
    u = Kp [Ki T (z+1)/(2(z-1)) (r-y) + ((1-alpha) r - y) + Kd (z-1)/(T z) ((1-beta) r - y)].
    """
    c = Ki * Ts * Ts
    g = Kp / (2.0 * Ts)

    def num(a: float, b: float) -> np.ndarray:
        A, B = 2.0 * Ts * (1.0 - a), 2.0 * Kd * (1.0 - b)
        return g * np.array([c + A + B, c - A - 2.0 * B, B])

    return DiscreteController(num_r=num(alpha, beta), num_y=num(0.0, 0.0),
                              den=np.array([1.0, -1.0, 0.0]))


# ----------------------------------------------------------------------------- poles
def _observer_form(ctrl: DiscreteController) -> tuple[np.ndarray, ...]:
    """(Ac, Bc[:, r|y], Cc, Dc[r|y]) of the controller, observable canonical form."""
    m = ctrl.order
    d = ctrl.den
    nr, ny = ctrl.num_r, -ctrl.num_y
    Ac = np.zeros((m, m))
    if m:
        Ac[:, 0] = -d[1:]
        Ac[np.arange(m - 1), np.arange(1, m)] = 1.0
    Bc = np.column_stack((nr[1:] - nr[0] * d[1:], ny[1:] - ny[0] * d[1:])) if m \
        else np.zeros((0, 2))
    Cc = np.zeros((1, m))
    if m:
        Cc[0, 0] = 1.0
    return Ac, Bc, Cc, np.array([nr[0], ny[0]])


@dataclass(frozen=True)
class LoopSystem:
    """The sampled loop of the module docstring as one discrete state space.

    x[k+1] = A x[k] + B w[k],  z[k] = C x[k] + D w[k]  with the state
    [plant x, delay line (newest first), controller], the inputs w = [r, n, d]
    (reference, feedback noise added to the measured y, load disturbance at the plant
    input) and the outputs z = [plant outputs..., u_c] (u_c: controller output, before
    the delay line).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    n_outputs: int

    @property
    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)


def loop_system(plant: DiscretePlant, ctrl: DiscreteController) -> LoopSystem:
    """The closed loop of plant + delay line + controller, block by block (see
    :class:`LoopSystem`)."""
    Ad, Bd, C = plant.Ad, plant.Bd, plant.C
    n, nd = Ad.shape[0], plant.delay
    Ac, Bc, Cc, Dc = _observer_form(ctrl)
    m = Ac.shape[0]
    N = n + nd + m
    p = C.shape[0]
    c1 = C[:1]
    ix, ic = slice(0, n), slice(n + nd, N)
    # controller output u_c = Cc xc + Dc_r r + Dc_y (c1 x + noise)
    Ux = np.zeros((1, N))
    Ux[0, ix] = Dc[1] * c1[0]
    Ux[0, ic] = Cc[0]
    Uw = np.array([[Dc[0], Dc[1], 0.0]])
    A = np.zeros((N, N))
    B = np.zeros((N, 3))
    A[ix, ix] = Ad
    B[ix, 2] = Bd[:, 0]                                  # load disturbance
    if nd:
        A[ix, n + nd - 1] = Bd[:, 0]                     # u_p = oldest in the line
        A[n] = Ux[0]                                     # newest <- u_c
        B[n] = Uw[0]
        for i in range(1, nd):
            A[n + i, n + i - 1] = 1.0
    else:
        A += np.outer(np.r_[Bd[:, 0], np.zeros(m)], Ux[0])
        B[ix] += np.outer(Bd[:, 0], Uw[0])
    A[ic, ix] += np.outer(Bc[:, 1], c1[0])
    A[ic, ic] += Ac
    B[ic, 0] += Bc[:, 0]
    B[ic, 1] += Bc[:, 1]
    Cz = np.zeros((p + 1, N))
    Cz[:p, ix] = C
    Cz[p] = Ux[0]
    Dz = np.zeros((p + 1, 3))
    Dz[p] = Uw[0]
    return LoopSystem(A=A, B=B, C=Cz, D=Dz, n_outputs=p)


def loop_matrix(plant: DiscretePlant, ctrl: DiscreteController
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop state matrix of plant + delay line + controller.

    Returns ``(A_cl, B_r, C_y)``: state [x, delay line (newest first), controller],
    reference input, plant outputs (the reference column and output rows of
    :func:`loop_system`).
    """
    ls = loop_system(plant, ctrl)
    return ls.A, ls.B[:, :1], ls.C[:ls.n_outputs]


def closed_loop_poles(plant: DiscretePlant, ctrl: DiscreteController) -> np.ndarray:
    """Poles of the discrete loop (eigenvalues of :func:`loop_matrix`), sorted.

    Controller states that the loop structure cannot excite (none for the paper's
    loops) would appear too; delay states show as poles at z = 0 when the plant or
    controller introduces no dynamics there.
    """
    A, _, _ = loop_matrix(plant, ctrl)
    return sort_poles(np.linalg.eigvals(A))


def lens_loop_poles(plant: DiscretePlant, Kpz: float, az: float, bz: float, cz: float
                    ) -> np.ndarray:
    """Closed-loop poles of the Fig. 6 loop (feedforward does not move them)."""
    return closed_loop_poles(plant, lens_controller(Kpz, az, bz, cz))


def reference_zeros(plant: DiscretePlant, ctrl: DiscreteController) -> np.ndarray:
    """Zeros of the reference transfer function: roots of num_r(z) and of the plant."""
    zs = [np.roots(np.trim_zeros(ctrl.num_r, "f"))] if np.count_nonzero(ctrl.num_r) > 1 \
        else []
    if plant.num.size > 1:
        zs.append(np.roots(plant.num))
    return sort_poles(np.concatenate(zs)) if zs else np.zeros(0, dtype=complex)


# ----------------------------------------------------------------------------- simulation
@dataclass(frozen=True)
class LoopResponse:
    """Sampled response of a discrete loop.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times [s].
    r : numpy.ndarray
        Reference.
    u : numpy.ndarray
        Controller output u_c (before the delay line).
    y : numpy.ndarray
        Plant outputs, shape (n_outputs, N); ``y[0]`` is the feedback.
    """

    t: np.ndarray
    r: np.ndarray
    u: np.ndarray
    y: np.ndarray


def simulate_loop(plant: DiscretePlant, ctrl: DiscreteController, r: np.ndarray,
                  d: np.ndarray | None = None, x0: np.ndarray | None = None
                  ) -> LoopResponse:
    """Block-by-block simulation of the sampled loop (see the module docstring).

    Parameters
    ----------
    plant : DiscretePlant
        ZOH plant with its delay (:func:`tuner.design.discrete.zoh`).
    ctrl : DiscreteController
        Controller difference equation.
    r : numpy.ndarray
        Reference, one value per sample.
    d : numpy.ndarray, optional
        Load disturbance added at the plant input, per sample.
    x0 : numpy.ndarray, optional
        Initial plant state (default 0).
    """
    r = np.asarray(r, dtype=float).ravel()
    N = r.size
    if N == 0 or not np.all(np.isfinite(r)):
        raise ConfigError("reference must be a non-empty array of finite samples")
    dist = np.zeros(N) if d is None else np.asarray(d, dtype=float).ravel()
    if dist.size != N:
        raise ConfigError(f"disturbance length {dist.size} != reference length {N}")
    Ad, Bd, C = plant.Ad, plant.Bd[:, 0], plant.C
    x = np.zeros(Ad.shape[0]) if x0 is None else np.asarray(x0, dtype=float).copy()
    m = ctrl.order
    a = ctrl.den[1:].tolist()
    br, by = ctrl.num_r.tolist(), ctrl.num_y.tolist()
    r_hist = deque([0.0] * (m + 1), maxlen=m + 1)       # r[k], r[k-1], ...
    y_hist = deque([0.0] * (m + 1), maxlen=m + 1)
    u_hist = deque([0.0] * max(m, 1), maxlen=max(m, 1))  # u[k-1], u[k-2], ...
    line = deque([0.0] * plant.delay)                    # delay line, oldest left
    y_out = np.empty((C.shape[0], N))
    u_out = np.empty(N)
    for k in range(N):
        yk = C @ x
        y_out[:, k] = yk
        r_hist.appendleft(float(r[k]))
        y_hist.appendleft(float(yk[0]))
        uk = 0.0
        for i in range(m + 1):
            uk += br[i] * r_hist[i] - by[i] * y_hist[i]
        for i in range(m):
            uk -= a[i] * u_hist[i]
        if m:
            u_hist.appendleft(uk)
        u_out[k] = uk
        if plant.delay:
            line.append(uk)
            up = line.popleft()
        else:
            up = uk
        x = Ad @ x + Bd * (up + dist[k])
    return LoopResponse(t=np.arange(N) * plant.Ts, r=r, u=u_out, y=y_out)


def step_reference(n: int, amplitude: float = 1.0, start: int = 0) -> np.ndarray:
    """A step of ``amplitude`` at sample ``start``, ``n`` samples long."""
    if n <= 0:
        raise ConfigError(f"n (={n}) must be > 0 samples")
    r = np.zeros(n)
    r[start:] = amplitude
    return r


def trapezoid(distance: float, v_max: float, a_max: float, Ts: float,
              t_end: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Trapezoidal-velocity move sampled at Ts: (position, velocity) arrays.

    A triangle when v_max cannot be reached. ``t_end`` (default 1.5 x the move time)
    sets the record length; the position holds ``distance`` after the move.

    Raises
    ------
    ConfigError
        v_max or a_max not finite and > 0, distance not finite.
    """
    for name, v in (("v_max", v_max), ("a_max", a_max), ("Ts", Ts)):
        if not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{name} (={v!r}) must be finite and > 0")
    if not math.isfinite(distance):
        raise ConfigError(f"distance (={distance!r}) must be finite")
    L = abs(distance)
    sgn = 1.0 if distance >= 0 else -1.0
    ta = v_max / a_max
    if a_max * ta * ta >= L:                       # triangle
        ta = math.sqrt(L / a_max)
        vp, tc = a_max * ta, 0.0
    else:
        vp, tc = v_max, (L - a_max * ta * ta) / v_max
    T = 2 * ta + tc
    t_end = 1.5 * T if t_end is None else t_end
    t = np.arange(int(round(t_end / Ts)) + 1) * Ts
    pos = np.where(t < ta, 0.5 * a_max * t * t,
                   np.where(t < ta + tc, 0.5 * a_max * ta * ta + vp * (t - ta),
                            L - 0.5 * a_max * np.clip(T - t, 0.0, None) ** 2))
    vel = np.where(t < ta, a_max * t, np.where(t < ta + tc, vp,
                                               a_max * np.clip(T - t, 0.0, None)))
    return sgn * pos, sgn * vel


# ----------------------------------------------------------------------------- metrics
@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures.

    Attributes
    ----------
    overshoot_pct : float
        (peak - target) / |target - y0| x 100, >= 0 [%].
    settling_time : float
        Time after which |y - target| stays within 2 % of the step [s] (nan if never).
    rise_time : float
        10 % to 90 % rise time, linearly interpolated [s] (nan if not reached).
    peak : float
        Largest excursion in the step direction.
    peak_time : float
        When the peak occurs [s].
    target : float
        Final value used [-].
    """

    overshoot_pct: float
    settling_time: float
    rise_time: float
    peak: float
    peak_time: float
    target: float


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    idx = np.nonzero(y >= level)[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    return float(t[i - 1] + (level - y0) / (y1 - y0) * (t[i] - t[i - 1]))


def step_metrics(t: np.ndarray, y: np.ndarray, target: float | None = None,
                 band: float = 0.02) -> StepMetrics:
    """Overshoot, settling time (``band``, default 2 %), 10-90 % rise time of a step.

    Parameters
    ----------
    t, y : numpy.ndarray
        Times [s] and response; the step is taken from y[0] to ``target``.
    target : float, optional
        Final value (default y[-1]).
    """
    t = np.asarray(t, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if t.size != y.size or t.size < 2:
        raise ConfigError(f"t and y must have the same length >= 2 (got {t.size}, {y.size})")
    yf = float(y[-1]) if target is None else float(target)
    y0 = float(y[0])
    step = yf - y0
    if step == 0.0:
        raise ConfigError("the response has no step (final value equals the start)")
    yn = (y - y0) / step                                 # normalised 0 -> 1
    ip = int(np.argmax(yn))
    os = max(0.0, float(yn[ip] - 1.0) * 100.0)
    outside = np.nonzero(np.abs(yn - 1.0) > band)[0]
    if outside.size == 0:
        ts = float(t[0])
    elif outside[-1] == yn.size - 1:
        ts = math.nan
    else:
        ts = float(t[outside[-1] + 1] - t[0])
    tr = _crossing(t, yn, 0.9) - _crossing(t, yn, 0.1)
    return StepMetrics(overshoot_pct=os, settling_time=ts, rise_time=tr,
                       peak=float(y[ip]), peak_time=float(t[ip] - t[0]), target=yf)


@dataclass(frozen=True)
class Margins:
    """Stability margins of the open loop L = C_y(z) P(z) z^-delay.

    Attributes
    ----------
    gain_margin_db : float
        Smallest gain margin over the phase crossovers [dB] (inf if none).
    phase_margin_deg : float
        Smallest phase margin over the gain crossovers [deg] (inf if none).
    phase_crossover_hz, gain_crossover_hz : float
        Where they occur [Hz] (nan if none).
    """

    gain_margin_db: float
    phase_margin_deg: float
    phase_crossover_hz: float
    gain_crossover_hz: float


def open_loop_response(plant: DiscretePlant, ctrl: DiscreteController, f: np.ndarray
                       ) -> np.ndarray:
    """L(e^{j 2 pi f T}) = C_y(z) P(z) z^-delay evaluated block by block (no combined
    polynomial; :func:`tuner.design.robustness.open_loop_frequency_response`)."""
    from tuner.design.robustness import open_loop_frequency_response

    return open_loop_frequency_response(plant, ctrl, f)


def margins(plant: DiscretePlant, ctrl: DiscreteController, n_grid: int | None = None
            ) -> Margins:
    """Gain and phase margins (the two classical figures of
    :func:`tuner.design.robustness.loop_robustness`, which has them all).

    With several crossovers, the margin closest to zero (most critical) is reported.
    """
    from tuner.design.robustness import N_GRID, loop_robustness

    r = loop_robustness(plant, ctrl, n_grid or N_GRID)
    return Margins(gain_margin_db=r.gain_margin_db, phase_margin_deg=r.phase_margin_deg,
                   phase_crossover_hz=r.phase_crossover_hz,
                   gain_crossover_hz=r.gain_crossover_hz)


# ----------------------------------------------------------------------------- lens / arm
def simulate_lens_loop(model: PlantModel, Kpz: float, az: float, bz: float, cz: float,
                       dz: float = 0.0, ez: float = 0.0, r: np.ndarray | None = None,
                       duration: float = 0.05) -> LoopResponse:
    """Unit step (or ``r``) response of the Fig. 6 loop on ``model`` (ZOH, its delay).

    ``dz``, ``ez`` are the normalised feedforward coefficients (0: no feedforward).
    """
    plant = zoh(model)
    if r is None:
        r = step_reference(int(round(duration / plant.Ts)) + 1)
    return simulate_loop(plant, lens_controller(Kpz, az, bz, cz, dz, ez), r)


def simulate_pid_loop(model: PlantModel, Kp: float, Ki: float, Kd: float, alpha: float,
                      beta: float, r: np.ndarray, Ts: float | None = None,
                      delay: int | None = None) -> LoopResponse:
    """Response of the sec. 4.2 digital 2DOF PID loop on ``model`` to the reference ``r``."""
    plant = zoh(model, Ts, delay)
    return simulate_loop(plant, pid_controller(Kp, Ki, Kd, alpha, beta, plant.Ts), r)


@dataclass(frozen=True)
class ContinuousResponse:
    """Response of a continuous loop: times [s], reference, command, outputs (n_out x N)."""

    t: np.ndarray
    r: np.ndarray
    u: np.ndarray
    y: np.ndarray


def continuous_pid_loop(model: PlantModel, Kp: float, Ki: float, Kd: float, alpha: float,
                        beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State space (A, B, C, D) of the continuous 2DOF PID loop of Fig. 2 / Fig. 14.

    Inputs [r, dr/dt], outputs [plant outputs..., u]; state [x, integral of (r - y)].
    u = Kp [Ki xi + (1-alpha) r - y + Kd ((1-beta) dr/dt - dy/dt)], dy/dt = C A x
    (requires C B = 0: no derivative kick from u itself).
    """
    A, B, C, _ = (np.asarray(m, dtype=float) for m in model.ss())
    c1 = C[:1]
    if abs(float((c1 @ B)[0, 0])) > 1e-12 * max(1.0, float(np.abs(c1).sum() * np.abs(B).sum())):
        raise DesignError(f"plant {model.name!r}: C B != 0, the derivative of y depends on "
                          "u; the continuous PID loop is not proper")
    n = A.shape[0]
    # u = Kx x + Kxi xi + Kr r + Krd rd
    Kx = -Kp * (c1 + Kd * (c1 @ A))
    Kxi = Kp * Ki
    Kr = Kp * (1.0 - alpha)
    Krd = Kp * Kd * (1.0 - beta)
    Acl = np.zeros((n + 1, n + 1))
    Acl[:n, :n] = A + B @ Kx
    Acl[:n, n:] = B * Kxi
    Acl[n, :n] = -c1
    Bcl = np.zeros((n + 1, 2))
    Bcl[:n, 0] = B[:, 0] * Kr
    Bcl[:n, 1] = B[:, 0] * Krd
    Bcl[n, 0] = 1.0
    Ccl = np.zeros((C.shape[0] + 1, n + 1))
    Ccl[:-1, :n] = C
    Ccl[-1, :n] = Kx[0]
    Ccl[-1, n] = Kxi
    Dcl = np.zeros((C.shape[0] + 1, 2))
    Dcl[-1] = [Kr, Krd]
    return Acl, Bcl, Ccl, Dcl


def simulate_continuous_pid(model: PlantModel, Kp: float, Ki: float, Kd: float,
                            alpha: float, beta: float, r: np.ndarray, r_dot: np.ndarray,
                            dt: float) -> ContinuousResponse:
    """Continuous 2DOF PID loop response to (r, dr/dt) sampled every ``dt`` [s].

    Exact for inputs that are piecewise linear between samples (first-order hold via
    :func:`scipy.signal.lsim`).
    """
    from scipy import signal

    Acl, Bcl, Ccl, Dcl = continuous_pid_loop(model, Kp, Ki, Kd, alpha, beta)
    t = np.arange(np.asarray(r).size) * dt
    U = np.column_stack((r, r_dot))
    _, yout, _ = signal.lsim((Acl, Bcl, Ccl, Dcl), U, t)
    yout = np.atleast_2d(yout.T) if yout.ndim > 1 else yout[None, :]
    return ContinuousResponse(t=t, r=np.asarray(r, dtype=float), u=yout[-1], y=yout[:-1])


def continuous_pid_poles(model: PlantModel, Kp: float, Ki: float, Kd: float) -> np.ndarray:
    """Closed-loop poles of the continuous PID loop on ``model`` [rad/s]."""
    Acl, _, _, _ = continuous_pid_loop(model, Kp, Ki, Kd, 0.0, 0.0)
    return sort_poles(np.linalg.eigvals(Acl))


def oscillating_pair(poles: np.ndarray, Ts: float | None = None) -> complex:
    """The least damped closed-loop pole (+imag member) as a continuous pole [rad/s];
    z-plane poles (``Ts`` given) are mapped by s = ln(z)/Ts."""
    p = least_damped_pair(poles, Ts)
    return complex(np.log(p)) / Ts if Ts is not None else p


def residual_vibration(t: np.ndarray, y: np.ndarray, target: float, t_after: float
                       ) -> float:
    """Peak-to-peak of y - target for t >= t_after (residual vibration after a move)."""
    sel = np.asarray(t) >= t_after
    if not np.any(sel):
        raise ConfigError(f"t_after (={t_after!r}) is past the end of the record")
    e = np.asarray(y)[sel] - target
    return float(np.max(e) - np.min(e))
