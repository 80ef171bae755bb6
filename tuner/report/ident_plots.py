"""Bode plot of a measured FRF with its coherence and the fitted model (PNG).

``plot_ident(frf, fit, path)`` draws three panels sharing a log frequency axis:
magnitude [dB], phase [deg] and coherence; the measurement as dots (shaded by
coherence), the fitted model's sampled (exact ZOH) response as a line, its continuous
response dashed, and the identified resonances / anti-resonances as vertical markers.
"""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tuner.design.ident import FrfEstimate, ModelFit, model_frf  # noqa: E402
from tuner.report.figures import note  # noqa: E402


def plot_ident(frf: FrfEstimate, fit: ModelFit | None, path: str | os.PathLike[str], *,
               title: str = "", true_model=None, dpi: int = 110) -> Path:
    """Write the Bode / coherence figure of an identification to ``path`` (PNG).

    Parameters
    ----------
    frf : FrfEstimate
        Measured response.
    fit : ModelFit or None
        Fitted model (omitted when None).
    path : path-like
        Output PNG file; parent directories are created.
    title : str
        Figure title.
    true_model : PlantModel, optional
        A reference model drawn for comparison (e.g. the declared model).
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The written file.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    f = frf.f
    fd = np.geomspace(f[0], f[-1], 600)
    fig, (ax_m, ax_p, ax_c) = plt.subplots(3, 1, sharex=True, figsize=(8, 8),
                                           gridspec_kw={"height_ratios": [3, 2, 1]})
    g = frf.coherence
    ax_m.scatter(f, 20 * np.log10(np.abs(frf.H)), s=6, c=g, cmap="viridis_r", vmin=0,
                 vmax=1, label=f"measured ({frf.method}, {frf.n_averages} avg; dark = "
                                f"high coherence)")
    phase_meas = np.unwrap(np.angle(frf.H))
    curves = []
    if fit is not None:
        d = fit.io_delay_samples
        curves.append((model_frf(fit.model, fd, io_delay_samples=d), "C1", "-",
                       f"fit, sampled (error {fit.fit_error:.3g})"))
        curves.append((model_frf(fit.model, fd, sampled=False), "C1", "--",
                       "fit, continuous"))
    if true_model is not None:
        curves.append((model_frf(true_model, fd), "C3", ":", f"{true_model.name}, sampled"))
    for i, (H, color, ls, label) in enumerate(curves):
        ph = np.unwrap(np.angle(H))
        if i == 0:                      # measured phase on the branch of the first curve
            phase_meas -= 2 * np.pi * np.round((phase_meas[0] - ph[0]) / (2 * np.pi))
        ax_m.semilogx(fd, 20 * np.log10(np.abs(H)), color=color, ls=ls, label=label)
        ax_p.semilogx(fd, np.degrees(ph), color=color, ls=ls)
    ax_p.scatter(f, np.degrees(phase_meas), s=6, c=g, cmap="viridis_r", vmin=0, vmax=1)
    if fit is not None:
        for m in fit.resonances:
            for ax in (ax_m, ax_p):
                ax.axvline(m.f_hz, color="C2", lw=0.8)
            ax_m.annotate(f"{m.f_hz:.2f} Hz\nzeta {m.zeta:.3f}", (m.f_hz, 1.0),
                          xycoords=("data", "axes fraction"), va="top", fontsize=8)
        for m in fit.antiresonances:
            for ax in (ax_m, ax_p):
                ax.axvline(m.f_hz, color="C4", lw=0.8, ls="--")
            ax_m.annotate(f"{m.f_hz:.2f} Hz (anti)", (m.f_hz, 0.0),
                          xycoords=("data", "axes fraction"), va="bottom", fontsize=8)
    ax_c.semilogx(f, g, ".", ms=3, color="C0")
    ax_c.set_ylim(0, 1.05)
    ax_m.set_ylabel("magnitude [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_c.set_ylabel("coherence")
    ax_c.set_xlabel("frequency [Hz]")
    ax_m.set_xscale("log")
    for ax in (ax_m, ax_p, ax_c):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8, loc="lower left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    note(fig, out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
