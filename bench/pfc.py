"""Benchmark: PFC descriptor method (Tanemura-Chida Sec. 4.2) on the paddle P2.

Wall time and iterations to reach (a) the J of the paper's Eq. 46 and (b) within 0.1 %
of the optimum, for

* ``implemented``: :class:`tuner.design.pfc.PFCDesigner` (Step 4' built once with
  cp.Parameter and re-solved; Steps 2'/3 as analytic centres by Newton in numpy);
* ``naive``: the same iteration with every problem rebuilt each iteration from
  constants (Step 4' and the analytic centres of Steps 2'/3 as cvxpy log-det problems);
* ``closed-form``: the least-squares point (``shortcut=True``), for reference.

All measured in this run; compare the ratios (the machine is shared).

    .venv/bin/python bench/pfc.py [--repeat 3]
"""
from __future__ import annotations

import argparse
import time

import cvxpy as cp
import numpy as np

from protocol.catalog import get_model
from tuner.design.pfc import (PAPER_FREQS_HZ, PFCDesigner, _companion, _descriptor_matrices,
                              _x_from_pfc, frequency_data, least_squares_pfc, pfc_cost,
                              paper_desired_model, paper_initial_pfc)

EQ46 = ([6.380, 359.1, 247.1], [1.0, 22.55, 165.9, 770.1])   # the paper's result


def naive_descriptor(gp, gr, gf0, max_iter: int = 60, margin: float = 1e-6):
    """Same steps as PFCDesigner('descriptor'), every cvxpy problem rebuilt."""
    t0 = time.perf_counter()
    des = PFCDesigner("descriptor", margin=margin)
    n = len(gf0[1]) - 1
    x = _x_from_pfc(np.asarray(gf0[0]), np.asarray(gf0[1]), n)
    su = des._setup(gp, gr, np.asarray(gf0[1]), np.asarray(PAPER_FREQS_HZ), n, x)
    J_hist, t_hist = [float(np.sum((su.H @ x + su.g) ** 2))], [time.perf_counter() - t0]
    k = su.m_a + 1
    for _ in range(max_iter):
        # Step 2': analytic centre of {L(P_D, s_D) <= 0, 0 <= P_D <= I}
        E_D, A_D, e = _descriptor_matrices(des._na_scaled(su, x))
        P = cp.Variable((k, k), symmetric=True)
        s = cp.Variable()
        Y = cp.Variable((k, k), symmetric=True)
        M = A_D @ (P @ E_D.T + s * np.outer(e, e))
        cp.Problem(cp.Maximize(cp.log_det(Y) + cp.log_det(P) + cp.log_det(np.eye(k) - P)),
                   [Y == -(M + M.T)]).solve(solver=cp.CLARABEL)
        P_D, s_D = P.value, float(s.value)
        # Step 3: analytic centre of {P_f A_f + A_f' P_f <= 0, 0 <= P_f <= I}
        A_f = _companion(des._df_scaled(su, x))
        Pf = cp.Variable((n, n), symmetric=True)
        Yf = cp.Variable((n, n), symmetric=True)
        cp.Problem(cp.Maximize(cp.log_det(Yf) + cp.log_det(Pf) + cp.log_det(np.eye(n) - Pf)),
                   [Yf == -(Pf @ A_f + A_f.T @ Pf)]).solve(solver=cp.CLARABEL)
        P_f = Pf.value
        # Step 4': rebuilt with the constants P_D, s_D, P_f
        xv = cp.Variable(2 * n)
        t = cp.Variable()
        w = 1.0 / (np.linalg.norm(su.H @ x + su.g) / su.r_scale)
        Dg = np.diag(su.free_scale)
        cons = [cp.SOC(t, w * ((su.H @ Dg / su.r_scale) @ xv + su.g / su.r_scale))]
        xf = Dg @ xv
        pw = su.omega ** np.arange(su.m_a + 1)
        c = (np.diag(pw) @ su.na_lin / su.kappa) @ xf + pw * su.na_0 / su.kappa
        X = P_D @ E_D.T + s_D * np.outer(e, e)
        AD = np.eye(k, k, 1) @ X + np.outer(e, np.ones(1)) @ cp.reshape(c @ X, (1, k), order="C")
        cons.append(-(AD + AD.T) >> margin * np.eye(k))
        lead = su.na_lin[su.m_a] @ xf + su.na_0[su.m_a]
        cons.append(lead / (su.kappa / su.omega ** su.m_a) >= margin)
        cf = cp.multiply(su.omega ** (np.arange(n) - n), xf[:n])
        ef = np.zeros(n)
        ef[-1] = 1.0
        Mf = P_f @ np.eye(n, n, 1) - np.outer(P_f @ ef, np.ones(1)) @ cp.reshape(
            cf, (1, n), order="C")
        cons.append(-(Mf + Mf.T) >> margin * np.eye(n))
        cp.Problem(cp.Minimize(t), cons).solve(solver=cp.CLARABEL)
        x_new = Dg @ xv.value
        J_new = float(np.sum((su.H @ x_new + su.g) ** 2))
        if J_new > J_hist[-1]:
            break
        x = x_new
        J_hist.append(J_new)
        t_hist.append(time.perf_counter() - t0)
        if J_hist[-2] - J_new <= 1e-6 * J_new:
            break
    return J_hist, t_hist


