"""The servo sample, two exact ways: a per-sample kernel and a block-wise LTI fast path.

One servo sample k (the order every path implements)::

    up   = command[k - n]                      delay line (n = delay_samples; n = 0: up = cmd)
    y    = Cd xp + Dd (up + d)                 plant outputs (d: load disturbance at the input)
    ym   = Q(y_fb + noise[k])                  measured position (Q: encoder quantisation)
    uc   = Cc xc + Dc [r, ym, v]               controller (v: output of a per-sample law)
    u    = uc + exc[k]                         torque-point excitation
    cmd  = clip(u, -limit, limit)              torque saturation
    xc'  = Ac xc + Bc [r, ym, v]   (integrator states held when cmd != u: anti-windup)
    xp'  = Ad xp + Bd (up + d)
    delay line shifts in cmd

State vector ``x = [xp, delay line (newest first), xc]``; inputs ``w = [r, exc, noise, d]``;
outputs ``z = [ym, cmd, up, y_0, y_1, ...]``.

* :func:`build_kernel` writes this loop out as straight-line scalar Python for one
  configuration (coefficients as exact float literals, zero terms dropped) and compiles
  it: the exact path, used with quantisation, saturation episodes and per-sample laws.
* :class:`LiftedLoop` is the fast path: without quantisation and while the command stays
  inside the limits, the loop is the LTI system (A, B, C, D) of :func:`closed_loop`.
  Samples are grouped in blocks of m; block-start states follow x_{j+1} = A^m x_j +
  Gamma w_j and the outputs of a whole block are O x_j + T w_j (T block-Toeplitz of the
  Markov parameters), all as matrix products. It agrees with the kernel to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from drive_emulator.control.base import LinearRealization
from drive_emulator.plants.discrete import DiscretePlant
from protocol.errors import ConfigError, DesignError

__all__ = ["closed_loop", "check_stability", "LiftedLoop", "build_kernel", "KernelFlags",
           "zero_realization", "N_INPUTS"]

N_INPUTS = 4  # r, exc, noise, d


def zero_realization() -> LinearRealization:
    """A controller that outputs 0 (the disabled drive)."""
    return LinearRealization(Ac=np.zeros((0, 0)), Bc=np.zeros((0, 3)), Cc=np.zeros(0),
                             Dc=np.zeros(3), hold=np.zeros(0), fb_num=np.zeros(1),
                             fb_den=np.ones(1))


def _check_loop(plant: DiscretePlant, delay: int) -> None:
    if delay == 0 and plant.Dd[0, 0] != 0.0:
        raise ConfigError("a plant with direct feedthrough (D != 0) needs delay_samples >= 1 "
                          "(otherwise the loop is algebraic)")


def closed_loop(plant: DiscretePlant, ctrl: LinearRealization, delay: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The linear closed loop (no saturation, no quantisation) of the module docstring.

    Returns
    -------
    A (N, N), B (N, 4), C (nz, N), D (nz, 4)
        With x = [xp, delay line, xc], w = [r, exc, noise, d], z = [ym, cmd, up, y...].
    """
    _check_loop(plant, delay)
    npl, nc, n = plant.n_states, ctrl.n_states, delay
    N = npl + n + nc
    W = N_INPUTS
    cols = N + W

    def ex(i: int) -> np.ndarray:
        v = np.zeros(cols)
        v[i] = 1.0
        return v

    xp = [ex(i) for i in range(npl)]
    dl = [ex(npl + i) for i in range(n)]
    xc = [ex(npl + n + i) for i in range(nc)]
    r, exc, noise, d = (ex(N + i) for i in range(W))
    Xp = np.array(xp).reshape(npl, cols)
    Xc = np.array(xc).reshape(nc, cols)
    up = dl[n - 1] if n >= 1 else None
    Cd, Dd = plant.Cd, plant.Dd[:, 0]
    y_fb = Cd[0] @ Xp + (Dd[0] * (up + d) if up is not None else Dd[0] * d)
    ym = y_fb + noise
    uc = ctrl.Cc @ Xc + ctrl.Dc[0] * r + ctrl.Dc[1] * ym
    cmd = uc + exc
    if up is None:
        up = cmd
    ys = Cd @ Xp + np.outer(Dd, up + d)
    nxp = plant.Ad @ Xp + np.outer(plant.Bd[:, 0], up + d)
    ndl = [cmd] + dl[:-1] if n >= 1 else []
    nxc = ctrl.Ac @ Xc + np.outer(ctrl.Bc[:, 0], r) + np.outer(ctrl.Bc[:, 1], ym)
    rows_x = np.vstack([nxp] + ([np.array(ndl)] if n else []) + [nxc])
    rows_z = np.vstack([ym, cmd, up, ys])
    return rows_x[:, :N], rows_x[:, N:], rows_z[:, :N], rows_z[:, N:]


