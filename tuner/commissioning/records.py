"""The records of a commissioning run: what was read from the drive, what each step did,
and the :class:`CommissionResult` the workflow fills step by step.

Pure data (``to_dict()`` for JSON). :mod:`tuner.master` reads the drive records over
the bus; :mod:`tuner.report` and the service read the result.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

from protocol.paramset import crc_text
from protocol.plant import PlantModel
from tuner.commissioning.checks import Check
from tuner.commissioning.design import Design
from tuner.commissioning.move import MoveMetrics, MoveRecord
from tuner.commissioning.sac import SquareRun
from tuner.design.excitation_plan import ExcitationPlan
from tuner.design.ident import FrfEstimate, ModelFit


# ------------------------------------------------------------- the drive
@dataclass(frozen=True)
class Identity:
    """0x1000 / 0x1008 / 0x100A / 0x1018 of a drive."""

    node_id: int
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    serial: int
    device_name: str
    software_version: str


@dataclass(frozen=True)
class LoopConfig:
    """0x2010 and 0x2101: the drive's servo loop.

    Attributes
    ----------
    Ts : float
        Servo sample period [s].
    delay_samples : int
        Computation delay [samples].
    structure : str
        Controller structure name (``lpp``, ``pid``, ``sac``).
    cycle_ratio : int
        Servo samples per communication cycle k.
    cycle : float
        Communication cycle k Ts [s].
    realtime : bool
        The drive paces itself (else lockstep: one SYNC = one cycle).
    increments_per_unit : float
        Position increments per plant output unit.
    param_names : tuple of str
        Names of the controller set entries (0x2100 / 0x2104 order).
    """

    Ts: float
    delay_samples: int
    structure: str
    cycle_ratio: int
    cycle: float
    realtime: bool
    increments_per_unit: float
    param_names: tuple[str, ...]


@dataclass(frozen=True)
class ActiveSet:
    """The active controller set (0x2103 / 0x2104)."""

    set_id: int
    crc32: int
    values: tuple[float, ...]

    @property
    def empty(self) -> bool:
        return not self.values



# ------------------------------------------------------------- the run
@dataclass(frozen=True)
class StepRecord:
    """One workflow step: wall time, simulated time it covered, details."""

    name: str
    wall_s: float
    sim_s: float
    detail: Mapping[str, Any] = field(default_factory=dict)


@dataclass(eq=False)
class CommissionResult:
    """Everything :func:`tuner.master.commission.commission` found and did.

    The workflow fills it step by step (a field stays ``None`` when its step did not
    run); once returned it is read only.

    Attributes
    ----------
    node_id : int
    status : str
        ``accepted``, ``rejected`` (the previous set is active) or ``failed``.
    reason : str
        Why, in one line.
    stored : bool
        The accepted set was stored (0x1010).
    method, model_source : str
        The commissioning method, and ``declared`` / ``identify`` / ``file``.
    identity, loop, declared : Identity, LoopConfig, PlantModel
        Read from the drive (discover).
    model, plan, frf, fit : PlantModel, ExcitationPlan, FrfEstimate, ModelFit
        The design model; the identification's plan, FRF and fit when identified.
    quality : tuple of dict
        The model-quality gate of each identification tried (amplitude, samples,
        averages, fit error, coherence, per-mode confidence, RHP roots, reasons).
    design : Design
    bootstrap : Design
        The set committed to enable a drive that had none (identification only).
    previous, committed, active : ActiveSet
        The active set found, the set written, the set active at the end.
    before, after : MoveRecord
        The move with the previous and the new set (move methods).
    predicted_after, predicted_before : MoveMetrics
        The move as the new and the previous set predict it on the model.
    square_before, square_after : SquareRun
        The square wave with the previous and the new set (``pfc-sac``).
    predicted_square : Mapping[str, float]
        What the PFC/SAC design predicts for the square wave.
    velocity_before, velocity_after : VelocityStepRecord
        The velocity step with the previous and the new velocity loop set
        (``velocity-pi``, :mod:`tuner.commissioning.velocity`).
    loop_margins : Mapping[str, Any]
        GM / PM / Ms / delay margin of the new loop: predicted on the model, predicted
        on the measured lines, measured on the drive.
    checks : tuple of Check
        The verification's pass/fail figures.
    steps : tuple of StepRecord
    stats : Mapping[str, Any]
        Transport figures (SDO retries, SYNCs sent / resent, TPDOs lost, times).
    """

    node_id: int
    model_source: str
    status: str = "failed"
    reason: str = ""
    stored: bool = False
    method: str | None = None
    identity: Identity | None = None
    loop: LoopConfig | None = None
    declared: PlantModel | None = None
    model: PlantModel | None = None
    plan: ExcitationPlan | None = None
    frf: FrfEstimate | None = None
    fit: ModelFit | None = None
    quality: tuple[dict[str, Any], ...] = ()
    design: Design | None = None
    bootstrap: Design | None = None
    previous: ActiveSet | None = None
    committed: ActiveSet | None = None
    active: ActiveSet | None = None
    before: MoveRecord | None = None
    after: MoveRecord | None = None
    predicted_after: MoveMetrics | None = None
    predicted_before: MoveMetrics | None = None
    loop_margins: Mapping[str, Any] | None = None
    checks: tuple[Check, ...] = ()
    steps: tuple[StepRecord, ...] = ()
    stats: Mapping[str, Any] = field(default_factory=dict)
    square_before: SquareRun | None = None
    square_after: SquareRun | None = None
    predicted_square: Mapping[str, float] | None = None
    velocity_before: Any = None
    velocity_after: Any = None

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no sample arrays)."""
        def pset(p: ActiveSet | None) -> Any:
            return None if p is None else {"set_id": p.set_id, "crc32": crc_text(p.crc32),
                                           "values": list(p.values)}

        def mv(m: MoveRecord | None) -> Any:
            if m is None:
                return None
            return {"metrics": asdict(m.metrics), "predicted": asdict(m.predicted_metrics),
                    "prediction_error": m.prediction_error}

        def sq(m: SquareRun | None) -> Any:
            if m is None:
                return None
            return {"commands": list(m.commands), **asdict(m.metrics),
                    "steady_state_errors": list(m.metrics.steady_state_errors)}

        fit = None
        if self.fit is not None:
            fit = {"order": self.fit.model.order if hasattr(self.fit.model, "order") else None,
                   "resonances_hz": [r.f_hz for r in self.fit.resonances],
                   "antiresonances_hz": [r.f_hz for r in self.fit.antiresonances],
                   "fit_error": self.fit.fit_error, "implementation": self.fit.implementation,
                   "model": self.fit.model.to_dict()}
        return {"schema": "servotwin.commission/1", "node_id": self.node_id,
                "status": self.status, "reason": self.reason, "stored": self.stored,
                "method": self.method, "model_source": self.model_source,
                "identity": None if self.identity is None else asdict(self.identity),
                "loop": None if self.loop is None else asdict(self.loop),
                "model": None if self.model is None else self.model.to_dict(),
                "identification": fit, "quality": list(self.quality),
                "plan": None if self.plan is None else self.plan.to_dict(),
                "design": None if self.design is None else {
                    "method": self.design.method, "structure": self.design.structure,
                    "params": dict(self.design.params), **dict(self.design.info),
                    "set": self.design.param_set(
                        None if self.model is None else self.model.name).to_dict()},
                "bootstrap": None if self.bootstrap is None else {
                    "params": dict(self.bootstrap.params),
                    **{k: self.bootstrap.info[k] for k in (
                        "tau", "pole", "rule", "automatic", "margins", "violations")
                       if k in self.bootstrap.info}},
                "previous": pset(self.previous), "committed": pset(self.committed),
                "active": pset(self.active), "before": mv(self.before),
                "after": mv(self.after),
                "predicted_after": None if self.predicted_after is None
                else asdict(self.predicted_after),
                "predicted_before": None if self.predicted_before is None
                else asdict(self.predicted_before),
                "loop_margins": None if self.loop_margins is None else dict(self.loop_margins),
                "checks": [asdict(c) for c in self.checks],
                "steps": [asdict(s) for s in self.steps], "stats": dict(self.stats),
                "square_before": sq(self.square_before),
                "square_after": sq(self.square_after),
                "predicted_square": None if self.predicted_square is None
                else dict(self.predicted_square),
                "velocity_before": None if self.velocity_before is None
                else self.velocity_before.to_dict(),
                "velocity_after": None if self.velocity_after is None
                else self.velocity_after.to_dict()}


