"""PNG plots of the LPP / PZC designs (matplotlib, Agg backend, files only).

Each function takes plain arrays (computed by :mod:`tuner.design`) and a path, draws one
figure and writes it; nothing here computes a design.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tuner.report.figures import note  # noqa: E402


def _save(fig: "plt.Figure", path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    note(fig, p)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plot_pole_locus(path: str | Path, taus: np.ndarray, determined: np.ndarray,
                    marked_taus: Sequence[float] = (), marked: np.ndarray | None = None,
                    tau_bound: float | None = None, radius: float = 1.0,
                    title: str = "Determined poles over tau (Fig. 7)") -> Path:
    """Determined-pole locus in the z-plane with the unit circle (Fig. 7).

    Parameters
    ----------
    taus : numpy.ndarray
        Swept tau values [s], shape (N,).
    determined : numpy.ndarray
        Determined poles, shape (N, n_q), complex.
    marked_taus, marked : optional
        Taus to annotate and their poles, shape (M, n_q).
    tau_bound : float, optional
        The stability bound [s], for the legend.
    """
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), "k-", lw=0.8, label="unit circle")
    if radius < 1.0:
        ax.plot(radius * np.cos(th), radius * np.sin(th), "k:", lw=0.8,
                label=f"radius {radius:g}")
    sc = None
    for j in range(determined.shape[1]):
        sc = ax.scatter(determined[:, j].real, determined[:, j].imag, c=taus * 1e3, s=6,
                        cmap="viridis")
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="tau [ms]")
    if marked is not None:
        for tau, row in zip(marked_taus, marked):
            ax.plot(row.real, row.imag, "rx", ms=7)
            k = int(np.argmin(row.imag))
            ax.annotate(f"{tau * 1e3:g} ms", (row[k].real, row[k].imag), fontsize=7,
                        xytext=(3, -10), textcoords="offset points")
    if tau_bound is not None:
        ax.plot([], [], " ", label=f"stability bound tau* = {tau_bound * 1e3:.4f} ms")
    ax.axhline(0, color="0.7", lw=0.5)
    ax.axvline(0, color="0.7", lw=0.5)
    ax.set_aspect("equal")
    ax.set_xlim(-1.4, 1.2)
    ax.set_ylim(-1.2, 1.2)
    ax.set_xlabel("Re z")
    ax.set_ylabel("Im z")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def plot_responses(path: str | Path, t: np.ndarray, curves: Mapping[str, np.ndarray],
                   reference: np.ndarray | None = None, title: str = "Step response",
                   ylabel: str = "output", time_unit: str = "ms",
                   styles: Mapping[str, str] | None = None) -> Path:
    """Several responses over time on one axis (Figs. 9, 11, 17, 21)."""
    scale = 1e3 if time_unit == "ms" else 1.0
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    if reference is not None:
        ax.plot(t * scale, reference, color="0.6", lw=1.0, ls=":", label="reference")
    for label, y in curves.items():
        st = (styles or {}).get(label, "-")
        ax.plot(t * scale, y, st, lw=1.3, label=label)
    ax.set_xlabel(f"time [{time_unit}]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_pole_zero(path: str | Path, poles: Mapping[str, np.ndarray],
                   zeros: Mapping[str, np.ndarray], title: str = "Poles and zeros",
                   zoom: tuple[float, float, float, float] | None = None) -> Path:
    """z-plane pole (x) / zero (o) map with the unit circle; ``zoom`` = (x0, x1, y0, y1)."""
    fig, ax = plt.subplots(figsize=(6.0, 5.6))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), "k-", lw=0.6)
    for label, p in poles.items():
        ax.plot(np.real(p), np.imag(p), "x", ms=8, mew=1.6, label=f"poles: {label}")
    for label, z in zeros.items():
        ax.plot(np.real(z), np.imag(z), "o", mfc="none", ms=9, mew=1.3,
                label=f"zeros: {label}")
    ax.set_aspect("equal")
    if zoom is not None:
        ax.set_xlim(zoom[0], zoom[1])
        ax.set_ylim(zoom[2], zoom[3])
    ax.set_xlabel("Re z")
    ax.set_ylabel("Im z")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def plot_two_panels(path: str | Path, t: np.ndarray,
                    top: Mapping[str, np.ndarray], bottom: Mapping[str, np.ndarray],
                    top_label: str, bottom_label: str, title: str,
                    time_unit: str = "s") -> Path:
    """Two stacked panels sharing time (e.g. motor / arm angle of a move)."""
    scale = 1e3 if time_unit == "ms" else 1.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    for ax, curves, lab in ((a1, top, top_label), (a2, bottom, bottom_label)):
        for k, y in curves.items():
            ax.plot(t * scale, y, lw=1.2, label=k)
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    a2.set_xlabel(f"time [{time_unit}]")
    a1.set_title(title)
    fig.tight_layout()
    return _save(fig, path)