def check_stability(real: LinearRealization, plant: DiscretePlant, delay: int,
                    free: int = 0) -> float:
    """Max |eigenvalue| of the loop the drive runs (:func:`closed_loop`) on ``plant``
    (the declared model): every state of the realisation, plant and delay line.

    ``free`` eigenvalues at z = 1 are the loop's own and left out: a velocity loop on an
    integrating plant leaves the position free (shifting the position and every stored
    position by the same amount changes no command), so its loop has exactly one
    eigenvalue at 1 whatever the gains (``docs/velocity-loop.md``).

    Raises
    ------
    DesignError
        ``closed loop unstable on the declared model: max |pole| = ...`` when >= 1 or
        not finite.
    """
    A = closed_loop(plant, real, delay)[0]
    with np.errstate(all="ignore"):
        finite = bool(np.all(np.isfinite(A)))
        eig = np.linalg.eigvals(A) if finite and A.size else np.zeros(0)
    if not finite or not np.all(np.isfinite(eig)):
        raise DesignError("closed loop on the declared model has non-finite poles")
    for _ in range(free):
        if eig.size:
            k = int(np.argmin(np.abs(eig - 1.0)))
            if abs(eig[k] - 1.0) <= 1e-6:
                eig = np.delete(eig, k)
    rmax = float(np.max(np.abs(eig))) if eig.size else 0.0
    if rmax >= 1.0:
        raise DesignError(f"closed loop unstable on the declared model: max |pole| = "
                          f"{rmax:.6g} (must be < 1)")
    return rmax


class LiftedLoop:
    """Block-wise propagation of x' = A x + B w, z = C x + D w (exact, BLAS products).

    Parameters
    ----------
    A, B, C, D : arrays from :func:`closed_loop`
    m : int
        Block length [samples].
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                 m: int = 32) -> None:
        self.A, self.B, self.C, self.D, self.m = A, B, C, D, int(m)
        self.N = A.shape[0]
        self.nz = C.shape[0]
        self._cache: dict[tuple[int, ...], tuple[np.ndarray, ...]] = {}
        # A^i, i = 0..m
        pw = [np.eye(self.N)]
        for _ in range(self.m):
            pw.append(A @ pw[-1])
        self._pow = pw

    def _lifted(self, sel: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        if sel in self._cache:
            return self._cache[sel]
        m, N, nz, k = self.m, self.N, self.nz, len(sel)
        B = self.B[:, sel]
        D = self.D[:, sel]
        AB = [p @ B for p in self._pow[:m]]                       # A^i B
        Gam = np.hstack([AB[m - 1 - j] for j in range(m)]) if k else np.zeros((N, 0))
        O = np.vstack([self.C @ self._pow[i] for i in range(m)])  # (m nz, N)
        T = np.zeros((m * nz, m * k))
        markov = [D] + [self.C @ AB[i] for i in range(m - 1)]     # h_0 = D, h_i = C A^{i-1} B
        for i in range(m):
            for j in range(i + 1):
                T[i * nz:(i + 1) * nz, j * k:(j + 1) * k] = markov[i - j]
        out = (self._pow[m], Gam, O, T)
        self._cache[sel] = out
        return out

    def run(self, x0: np.ndarray, W: np.ndarray, sel: tuple[int, ...]
            ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs (L, nz) for inputs W (L, len(sel)) of the input columns ``sel``, and the
        state after the last sample."""
        Am, Gam, O, T = self._lifted(sel)
        m, nz, k = self.m, self.nz, len(sel)
        L = W.shape[0]
        q, rem = divmod(L, m)
        Z = np.empty((L, nz))
        x = np.array(x0, dtype=float)
        if q:
            Wr = W[:q * m].reshape(q, m * k)
            G = Wr @ Gam.T
            Xs = np.empty((q, self.N))
            dot = np.dot
            for j in range(q):
                Xs[j] = x
                x = dot(Am, x) + G[j]
            Z[:q * m] = (Xs @ O.T + Wr @ T.T).reshape(q * m, nz)
        if rem:
            w = W[q * m:].reshape(rem * k)
            Z[q * m:] = (O[:rem * nz] @ x + T[:rem * nz, :rem * k] @ w).reshape(rem, nz)
            x = self._pow[rem] @ x + Gam[:, (m - rem) * k:] @ w
        return Z, x


def _lin(terms: Sequence[tuple[float, str]]) -> str:
    parts = []
    for c, name in terms:
        c = float(c)
        if c == 0.0:
            continue
        parts.append(name if c == 1.0 else f"-{name}" if c == -1.0 else f"{c!r}*{name}")
    return " + ".join(parts) if parts else "0.0"


