"""PNG plots of a PFC design: Bode of Gp, Gr, Ga (Tanemura-Chida Figs. 10/12) and the
trajectory of J over the iterations (Figs. 11/13). File output only; no design math."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tuner.design.pfc import PFCResult  # noqa: E402
from tuner.design.poly import Coeffs  # noqa: E402
from tuner.report.figures import note  # noqa: E402

__all__ = ["plot_pfc"]


def _freq_resp(num: Coeffs, den: Coeffs, w: np.ndarray) -> np.ndarray:
    s = 1j * w
    return np.polyval(num, s) / np.polyval(den, s)


def plot_pfc(path: str | Path, gp: tuple[Coeffs, Coeffs],
             gr: tuple[Coeffs, Coeffs], results: Sequence[PFCResult],
             labels: Sequence[str] | None = None, f_lo: float = 0.01,
             f_hi: float = 100.0) -> Path:
    """Write a PNG: gain and phase of Gp, Gr and Ga = Gp + Gf for each result, and J per
    iteration (log scale).

    Parameters
    ----------
    path : str or Path
        Output PNG file.
    gp, gr : (num, den)
        Plant and desired model, descending powers of s.
    results : sequence of PFCResult
        One or more designs (e.g. Case 1 and Case 2 of Eq. 48).
    labels : sequence of str, optional
        Legend entries for the results.
    f_lo, f_hi : float
        Frequency range [Hz].

    Returns
    -------
    Path of the file written.
    """
    labels = list(labels) if labels is not None else [r.method for r in results]
    w = 2 * np.pi * np.logspace(np.log10(f_lo), np.log10(f_hi), 1000)
    f = w / (2 * np.pi)
    fig, (ax_g, ax_p, ax_j) = plt.subplots(3, 1, figsize=(7.5, 9.5))
    Gp = _freq_resp(*gp, w)
    Gr = _freq_resp(*gr, w)
    ax_g.semilogx(f, 20 * np.log10(np.abs(Gp)), "-.", label="Gp")
    ax_g.semilogx(f, 20 * np.log10(np.abs(Gr)), "-", lw=2, label="Gr")
    ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(Gp))), "-.")
    ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(Gr))), "-", lw=2)
    for r, lab in zip(results, labels):
        Ga = Gp + _freq_resp(r.num, r.den, w)
        ax_g.semilogx(f, 20 * np.log10(np.abs(Ga)), "--",
                      label=f"Ga {lab} (fit {r.fit_percent:.2f} %)")
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(Ga))), "--")
        ax_j.semilogy(np.arange(len(r.J_history)), r.J_history, "o-", ms=3,
                      label=f"{lab}: J = {r.J:.4g} ({r.status})")
    ax_g.set_ylabel("gain [dB]")
    ax_g.legend(fontsize=8)
    ax_g.grid(True, which="both", alpha=0.3)
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_p.grid(True, which="both", alpha=0.3)
    ax_j.set_xlabel("iteration (0 = initial PFC)")
    ax_j.set_ylabel("J (Eq. 33)")
    ax_j.legend(fontsize=8)
    ax_j.grid(True, which="both", alpha=0.3)
    fig.suptitle("PFC design: Bode of Gp, Gr, Ga and J trajectory")
    fig.tight_layout()
    out = Path(path)
    note(fig, out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