def first_reach(J_hist, t_hist, level):
    for i, (j, t) in enumerate(zip(J_hist, t_hist)):
        if j <= level:
            return i, t
    return None, float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    gp = get_model("paddle", "P2").tf(0)
    gr = paper_desired_model()
    gf0 = paper_initial_pfc(20.0)
    H, g = frequency_data(*gp, *gr, gf0[1], PAPER_FREQS_HZ, 3)
    x = least_squares_pfc(H, g)
    J_opt = float(np.sum((H @ x + g) ** 2))
    J_46 = pfc_cost(*gp, *gr, *EQ46, gf0[1], PAPER_FREQS_HZ)
    print(f"J(Eq. 46) = {J_46:.5g}, J(optimum) = {J_opt:.5g} (ratio {J_46 / J_opt:.1f})")
    rows = {}
    for name in ("implemented", "naive", "closed-form"):
        best = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            if name == "implemented":
                r = PFCDesigner("descriptor").design(*gp, *gr, *gf0)
                Jh, th = list(r.J_history), list(r.t_history)
            elif name == "naive":
                Jh, th = naive_descriptor(gp, gr, gf0)
            else:
                r = PFCDesigner("descriptor", shortcut=True).design(*gp, *gr, *gf0)
                Jh, th = [r.J_history[0], r.J], [0.0, r.seconds]
            total = time.perf_counter() - t0
            ia, ta = first_reach(Jh, th, J_46)
            ib, tb = first_reach(Jh, th, 1.001 * J_opt)
            row = (ia, ta, ib, tb, len(Jh) - 1, total, Jh[-1])
            if best is None or row[5] < best[5]:
                best = row
        rows[name] = best
    print(f"{'variant':<12} {'it(a)':>6} {'t(a) s':>8} {'it(b)':>6} {'t(b) s':>8} "
          f"{'iters':>6} {'total s':>8} {'final J':>11}")
    for name, (ia, ta, ib, tb, it, total, Jf) in rows.items():
        print(f"{name:<12} {str(ia):>6} {ta:8.3f} {str(ib):>6} {tb:8.3f} {it:6d} "
              f"{total:8.3f} {Jf:11.5g}")
    imp, nai = rows["implemented"], rows["naive"]
    print(f"speed-up to the optimum (b), naive / implemented: {nai[3] / imp[3]:.1f}x; "
          f"target: optimum within 1 s -> {'met' if imp[3] < 1.0 else 'NOT met'} "
          f"({imp[3]:.3f} s)")


if __name__ == "__main__":
    main()
