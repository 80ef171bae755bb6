"""Commissioning report: PNGs (measured FRF + fitted model Bode, pole-zero map,
predicted vs measured response) and a markdown summary, for one or several drives.

Files only; everything plotted was computed by :mod:`tuner.master.commission`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tuner.report.design_plots import plot_pole_zero  # noqa: E402
from tuner.report.ident_plots import plot_ident  # noqa: E402
from tuner.report.figures import note  # noqa: E402


def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "-"
    return format(x, spec)


def _panels(path: Path, t: np.ndarray, top: dict[str, np.ndarray],
            bottom: dict[str, np.ndarray], top_label: str, bottom_label: str,
            title: str, time_unit: str) -> Path:
    """Two stacked panels; measured solid, predicted dashed, reference dotted."""
    scale = 1e3 if time_unit == "ms" else 1.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 6.2), sharex=True)
    for ax, curves, lab in ((a1, top, top_label), (a2, bottom, bottom_label)):
        for k, y in curves.items():
            st = ":" if k == "reference" else "--" if "predicted" in k else "-"
            ax.plot(t * scale, y, st, lw=1.6 if st == "-" else 1.2, label=k,
                    color="0.5" if k == "reference" else None)
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    a2.set_xlabel(f"time from the move start [{time_unit}]")
    a1.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    note(fig, path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def response_figure(res: Any, path: Path) -> Path | None:
    """Predicted vs measured move(s): feedback (top) and arm angle or error (bottom)."""
    moves = [m for m in (res.before, res.after) if m is not None]
    if not moves:
        return None
    n = min(m.t.size for m in moves)
    t = moves[0].t[:n]
    top: dict[str, np.ndarray] = {"reference": moves[0].r[:n] - moves[0].r[0]}
    bottom: dict[str, np.ndarray] = {}
    for m in moves:
        x0 = m.r[0]
        top[f"{m.label}: measured"] = m.y[:n] - x0
        top[f"{m.label}: predicted"] = m.predicted[0][:n] - x0
        if m.y_last is not None:
            bottom[f"{m.label}: measured"] = m.y_last[:n] - m.y_last[0]
            bottom[f"{m.label}: predicted"] = m.predicted[-1][:n] - m.predicted[-1][0]
        else:
            bottom[f"{m.label}: measured"] = m.r[:n] - m.y[:n]
            bottom[f"{m.label}: predicted"] = m.r[:n] - m.predicted[0][:n]
    unit = res.declared.output_units[0] if res.declared is not None else ""
    low = "arm angle" if moves[0].y_last is not None else "tracking error"
    return _panels(path, t, top, bottom, f"feedback [{unit}]", f"{low} [{unit}]",
                   f"Drive {res.node_id}: predicted vs measured move ({res.method})",
                   "ms" if t[-1] < 0.2 else "s")


def square_figure(res: Any, path: Path) -> Path | None:
    """PFC/SAC square-wave runs: theta_1 with the command (top), u_p (bottom), before
    (previous set) and after (new set)."""
    runs = [m for m in (getattr(res, "square_before", None),
                        getattr(res, "square_after", None)) if m is not None]
    if not runs:
        return None
    n = min(m.t.size for m in runs)
    top: dict[str, np.ndarray] = {"reference": runs[0].r[:n]}
    bottom: dict[str, np.ndarray] = {}
    for m in runs:
        top[f"{m.label}: theta_1"] = m.theta_1[:n]
        bottom[f"{m.label}: u_p (vibratory rms {m.metrics.vibratory_rms:.3g})"] = m.u_p[:n]
    unit = res.declared.output_units[0] if res.declared is not None else ""
    iu = res.declared.input_unit if res.declared is not None else ""
    return _panels(path, runs[0].t[:n], top, bottom, f"theta_1 [{unit}]",
                   f"SAC output u_p [{iu}]",
                   f"Drive {res.node_id}: square wave in CSP ({res.method})", "s")


def node_files(res: Any, out: Path) -> list[Path]:
    """The PNGs of one drive."""
    files: list[Path] = []
    nid = res.node_id
    if res.frf is not None:
        files.append(plot_ident(res.frf, res.fit, out / f"node{nid}_frf.png",
                                title=f"Drive {nid}: measured FRF and fitted model",
                                true_model=res.declared))
    d = res.design
    if d is not None and d.poles.size and d.structure != "sac":
        zeros = {"reference zeros": d.zeros}
        if "pzc_zeros" in d.info and len(d.info["pzc_zeros"]):
            zeros["PZC zeros"] = np.asarray(d.info["pzc_zeros"])
        files.append(plot_pole_zero(out / f"node{nid}_poles.png", {"closed loop": d.poles},
                                    zeros, title=f"Drive {nid}: closed-loop poles and "
                                                 "reference zeros (z-plane)"))
    p = response_figure(res, out / f"node{nid}_response.png")
    if p is not None:
        files.append(p)
    p = square_figure(res, out / f"node{nid}_square.png")
    if p is not None:
        files.append(p)
    return files


def summary_md(results: Sequence[Any]) -> str:
    """Markdown: one table row per drive and move, then each drive's steps."""
    lines = ["# servotwin commissioning report", "",
             "| node | method | model | status | move | overshoot [%] | settling [ms] | "
             "residual vibration | predicted overshoot [%] | prediction error |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for m in (r.before, r.after):
            if m is None:
                continue
            lines.append(f"| {r.node_id} | {r.method} | {r.model_source} | {r.status} | "
                         f"{m.label} | {_fmt(m.metrics.overshoot_pct, '.3f')} | "
                         f"{_fmt(m.metrics.settling_time * 1e3, '.2f')} | "
                         f"{_fmt(m.metrics.residual_vibration)} | "
                         f"{_fmt(m.predicted_metrics.overshoot_pct, '.3f')} | "
                         f"{_fmt(m.prediction_error, '.2g')} |")
        for v in (getattr(r, "velocity_before", None), getattr(r, "velocity_after", None)):
            if v is None:
                continue
            lines.append(f"| {r.node_id} | {r.method} | {r.model_source} | {r.status} | "
                         f"{v.label} (velocity step {v.step:.4g}) | "
                         f"{_fmt(v.overshoot_pct, '.3f')} | {_fmt(v.settling_s * 1e3, '.2f')} | "
                         f"- | {_fmt(v.predicted_overshoot_pct, '.3f')} | "
                         f"{_fmt(v.prediction_error, '.2g')} |")
    for r in results:
        lines += ["", f"## Drive {r.node_id}: {r.status}", "", f"- {r.reason}"]
        if r.identity is not None:
            lines.append(f"- identity: {r.identity.device_name}, vendor "
                         f"0x{r.identity.vendor_id:08X}, product 0x{r.identity.product_code:08X}"
                         f", serial {r.identity.serial}")
        if r.fit is not None:
            lines.append(f"- identified model ({r.fit.implementation}): resonances "
                         f"{[round(x.f_hz, 3) for x in r.fit.resonances]} Hz, anti-resonances "
                         f"{[round(x.f_hz, 3) for x in r.fit.antiresonances]} Hz, fit error "
                         f"{r.fit.fit_error:.3g}")
        if r.design is not None:
            lines.append("- set: " + ", ".join(f"{k} = {v:.6g}"
                                                for k, v in r.design.params.items()))
            if r.design.info.get("tau") is not None:
                lines.append(f"- tau = {r.design.info['tau'] * 1e3:.4f} ms (radius "
                             f"{r.design.info.get('radius')})")
            if r.design.structure == "sac" and "pfc_num" in r.design.info:
                i = r.design.info
                lines.append(f"- PFC num {[round(v, 5) for v in i['pfc_num']]}, den "
                             f"{[round(v, 5) for v in i['pfc_den']]} ({i['pfc_status']}, "
                             f"{i['pfc_iterations']} iterations), fitting rate "
                             f"{i['fit_percent']:.2f} %, offset ratio Gp(0)/Ga(0) "
                             f"{i['offset_ratio']:.4f}, reference scale {i['ref_scale']:.4f}")
            vm = r.design.info.get("loop_margins") if r.design.structure == "velocity-pi" \
                else None
            if vm:
                lines.append(f"- predicted velocity loop margins: gain "
                             f"{vm['gain_margin_db']:.2f} dB, phase {vm['phase_margin_deg']:.1f}"
                             f" deg, Ms {vm['ms']:.3f}, delay {vm['delay_margin_samples']:.2f} "
                             "samples")
        ps = getattr(r, "predicted_square", None)
        if ps:
            lines.append(f"- predicted steady state y_p/r = {ps['steady_state_ratio']:.4f}")
        for m in (getattr(r, "square_before", None), getattr(r, "square_after", None)):
            if m is not None:
                lines.append(f"- square wave {m.label}: vibratory u_p rms "
                             f"{m.metrics.vibratory_rms:.4g} (band at {m.metrics.w_band:.3f} "
                             f"rad/s), max steady-state error "
                             f"{m.metrics.max_steady_state_error * 100:.2f} %")
        for c in r.checks:
            lines.append(f"- [{'ok' if c.passed else 'FAIL'}] {c.text}")
        if r.active is not None:
            lines.append(f"- active set id {r.active.set_id}, CRC 0x{r.active.crc32:08X}"
                         f"{', stored' if r.stored else ''}")
        lines.append("- steps: " + ", ".join(f"{s.name} {s.wall_s:.2f} s wall / "
                                             f"{s.sim_s:.3f} s sim" for s in r.steps))
    return "\n".join(lines) + "\n"


def write_report(out: Path, results: Sequence[Any], extra_md: str = "") -> list[Path]:
    """PNGs, ``summary.md`` and ``commission.json`` into ``out``; the paths written."""
    from protocol.schemas import jsonable

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for r in results:
        files += node_files(r, out)
    md = summary_md(results) + ("\n" + extra_md if extra_md else "")
    md += "\n## Plots\n" + "\n".join(f"![{p.name}]({p.name})" for p in files) + "\n"
    (out / "summary.md").write_text(md)
    (out / "commission.json").write_text(
        json.dumps(jsonable([r.to_dict() for r in results]), indent=1) + "\n")
    return files + [out / "summary.md", out / "commission.json"]
