"""The data of every PNG a report writes, for the HTML report that draws the same plots
in a browser (:mod:`tuner.console.html_report`).

Each ``savefig`` of :mod:`tuner.report` first calls :func:`note`; inside
:func:`collect` that records what the figure shows, taken from the figure itself (its
axes' lines and markers, titles, labels, scales), so that the HTML plots cannot drift
from the PNGs. Outside :func:`collect`, :func:`note` does nothing.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

_ACTIVE: list[list[dict[str, Any]]] = []
MAX_POINTS = 2000


@contextmanager
def collect() -> Iterator[list[dict[str, Any]]]:
    """Record the figures saved while inside (a list of :func:`figure_data` records,
    in order)."""
    figs: list[dict[str, Any]] = []
    _ACTIVE.append(figs)
    try:
        yield figs
    finally:
        _ACTIVE.remove(figs)


def note(fig: Any, path: str | Path) -> None:
    """Called by every ``savefig`` of the report package with the figure and its PNG."""
    if not _ACTIVE:
        return
    rec = figure_data(fig, Path(path).name)
    for figs in _ACTIVE:
        figs.append(rec)


def _num(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _thin(x: np.ndarray, y: np.ndarray) -> tuple[list[float | None], list[float | None]]:
    n = x.size
    if n > MAX_POINTS:
        idx = np.unique(np.r_[np.linspace(0, n - 1, MAX_POINTS).astype(int), n - 1])
        x, y = x[idx], y[idx]
    return [_num(v) for v in x], [_num(v) for v in y]


def _color(c: Any) -> str:
    from matplotlib.colors import to_hex

    try:
        return str(to_hex(c))
    except (TypeError, ValueError):
        return "#888888"


def figure_data(fig: Any, name: str) -> dict[str, Any]:
    """What a matplotlib figure shows (pure: reads the figure): per axes its title,
    labels, scales and limits, its lines (``x``, ``y``, label, colour, dashed, marker)
    and its scatter markers."""
    axes = []
    for ax in fig.get_axes():
        if getattr(ax, "_colorbar", None) is not None or ax.get_label() == "<colorbar>":
            continue                      # a colour bar: its scatter's colours say it
        series = []
        for ln in ax.get_lines():
            x = np.asarray(ln.get_xdata(), float).ravel()
            y = np.asarray(ln.get_ydata(), float).ravel()
            if x.size == 0 or x.size != y.size:
                continue
            xs, ys = _thin(x, y)
            label = str(ln.get_label())
            style = str(ln.get_linestyle())
            marker = ln.get_marker()
            series.append({"label": "" if label.startswith("_") else label, "x": xs,
                           "y": ys, "color": _color(ln.get_color()),
                           "dash": style in ("--", ":", "-."),
                           "line": style not in ("None", "", " ", "none"),
                           "marker": marker not in (None, "None", "", " ", "none")})
        for col in ax.collections:
            off = np.asarray(getattr(col, "get_offsets", lambda: [])(), float)
            if off.ndim != 2 or off.shape[0] == 0 or off.shape[1] != 2:
                continue
            xs, ys = _thin(off[:, 0], off[:, 1])
            label = str(col.get_label())
            fc = col.get_facecolor()
            ec = col.get_edgecolor()
            series.append({"label": "" if label.startswith("_") else label, "x": xs,
                           "y": ys, "color": _color(fc[0] if len(fc) else
                                                    ec[0] if len(ec) else "#888888"),
                           "dash": False, "line": False, "marker": True})
        if not series:
            continue
        axes.append({"title": ax.get_title(), "xlabel": ax.get_xlabel(),
                     "ylabel": ax.get_ylabel(), "xlog": ax.get_xscale() == "log",
                     "ylog": ax.get_yscale() == "log",
                     "xlim": [_num(v) for v in ax.get_xlim()],
                     "ylim": [_num(v) for v in ax.get_ylim()],
                     "equal": ax.get_aspect() != "auto", "series": series})
    title = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) else ""
    return {"png": name, "title": title, "axes": axes}