def _thin(n: int, max_points: int) -> list[int]:
    step = max(1, -(-n // max_points))
    idx = list(range(0, n, step))
    if n and idx[-1] != n - 1:
        idx.append(n - 1)
    return idx


def plot_lines(res: CommissionResult, max_points: int = 400) -> dict[str, Any]:
    """The arrays :meth:`CommissionResult.to_dict` leaves out, thinned to at most about
    ``max_points`` points each, for a viewer that was not there (the web console):

    * ``identification``: the measured FRF (``f_hz``, ``re``, ``im``, ``coherence``), the
      fitted model's response on the same lines (``model_re``, ``model_im``) and the
      sampled model's poles and zeros (``poles_z``, ``zeros_z`` as ``[re, im]``);
    * ``before`` / ``after``: the verification move with the previous / new set: time,
      reference, measured feedback and the prediction on the model (``t``, ``r``, ``y``,
      ``predicted``).

    ``None`` where the step did not run.
    """
    import numpy as np

    from tuner.design.discrete import zoh
    from tuner.design.ident import model_frf

    out: dict[str, Any] = {"identification": None, "before": None, "after": None}
    if res.frf is not None and res.fit is not None:
        f = np.asarray(res.frf.f, float)
        idx = _thin(f.size, max_points)
        H = np.asarray(res.frf.H)[idx]
        Hm = model_frf(res.fit.model, f[idx], io_delay_samples=res.fit.io_delay_samples)
        try:
            zeros = np.roots(np.trim_zeros(np.asarray(zoh(res.fit.model).num, float), "f"))
        except Exception:  # noqa: BLE001 - a model zoh refuses: no zeros shown
            zeros = np.zeros(0, complex)
        out["identification"] = {
            "f_hz": f[idx].tolist(), "re": H.real.tolist(), "im": H.imag.tolist(),
            "coherence": np.asarray(res.frf.coherence, float)[idx].tolist(),
            "model_re": np.real(Hm).tolist(), "model_im": np.imag(Hm).tolist(),
            "method": res.frf.method, "n_averages": res.frf.n_averages,
            "poles_z": [[complex(p).real, complex(p).imag] for p in res.fit.poles_z],
            "zeros_z": [[complex(z).real, complex(z).imag] for z in zeros]}
    for label in ("before", "after"):
        m: MoveRecord | None = getattr(res, label)
        if m is None:
            continue
        idx = _thin(len(m.t), max_points)
        out[label] = {"t": np.asarray(m.t)[idx].tolist(), "r": np.asarray(m.r)[idx].tolist(),
                      "y": np.asarray(m.y)[idx].tolist(),
                      "predicted": np.asarray(m.predicted)[0][idx].tolist()}
    return out