@dataclass(frozen=True)
class KernelFlags:
    """What a compiled kernel handles."""

    exc: bool = False
    noise: bool = False
    dist: bool = False
    quant: bool = False
    sat: bool = False
    external: bool = False


def build_kernel(plant: DiscretePlant, ctrl: LinearRealization, delay: int,
                 flags: KernelFlags) -> Callable[..., Any]:
    """Compile the per-sample loop for this configuration.

    The returned ``kernel(x, ref, exc, noise, dist, lo, hi, res, ext)`` takes the state
    (sequence), per-sample inputs as lists (``exc``/``noise`` ignored unless flagged),
    the constant disturbance, limits, encoder resolution and the per-sample law
    ``ext(r, ym) -> v``; it returns ``(state tuple, ym, cmd, up, y_0, y_1, ...)`` lists.
    """
    _check_loop(plant, delay)
    npl, nc, n, no = plant.n_states, ctrl.n_states, delay, len(plant.output_names)
    P = [f"p{i}" for i in range(npl)]
    Dl = [f"d{i}" for i in range(n)]
    Cn = [f"c{i}" for i in range(nc)]
    Ad, Bd, Cd, Dd = plant.Ad, plant.Bd[:, 0], plant.Cd, plant.Dd[:, 0]
    state = P + Dl + Cn
    L: list[str] = []
    a = L.append
    a("def kernel(x, ref, exc, noise, dist, lo, hi, res, ext):")
    if state:
        a(f"    {', '.join(state)}, = x")
    outs = ["ym", "cmd", "up"] + [f"y{i}" for i in range(no)]
    for o in outs:
        a(f"    o_{o} = []; a_{o} = o_{o}.append")
    a("    for k in range(len(ref)):")
    a("        r = ref[k]")
    if n >= 1:
        a(f"        up = {Dl[n - 1]}")
    pin = "(up + dist)" if flags.dist else "up"

    def y_expr(i: int, with_input: bool) -> str:
        t = [(Cd[i, j], P[j]) for j in range(npl)]
        if with_input:
            t.append((Dd[i], pin))
        elif flags.dist:
            t.append((Dd[i], "dist"))
        return _lin(t)

    a(f"        y0 = {y_expr(0, n >= 1)}")
    a("        ym = y0 + noise[k]" if flags.noise else "        ym = y0")
    if flags.quant:
        a("        ym = floor(ym / res + 0.5) * res")
    if flags.external:
        a("        v = ext(r, ym)")
    win = [(ctrl.Dc[0], "r"), (ctrl.Dc[1], "ym")] + ([(ctrl.Dc[2], "v")] if flags.external
                                                     else [])
    a(f"        u = {_lin([(ctrl.Cc[j], Cn[j]) for j in range(nc)] + win)}")
    if flags.exc:
        a("        u = u + exc[k]")
    if flags.sat:
        a("        if u > hi:")
        a("            cmd = hi; sat = True")
        a("        elif u < lo:")
        a("            cmd = lo; sat = True")
        a("        else:")
        a("            cmd = u; sat = False")
    else:
        a("        cmd = u")
    if n == 0:
        a("        up = cmd")
    for i in range(1, no):
        a(f"        y{i} = {y_expr(i, True)}")
    if nc:
        new = []
        for j in range(nc):
            t = [(ctrl.Ac[j, i], Cn[i]) for i in range(nc)]
            t += [(ctrl.Bc[j, 0], "r"), (ctrl.Bc[j, 1], "ym")]
            if flags.external:
                t.append((ctrl.Bc[j, 2], "v"))
            expr = _lin(t)
            if flags.sat and ctrl.hold[j]:
                expr = f"({Cn[j]} if sat else {expr})"
            new.append(expr)
        a(f"        {', '.join(Cn)} = {', '.join(new)}")
    if flags.dist:
        a("        pin = up + dist")
        pin = "pin"
    newp = [_lin([(Ad[i, j], P[j]) for j in range(npl)] + [(Bd[i], pin)])
            for i in range(npl)]
    a(f"        {', '.join(P)} = {', '.join(newp)}")
    if n >= 1:
        a(f"        {', '.join(Dl)} = {', '.join(['cmd'] + Dl[:-1])}")
    for o in outs:
        a(f"        a_{o}({o})")
    ret = "(" + "".join(f"{s}, " for s in state) + ")"
    a(f"    return {ret}, " + ", ".join(f"o_{o}" for o in outs))
    src = "\n".join(L) + "\n"
    ns: dict[str, Any] = {"floor": __import__("math").floor}
    exec(compile(src, "<servo-kernel>", "exec"), ns)  # generated from the matrices above
    fn = ns["kernel"]
    fn.source = src
    return fn
