"""The commissioning workflow: discover, model, design, predict, write, verify, accept.

:func:`commission` takes one drive on an open ``canopen.Network`` from "booted" to
"tuned, verified and saved" (or leaves its previous set active and says why):

1. discover -- identity 0x1000/0x1018, loop 0x2010, declared model 0x2002, active set;
   the boot-up/heartbeat monitor is armed; the SYNC producer maps its handshake TPDO;
2. model -- ``declared``, ``identify`` (the drive's multisine at the torque command,
   recorder, block upload, H1/instrument FRF, rational fit) or a given PlantModel;
3. design -- LPP + PZC (tau automatic from the radius), 2DOF PID + PZC, or PFC (descriptor
   method) + SAC with the steady-state offset compensated (:mod:`tuner.master.sac_step`);
4. predict -- the designed (and the previous) loop on the model, same move (PFC/SAC: the
   steady-state ratio y_p/r, fitting rate and offset ratio of the design);
5. write -- staged set 0x2106, read back, commit 0x2102, id + CRC read back; an abort
   stops with the drive's reason (the active set is unchanged: commit is the switch);
6. verify -- enable (CiA 402), the same move, record, compare with the prediction
   (PFC/SAC: the Sec. 5.4 square wave in CSP, vibratory input u_p and steady-state
   error of theta_1, against the baseline run with the previous set);
7. accept -> store 0x1010; reject -> commit the previous set back and say why;
8. the :class:`CommissionResult` (``to_dict()`` for JSON; arrays for the report).

Any failure after the new set became active commits the previous set back before the
error is reported; a reboot of the drive stops at once (the drive restarts with its
stored set, which is read back for the report).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping

import canopen
import numpy as np

from protocol.errors import (ConfigError, DesignError, ProtocolError, ServotwinError,
                             ServotwinTimeoutError, UnknownNameError)
from protocol.od import (DEVICE_TYPE, ExcitationKind, InjectionPoint, ModeOfOperation,
                         RecorderState, RecorderTrigger, State402)
from protocol.plant import PlantModel
from protocol.schemas import TuneRequest, VerifyThresholds
from tuner.design.excitation_plan import ExcitationPlan, plan_excitation
from tuner.design.ident import (FrfEstimate, ModelFit, antiresonances, estimate_frf,
                                fit_plant_model, resonances)
from tuner.master.client import (DriveAbortError, DriveClient, DriveRebootedError,
                                 Identity, LoopConfig, ParamSet)
from tuner.master.design_step import (METHODS, STRUCTURE_OF, Check, Design, MoveMetrics,
                                      MoveSpec, design_lpp_pzc, design_pid_pzc,
                                      move_metrics, predict, prediction_error, verdict)
from tuner.master.sac_step import (SquareMetrics, check_sac_override, design_pfc_sac,
                                   predict_pfc_sac, sac_verdict, square_metrics,
                                   square_wave, vibration_band, zero_antiresonance)
from tuner.master.sync import SyncProducer

Progress = Callable[[str, str], None]
U32_MAX = 0xFFFFFFFF


@dataclass(frozen=True)
class CommissionOptions:
    """What to do (the CLI flags and the Zenoh ``TuneRequest`` map onto this).

    Parameters
    ----------
    method : str, optional
        ``lpp-pzc``, ``pid-pzc`` or ``pfc-sac``; default from the drive's controller
        structure.
    model : str or PlantModel
        ``"declared"``, ``"identify"`` or a model (e.g. read from a file); ``pfc-sac``
        takes ``declared`` or a model only.
    tau : float, optional
        LPP tau [s]; default the smallest tau for ``radius``.
    radius : float
        Determined poles inside this radius (LPP), (0, 1].
    pole : float
        Triple pole of the PID design [rad/s].
    verify : VerifyThresholds, optional
        Pass/fail limits; default per method (:func:`default_thresholds`).
    store : bool
        0x1010 'save' when accepted.
    move : MoveSpec, optional
        Verification move; default per method (:func:`default_move`).
    baseline : bool
        Run the move with the previous set first (before/after figures).
    ident_samples : int
        Identification record length [samples] (one multisine period).
    ident_amplitude : float, optional
        Excitation peak at the torque command [input unit] (default per method).
    ident_order : int, optional
        Fitted model order (default: the declared model's, else 2 / 4).
    ident_seed : int
        Multisine phase seed.
    params : Mapping[str, float], optional
        Use this set instead of the design (expert / test override).
    settle_s : float, optional
        Time the plant rests, disabled, before each move [s] (default per method).
    sdo_timeout, retries, sync_timeout : float, int, float
        Transport: SDO response timeout [s], whole-transfer retries, SYNC handshake
        timeout [s].
    sac_amplitude : float
        PFC/SAC square wave amplitude (+/-) [plant output unit, rad for the paddle].
    sac_half_period_s : float
        Half period of the square wave [s] (Sec. 5.4: 25).
    sac_half_periods : int
        Half periods per run (the run then returns to 0 and rests for one more).
    sac_decimation : int
        Recorder decimation of u_p / theta_1 [servo samples].
    sac_max_steady_state_error : float
        Verify: |theta_1 - command| / amplitude at the end of each half period, (0, 1].
    pfc_desired, pfc_initial : (num, den), optional
        Desired model Gr and initial PFC Gf0 of the PFC design (default Eq. 44, Eq. 45).
    sac_compensate_offset : bool
        Scale the SAC reference so that y_p settles on the command (PFC.md).
    sac_band : str
        Centre of the vibratory-input band: ``"measured"`` (the u_p spectral peak of the
        baseline run within 0.5-2x the declared anti-resonance; the declared one when no
        baseline runs) or ``"declared"`` (the declared model's anti-resonance).
    """

    method: str | None = None
    model: str | PlantModel = "declared"
    tau: float | None = None
    radius: float = 0.9
    pole: float = -200.0
    verify: VerifyThresholds | None = None
    store: bool = True
    move: MoveSpec | None = None
    baseline: bool = True
    ident_samples: int = 8192
    ident_amplitude: float | None = None
    ident_order: int | None = None
    ident_seed: int = 1
    params: Mapping[str, float] | None = None
    settle_s: float | None = None
    sdo_timeout: float = 0.3
    retries: int = 4
    sync_timeout: float = 0.25
    sac_amplitude: float = 1.0
    sac_half_period_s: float = 25.0
    sac_half_periods: int = 2
    sac_decimation: int = 5
    sac_max_steady_state_error: float = 0.05
    pfc_desired: tuple[Any, Any] | None = None
    pfc_initial: tuple[Any, Any] | None = None
    sac_compensate_offset: bool = True
    sac_band: str = "measured"

    def __post_init__(self) -> None:
        if self.method is not None and self.method not in METHODS:
            raise UnknownNameError(f"method (={self.method!r}) must be one of {list(METHODS)}")
        if isinstance(self.model, str) and self.model not in ("declared", "identify"):
            raise ConfigError(f"model (={self.model!r}) must be 'declared', 'identify' or a "
                              "plant model file")
        if not isinstance(self.model, (str, PlantModel)):
            raise ConfigError("model must be 'declared', 'identify' or a PlantModel")
        if not (isinstance(self.radius, (int, float)) and 0 < self.radius <= 1):
            raise ConfigError(f"radius (={self.radius!r}) must be in (0, 1]")
        if self.tau is not None and not (math.isfinite(self.tau) and 0 < self.tau <= 10):
            raise ConfigError(f"tau (={self.tau!r}) must be in (0, 10] s")
        if isinstance(self.ident_samples, bool) or not isinstance(self.ident_samples, int) \
                or not 256 <= self.ident_samples <= 200000:
            raise ConfigError(f"ident_samples (={self.ident_samples!r}) must be in "
                              "[256, 200000] (the recorder's 0x2200:2 range)")
        if self.method == "pfc-sac" and self.model == "identify":
            raise ConfigError("model 'identify' is not supported by method 'pfc-sac' "
                              "(the PD-closed paddle is not identified): use 'declared' or "
                              "a plant model file")
        square_wave(self.sac_amplitude, self.sac_half_periods)      # ConfigError
        if not (isinstance(self.sac_half_period_s, (int, float))
                and math.isfinite(self.sac_half_period_s)
                and 1.0 <= self.sac_half_period_s <= 1000.0):
            raise ConfigError(f"sac_half_period_s (={self.sac_half_period_s!r}) must be in "
                              "[1, 1000] s")
        if isinstance(self.sac_decimation, bool) or not isinstance(self.sac_decimation, int) \
                or not 1 <= self.sac_decimation <= 1000:
            raise ConfigError(f"sac_decimation (={self.sac_decimation!r}) must be an "
                              "integer in [1, 1000]")
        if self.sac_band not in ("measured", "declared"):
            raise ConfigError(f"sac_band (={self.sac_band!r}) must be 'measured' or "
                              "'declared'")
        e = self.sac_max_steady_state_error
        if not (isinstance(e, (int, float)) and math.isfinite(e) and 0 < e <= 1):
            raise ConfigError(f"sac_max_steady_state_error (={e!r}) must be in (0, 1]")


def options_from_request(req: TuneRequest) -> CommissionOptions:
    """The options of a Zenoh ``tune`` request (:class:`protocol.schemas.TuneRequest`):
    method, model (``declared`` / ``identify`` / an inline plant model), tau, radius,
    verification thresholds, store and the pfc-sac square wave."""
    model: str | PlantModel = req.model if isinstance(req.model, str) else \
        PlantModel.from_dict(req.model)
    sq = {} if req.square is None else {
        "sac_amplitude": req.square.amplitude, "sac_half_period_s": req.square.half_period_s,
        "sac_half_periods": req.square.half_periods}
    return CommissionOptions(method=req.method, model=model, tau=req.tau,
                             radius=req.radius, verify=req.verify, store=req.store, **sq)


def default_thresholds(method: str) -> VerifyThresholds:
    """Verification limits per method (lens: <= 1 % overshoot; arm: <= 10 %)."""
    if method == "pid-pzc":
        return VerifyThresholds(max_overshoot_pct=10.0, max_prediction_error=0.2)
    if method == "pfc-sac":          # square wave: vibratory input not worse than before
        return VerifyThresholds(max_overshoot_pct=100.0, min_vibration_ratio=1.0)
    return VerifyThresholds(max_overshoot_pct=1.0, max_prediction_error=0.2)


def default_move(method: str, Ts: float) -> MoveSpec:
    """The verification move: lens a near step (1 unit in 4 samples), arm Fig. 21's
    trapezoid (0.5 rad, 5 rad/s, 100 rad/s^2)."""
    if method == "pid-pzc":
        return MoveSpec(0.5, 5.0, 100.0, duration=0.6)
    t = 4 * Ts
    a = 4.0 / (t * t)
    return MoveSpec(1.0, a * t, a, duration=300 * Ts)


def _default_settle(method: str) -> tuple[float, float]:
    """(rest disabled before the first enable, hold enabled after each move's return)
    [s].

    The drive stays enabled from the first move to the end: each move returns to its
    start and holds there, the commit happens at standstill, and the next move starts
    at rest at the same place, as the prediction assumes. The arm holds 2 s (its least
    damped closed-loop pair decays at about 2.4 rad/s), the lens 20 ms."""
    return (0.3, 2.0) if method == "pid-pzc" else (0.1, 0.02)


# ------------------------------------------------------------------ records
@dataclass(frozen=True)
class StepRecord:
    """One workflow step: wall time, simulated time it covered, details."""

    name: str
    wall_s: float
    sim_s: float
    detail: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class MoveRecord:
    """A move run on the drive, its prediction and its figures.

    Attributes
    ----------
    label : str
        ``before`` (previous set) or ``after`` (new set).
    t : numpy.ndarray
        Time from the move start [s].
    r, y : numpy.ndarray
        Recorded reference and feedback [unit].
    y_last : numpy.ndarray or None
        Recorded last plant output (arm angle) when the plant has several.
    predicted : numpy.ndarray
        Predicted outputs on the design model for the recorded reference (n_out x N).
    metrics, predicted_metrics : MoveMetrics
    prediction_error : float
        RMS(measured - predicted) / distance.
    """

    label: str
    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    y_last: np.ndarray | None
    predicted: np.ndarray
    metrics: MoveMetrics
    predicted_metrics: MoveMetrics
    prediction_error: float


@dataclass(frozen=True, eq=False)
class SquareRun:
    """A PFC/SAC square-wave run on the drive (CSP, lockstep SYNC) and its figures.

    Attributes
    ----------
    label : str
        ``before`` (previous set) or ``after`` (new set).
    t : numpy.ndarray
        Time from the first command [s] (recorder samples, decimated).
    r : numpy.ndarray
        Commanded position [unit] at each sample (what was written to 0x607A).
    u_p, theta_1 : numpy.ndarray
        Recorded SAC output (ahead of the minor PD loop) [input unit] and paddle angle
        [unit].
    commands : tuple of float
        The square wave's levels [unit].
    metrics : SquareMetrics
    """

    label: str
    t: np.ndarray
    r: np.ndarray
    u_p: np.ndarray
    theta_1: np.ndarray
    commands: tuple[float, ...]
    metrics: SquareMetrics


@dataclass(frozen=True, eq=False)
class CommissionResult:
    """Everything :func:`commission` found and did."""

    node_id: int
    status: str                     # accepted | rejected | failed
    reason: str
    stored: bool
    method: str | None
    model_source: str
    identity: Identity | None
    loop: LoopConfig | None
    declared: PlantModel | None
    model: PlantModel | None
    plan: ExcitationPlan | None
    frf: FrfEstimate | None
    fit: ModelFit | None
    design: Design | None
    previous: ParamSet | None
    committed: ParamSet | None
    active: ParamSet | None
    before: MoveRecord | None
    after: MoveRecord | None
    predicted_after: MoveMetrics | None
    predicted_before: MoveMetrics | None
    checks: tuple[Check, ...]
    steps: tuple[StepRecord, ...]
    stats: Mapping[str, Any]
    square_before: SquareRun | None = None     # pfc-sac baseline run
    square_after: SquareRun | None = None      # pfc-sac verification run
    predicted_square: Mapping[str, float] | None = None

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no sample arrays)."""
        from dataclasses import asdict

        def pset(p: ParamSet | None) -> Any:
            return None if p is None else {"set_id": p.set_id, "crc32": f"0x{p.crc32:08X}",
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
                "identification": fit,
                "plan": None if self.plan is None else self.plan.to_dict(),
                "design": None if self.design is None else {
                    "method": self.design.method, "structure": self.design.structure,
                    "params": dict(self.design.params), **dict(self.design.info)},
                "previous": pset(self.previous), "committed": pset(self.committed),
                "active": pset(self.active), "before": mv(self.before),
                "after": mv(self.after),
                "predicted_after": None if self.predicted_after is None
                else asdict(self.predicted_after),
                "predicted_before": None if self.predicted_before is None
                else asdict(self.predicted_before),
                "checks": [asdict(c) for c in self.checks],
                "steps": [asdict(s) for s in self.steps], "stats": dict(self.stats),
                "square_before": sq(self.square_before),
                "square_after": sq(self.square_after),
                "predicted_square": None if self.predicted_square is None
                else dict(self.predicted_square)}


# ------------------------------------------------------------------ the session
class _Session:
    """State of one commissioning run (I/O edge; the math is in design_step)."""

    def __init__(self, network: canopen.Network, node_id: int, opts: CommissionOptions,
                 progress: Progress | None) -> None:
        self.net = network
        self.opts = opts
        self.progress = progress or (lambda step, msg: None)
        self.client = DriveClient(network, node_id, sdo_timeout=opts.sdo_timeout,
                                  retries=opts.retries)
        self.sync: SyncProducer | None = None
        self.steps: list[StepRecord] = []
        self.r: dict[str, Any] = dict(
            node_id=node_id, status="failed", reason="", stored=False, method=opts.method,
            model_source=opts.model if isinstance(opts.model, str) else "file",
            identity=None, loop=None, declared=None, model=None, plan=None, frf=None,
            fit=None, design=None, previous=None, committed=None, active=None, before=None,
            after=None, predicted_after=None, predicted_before=None, checks=(),
            square_before=None, square_after=None, predicted_square=None)

    # -------------------------------------------------------------- helpers
    def step(self, name: str, fn: Callable[[], Mapping[str, Any] | None]) -> None:
        self.progress(name, "start")
        t0 = time.perf_counter()
        s0 = self.sync.simulated_time if self.sync is not None else 0.0
        detail = fn() or {}
        sim = (self.sync.simulated_time if self.sync is not None else 0.0) - s0
        rec = StepRecord(name, time.perf_counter() - t0, sim, dict(detail))
        self.steps.append(rec)
        self.progress(name, f"done in {rec.wall_s:.2f} s wall, {rec.sim_s:.3f} s simulated")

    def cycles(self, seconds: float) -> int:
        loop: LoopConfig = self.r["loop"]
        return max(1, int(math.ceil(seconds / loop.cycle - 1e-9)))

    def run_until_recorded(self, n_samples: int, what: str) -> None:
        loop: LoopConfig = self.r["loop"]
        assert self.sync is not None
        self.sync.advance(int(math.ceil(n_samples / loop.cycle_ratio)) + 1, what)
        for _ in range(50):
            if self.client.recorder_state() is RecorderState.DONE:
                return
            self.sync.advance(self.cycles(0.01), what)
        raise ProtocolError(f"drive {self.client.node_id}: recorder not done after the "
                            f"expected {n_samples} samples ({what})")

    def settle(self, what: str) -> None:
        assert self.sync is not None
        self.client.disable()
        self.sync.advance(self.cycles(self.settle_s), what)

    # -------------------------------------------------------------- steps
    def discover(self) -> Mapping[str, Any]:
        c = self.client
        ident = c.identity()
        if ident.device_type != DEVICE_TYPE:
            raise ConfigError(f"node {c.node_id} has device type 0x{ident.device_type:08X}, "
                              f"not a CiA 402 servo drive (0x{DEVICE_TYPE:08X})")
        loop = c.loop_config()
        try:
            declared = c.declared_model()
        except (ProtocolError, DriveAbortError):
            declared = None
        prev = c.active_set()
        self.r.update(identity=ident, loop=loop, declared=declared, previous=prev)
        method = self.opts.method or {v: k for k, v in STRUCTURE_OF.items()}.get(
            loop.structure)
        if method is None:
            raise ConfigError(f"drive {c.node_id} runs controller structure "
                              f"{loop.structure!r}; no commissioning method for it")
        if STRUCTURE_OF[method] != loop.structure:
            raise ConfigError(f"method {method!r} designs a {STRUCTURE_OF[method]!r} set but "
                              f"drive {c.node_id} runs {loop.structure!r}")
        if method == "pfc-sac" and self.opts.model == "identify":
            raise ConfigError("model 'identify' is not supported by method 'pfc-sac' "
                              "(the PD-closed paddle is not identified): use 'declared' or "
                              "a plant model file")
        self.method = method
        self.r["method"] = method
        self.verify_th = self.opts.verify or default_thresholds(method)
        self.move = self.opts.move or default_move(method, loop.Ts)
        rest, self.hold_s = (0.1, 0.0) if method == "pfc-sac" else _default_settle(method)
        self.settle_s = self.opts.settle_s if self.opts.settle_s is not None else rest
        hb_ms = int(c.read(0x1017))
        if hb_ms:                                    # 3 missed heartbeats = lost
            c.heartbeat_timeout = 3.0 * hb_ms / 1000.0 + 0.5
        c.watch()
        self.sync = SyncProducer(self.net, [c], loop.cycle, timeout=self.opts.sync_timeout,
                                 realtime=loop.realtime)
        self.sync.setup()
        return {"device_type": f"0x{ident.device_type:08X}", "plant": c.plant_name(),
                "nmt_state": c.nmt_state, "heartbeat_ms": hb_ms,
                "structure": loop.structure, "Ts": loop.Ts, "cycle_ratio": loop.cycle_ratio,
                "previous_set_id": prev.set_id, "previous_crc32": f"0x{prev.crc32:08X}"}

    def model_step(self) -> Mapping[str, Any]:
        loop: LoopConfig = self.r["loop"]
        src = self.opts.model
        if isinstance(src, PlantModel):
            model = src.with_timing(Ts=loop.Ts, delay_samples=loop.delay_samples)
        elif src == "declared":
            if self.r["declared"] is None:
                raise ProtocolError(f"drive {self.client.node_id} declares no plant model "
                                    "(0x2002): use --model identify or a model file")
            model = self.r["declared"]
        else:
            model = self.identify()
        self.r["model"] = model
        out: dict[str, Any] = {"source": self.r["model_source"], "order": model.order}
        fit = self.r["fit"]
        if fit is not None:
            out["resonances_hz"] = [m.f_hz for m in fit.resonances]
            out["antiresonances_hz"] = [m.f_hz for m in fit.antiresonances]
            out["fit_error"] = fit.fit_error
            out.update(getattr(self, "ident_times", {}))
        return out

    def _bootstrap_set(self) -> None:
        """No active set: commit a conservative one from the declared model so that the
        loop can be closed for identification."""
        declared = self.r["declared"]
        if declared is None:
            raise ProtocolError(f"drive {self.client.node_id} has no controller set and "
                                "declares no model: commit a stabilising set first")
        if self.method == "lpp-pzc":
            tau = 3.0 * design_lpp_pzc(declared, self.opts.radius).info["tau"]
            d = design_lpp_pzc(declared, self.opts.radius, tau=tau, pzc=False)
        else:
            d = design_pid_pzc(declared, self.opts.pole / 4.0, pzc=False)
        loop: LoopConfig = self.r["loop"]
        vals = d.values(loop.param_names)
        p = self.client.apply_set(1, vals)
        self.r["previous"] = p
        self.progress("model", f"no active set: committed a conservative identification "
                               f"set (id {p.set_id})")

    def identify(self) -> PlantModel:
        c, o = self.client, self.opts
        loop: LoopConfig = self.r["loop"]
        declared: PlantModel | None = self.r["declared"]
        if self.r["previous"].empty:
            self._bootstrap_set()
        integrating = self.method == "pid-pzc"
        modes: list[float] = []
        if declared is not None:
            modes = [m.f_hz for m in resonances(declared) + antiresonances(declared)]
        amp = o.ident_amplitude if o.ident_amplitude is not None else 0.5
        plan = plan_excitation(loop.Ts, int(o.ident_samples),
                               "integrating" if integrating else "stable", amp,
                               kind="multisine", n_periods=1, phase="random",
                               seed=o.ident_seed, modes_hz=modes)
        n = plan.n_samples
        self.settle("identification")
        c.excitation_configure(int(ExcitationKind.MULTISINE), plan.f0, plan.f1,
                               plan.amplitude, int(InjectionPoint.TORQUE), plan.duration_s,
                               plan.seed)
        sig = ("plant_input", "position", "excitation")
        c.recorder_configure(sig, n, 1, int(RecorderTrigger.EXCITATION))
        c.recorder_arm()
        c.enable(ModeOfOperation.PROFILE_POSITION)
        self.sync.advance(2, "identification")
        c.excitation_start()
        t0 = time.perf_counter()
        s0 = self.sync.simulated_time
        self.run_until_recorded(n, "identification")
        c.excitation_stop()
        self.sync.advance(self.cycles(self.hold_s), "identification hold")   # enabled
        t1 = time.perf_counter()
        rec = c.recorder_upload()
        t2 = time.perf_counter()
        if rec.data.shape[0] != n:
            raise ProtocolError(f"recorder returned {rec.data.shape[0]} samples, "
                                f"expected {n}")
        frf = estimate_frf(plan, rec.column("plant_input"), rec.column("position"),
                           r=rec.column("excitation"))
        order = o.ident_order or (declared.order if declared is not None else
                                  (4 if integrating else 2))
        name = f"identified-{declared.name}" if declared is not None else "identified"
        fit = fit_plant_model(frf, order, integrators=1 if integrating else 0,
                              relative_degree=2, delay_samples=loop.delay_samples,
                              name=name,
                              input_unit=declared.input_unit if declared else "",
                              output_unit=declared.output_units[0] if declared else "")
        self.r.update(plan=plan, frf=frf, fit=fit)
        self.ident_times = {"excite_record_wall_s": t1 - t0,
                            "excite_record_sim_s": self.sync.simulated_time - s0,
                            "upload_wall_s": t2 - t1,
                            "upload_bytes": int(rec.data.size * 8),
                            "estimate_fit_wall_s": time.perf_counter() - t2}
        return fit.model

    def design_step(self) -> Mapping[str, Any]:
        model: PlantModel = self.r["model"]
        if self.method == "pfc-sac":
            return self.design_sac()
        if self.opts.params is not None:
            loop: LoopConfig = self.r["loop"]
            params = {k: float(v) for k, v in self.opts.params.items()}
            d = Design(self.method, STRUCTURE_OF[self.method], params,
                       {"override": True}, np.zeros(0, complex), np.zeros(0, complex))
            d.values(loop.param_names)
        elif self.method == "lpp-pzc":
            d = design_lpp_pzc(model, self.opts.radius, self.opts.tau)
        else:
            d = design_pid_pzc(model, self.opts.pole)
        self.r["design"] = d
        return {"params": dict(d.params),
                **{k: d.info[k] for k in ("tau", "gain_margin_db", "phase_margin_deg")
                   if k in d.info}}

    def design_sac(self) -> Mapping[str, Any]:
        model: PlantModel = self.r["model"]
        loop: LoopConfig = self.r["loop"]
        declared: PlantModel | None = self.r["declared"]
        # the vibratory band: the declared model's anti-resonance (else the model's)
        self.w_model = zero_antiresonance(declared if declared is not None else model)
        self.w_band = self.w_model
        self.band_source = "declared" if declared is not None else "model"
        if self.opts.params is not None:
            d = Design("pfc-sac", "sac", check_sac_override(self.opts.params),
                       {"override": True}, np.zeros(0, complex), np.zeros(0, complex))
        else:
            d = design_pfc_sac(model, self.opts.pfc_desired, self.opts.pfc_initial,
                               self.opts.sac_compensate_offset)
        d.values(loop.param_names)                  # ConfigError: names do not match
        self.r["design"] = d
        keys = ("pfc_num", "pfc_den", "pfc_status", "pfc_iterations", "fit_percent",
                "offset_ratio", "ref_scale", "aspr_holds")
        return {**{k: d.info[k] for k in keys if k in d.info},
                "w_antiresonance": self.w_model}

    def predict_sac(self) -> Mapping[str, Any]:
        model: PlantModel = self.r["model"]
        d: Design = self.r["design"]
        pred = predict_pfc_sac(model, d.params)
        for k in ("fit_percent", "offset_ratio"):
            if k in d.info:
                pred[k] = float(d.info[k])
        self.r["predicted_square"] = pred
        return dict(pred)

    def run_square(self, label: str) -> SquareRun:
        """The Sec. 5.4 square wave with the active set: CSP, lockstep SYNC; u_p and
        theta_1 recorded (decimated) from the first command; then back to 0, rest there
        one half period, disable."""
        c, o = self.client, self.opts
        loop: LoopConfig = self.r["loop"]
        assert self.sync is not None
        inc = loop.increments_per_unit
        cmds = square_wave(o.sac_amplitude, o.sac_half_periods)
        Ts_rec = loop.Ts * o.sac_decimation
        per = int(round(o.sac_half_period_s / Ts_rec))
        n = per * len(cmds)
        if not 256 <= n <= 200000:
            raise ConfigError(f"square wave of {n} recorder samples (half period "
                              f"{o.sac_half_period_s:g} s, decimation {o.sac_decimation}) "
                              "is outside the recorder's [256, 200000]")
        half_cycles = self.cycles(o.sac_half_period_s)
        for v in cmds:
            if abs(v * inc) >= 2 ** 31:
                raise ConfigError(f"square-wave level {v:g} does not fit INTEGER32 "
                                  f"increments ({inc:g} per unit)")
        if c.state402() is not State402.OPERATION_ENABLED:
            self.settle(f"{label} square wave")
        c.recorder_configure(("u_p", "theta_1"), n, o.sac_decimation,
                             int(RecorderTrigger.NOW))
        c.write(0x607A, 0, int(round(cmds[0] * inc)))
        c.recorder_arm()
        c.enable(ModeOfOperation.CYCLIC_SYNC_POSITION)
        for k, v in enumerate(cmds):
            if k:
                c.write(0x607A, 0, int(round(v * inc)))
            self.sync.advance(half_cycles, f"{label} square wave")
        for _ in range(50):
            if c.recorder_state() is RecorderState.DONE:
                break
            self.sync.advance(self.cycles(0.05), f"{label} square wave")
        else:
            raise ProtocolError(f"drive {c.node_id}: recorder not done after the "
                                f"{label} square wave")
        st = c.state402()
        c.write(0x607A, 0, 0)                        # back to the start, rest there
        self.sync.advance(half_cycles, f"{label} return")
        c.disable()
        if st is not State402.OPERATION_ENABLED:
            raise ProtocolError(f"drive {c.node_id} left OPERATION ENABLED during the "
                                f"{label} square wave (state {st.name})")
        rec = c.recorder_upload()
        u_p, th = rec.column("u_p")[:n], rec.column("theta_1")[:n]
        t = np.arange(u_p.size) * rec.Ts
        r = np.repeat(np.asarray(cmds, float), per)[:u_p.size]
        if label == "before" and o.sac_band == "measured":
            self.w_band = vibration_band(u_p, rec.Ts, self.w_model)
            self.band_source = "measured (baseline u_p peak)"
        m = square_metrics(rec.Ts, th, u_p, cmds, o.sac_half_period_s, self.w_band)
        return SquareRun(label, t, r, u_p, th, cmds, m)

    def predict_step(self) -> Mapping[str, Any]:
        if self.method == "pfc-sac":
            return self.predict_sac()
        model: PlantModel = self.r["model"]
        d: Design = self.r["design"]
        r = self.move.reference(model.Ts)
        t = np.arange(r.size) * model.Ts
        out: dict[str, Any] = {}
        try:
            y = predict(model, d.structure, d.params, r)
            m = move_metrics(t, r, y[0], self.move, y[-1] if y.shape[0] > 1 else None)
            self.r["predicted_after"] = m
            out["after"] = {"overshoot_pct": m.overshoot_pct,
                            "residual_vibration": m.residual_vibration,
                            "settling_time": m.settling_time}
        except DesignError as err:
            out["after"] = {"error": str(err)}
        prev: ParamSet = self.r["previous"]
        loop: LoopConfig = self.r["loop"]
        if not prev.empty:
            pp = dict(zip(loop.param_names, prev.values))
            try:
                y = predict(model, d.structure, pp, r)
                mb = move_metrics(t, r, y[0], self.move, y[-1] if y.shape[0] > 1 else None)
                self.r["predicted_before"] = mb
                out["before"] = {"overshoot_pct": mb.overshoot_pct,
                                 "residual_vibration": mb.residual_vibration}
            except DesignError as err:
                out["before"] = {"error": str(err)}
        return out

    def run_move(self, label: str, params: Mapping[str, float]) -> MoveRecord:
        c, loop = self.client, self.r["loop"]
        model: PlantModel = self.r["model"]
        declared: PlantModel | None = self.r["declared"]
        mv = self.move
        inc = loop.increments_per_unit
        n = int(round(mv.duration / loop.Ts))
        extra = ()
        if declared is not None and len(declared.output_names) > 1:
            extra = (declared.output_names[-1],)
        sig = ("reference", "position") + extra
        v_inc, a_inc = int(round(mv.velocity * inc)), int(round(mv.acceleration * inc))
        d_inc = int(round(mv.distance * inc))
        for nm, v in (("velocity", v_inc), ("acceleration", a_inc)):
            if not 1 <= v <= U32_MAX:
                raise ConfigError(f"move {nm} {v} increments/s^k does not fit UNSIGNED32 "
                                  f"(increments per unit {inc:g})")
        if c.state402() is not State402.OPERATION_ENABLED:
            self.settle(f"{label} move")
            c.enable(ModeOfOperation.PROFILE_POSITION)
        c.recorder_configure(sig, n, 1, int(RecorderTrigger.MOVE))
        c.recorder_arm()
        self.sync.advance(2, f"{label} move")
        demand = int(c.read(0x6062))
        c.start_move(demand + d_inc, v_inc, a_inc)
        self.run_until_recorded(n, f"{label} move")
        st = c.state402()
        if st is State402.OPERATION_ENABLED:
            # back to the start under the same set and hold there, enabled: the next
            # move (after a commit at standstill) starts at rest at the same place.
            # Disabling instead would let the arm coast away on its residual
            # oscillation, and the drive enables with zero controller memory (a
            # transient unless the position is 0).
            c.start_move(demand, v_inc, a_inc)
            self.sync.advance(self.cycles(mv.move_time + self.hold_s), f"{label} return")
        else:
            c.disable()
            raise ProtocolError(f"drive {c.node_id} left OPERATION ENABLED during the "
                                f"{label} move (state {st.name})")
        rec = c.recorder_upload()
        t = np.arange(rec.data.shape[0]) * rec.Ts
        r = rec.column("reference")
        y = rec.column("position")
        y_last = rec.column(extra[0]) if extra else None
        # the recorded move in plant units from the recorded start (demand is rounded)
        mv_used = replace(mv, distance=float(r[-1] - r[0])) if r[-1] != r[0] else mv
        yp = predict(model, STRUCTURE_OF[self.method], params, r)
        m = move_metrics(t, r, y, mv_used, y_last)
        # an identified model has the feedback only: its residual vibration is then
        # that of the feedback, not of the arm angle
        pm = move_metrics(t, r, yp[0], mv_used,
                          yp[-1] if y_last is not None and yp.shape[0] > 1 else None)
        err = prediction_error(y, yp[0], mv_used.distance)
        if y_last is not None and yp.shape[0] > 1:
            err = max(err, prediction_error(y_last, yp[-1], mv_used.distance))
        return MoveRecord(label, t, r, y, y_last, yp, m, pm, err)

    def baseline_step(self) -> Mapping[str, Any]:
        prev: ParamSet = self.r["previous"]
        loop: LoopConfig = self.r["loop"]
        if self.method == "pfc-sac":
            sq = self.run_square("before")
            self.r["square_before"] = sq
            return {"vibratory_rms": sq.metrics.vibratory_rms, "w_band": self.w_band,
                    "band_source": self.band_source,
                    "max_steady_state_error": sq.metrics.max_steady_state_error}
        m = self.run_move("before", dict(zip(loop.param_names, prev.values)))
        self.r["before"] = m
        return {"overshoot_pct": m.metrics.overshoot_pct,
                "residual_vibration": m.metrics.residual_vibration,
                "prediction_error": m.prediction_error}

    def write_step(self) -> Mapping[str, Any]:
        loop: LoopConfig = self.r["loop"]
        d: Design = self.r["design"]
        prev: ParamSet = self.r["previous"]
        vals = d.values(loop.param_names)
        self.new_id = prev.set_id + 1 if prev.set_id < U32_MAX else 1
        p = self.client.apply_set(self.new_id, vals)
        self.r["committed"] = p
        return {"set_id": p.set_id, "crc32": f"0x{p.crc32:08X}"}

    def verify_step(self) -> Mapping[str, Any]:
        d: Design = self.r["design"]
        if self.method == "pfc-sac":
            sq = self.run_square("after")
            self.r["square_after"] = sq
            before: SquareRun | None = self.r["square_before"]
            checks = sac_verdict(sq.metrics, self.verify_th,
                                 self.opts.sac_max_steady_state_error,
                                 before.metrics if before is not None else None)
            self.r["checks"] = checks
            out = {"vibratory_rms": sq.metrics.vibratory_rms, "w_band": self.w_band,
                   "w_antiresonance": self.w_model, "band_source": self.band_source,
                   "max_steady_state_error": sq.metrics.max_steady_state_error,
                   "passed": all(ch.passed for ch in checks)}
            if before is not None:
                out["vibration_ratio"] = before.metrics.vibratory_rms / max(
                    sq.metrics.vibratory_rms, 1e-300)
            return out
        m = self.run_move("after", d.params)
        self.r["after"] = m
        checks = verdict(m.metrics, m.prediction_error, self.verify_th,
                         self.r["before"].metrics if self.r["before"] is not None else None)
        self.r["checks"] = checks
        return {"overshoot_pct": m.metrics.overshoot_pct,
                "residual_vibration": m.metrics.residual_vibration,
                "settling_time": m.metrics.settling_time,
                "prediction_error": m.prediction_error,
                "passed": all(ch.passed for ch in checks)}

    def rollback(self) -> str:
        prev: ParamSet | None = self.r["previous"]
        if prev is None or prev.empty:
            self.client.disable()
            return "no previous set to restore: the new set stays active, not stored, " \
                   "drive disabled"
        rid = prev.set_id if prev.set_id >= 1 else self.new_id + 1
        for attempt in range(3):            # the link may be coming back
            try:
                p = self.client.apply_set(rid, prev.values)
                break
            except ServotwinTimeoutError:
                if attempt == 2:
                    raise
        if p.crc32 != prev.crc32:
            raise ProtocolError(f"rollback CRC 0x{p.crc32:08X} != previous 0x{prev.crc32:08X}")
        return f"previous set restored (id {p.set_id}, CRC 0x{p.crc32:08X})"

    # -------------------------------------------------------------- run
    def run(self) -> CommissionResult:
        committed = False
        try:
            self.step("discover", self.discover)
            self.step("model", self.model_step)
            self.step("design", self.design_step)
            self.step("predict", self.predict_step)
            if self.opts.baseline and not self.r["previous"].empty:
                self.step("baseline", self.baseline_step)
            try:
                self.step("write", self.write_step)
            except DriveAbortError as err:
                self.r["status"] = "rejected"
                self.r["reason"] = f"the drive refused the new set: {err}; the previous " \
                                   "set stays active"
                return self._finish()
            committed = True
            self.step("verify", self.verify_step)
            failed = [ch for ch in self.r["checks"] if not ch.passed]
            if failed:
                msg = self.rollback()
                committed = False
                self.r["status"] = "rejected"
                self.r["reason"] = "verification failed: " + "; ".join(
                    ch.text for ch in failed) + f"; {msg}"
                self.steps.append(StepRecord("rollback", 0.0, 0.0, {"result": msg}))
                return self._finish()

            def accept() -> Mapping[str, Any]:
                self.client.disable()
                if self.sync is not None:
                    self.sync.close()
                if self.opts.store:
                    self.client.store()
                self.r["stored"] = self.opts.store
                return {"stored": self.opts.store}

            self.step("accept", accept)
            committed = False
            self.r["status"] = "accepted"
            self.r["reason"] = "verified on the drive" + (" and stored (0x1010)"
                                                          if self.opts.store else "")
        except DriveRebootedError as err:
            self.r["status"] = "failed"
            self.r["reason"] = str(err)
            committed = False
        except (ServotwinError, DesignError) as err:
            self.r["status"] = "failed"
            self.r["reason"] = f"{type(err).__name__}: {err}"
            if committed:
                try:
                    self.r["reason"] += "; " + self.rollback()
                except ServotwinError as err2:
                    self.r["reason"] += f"; ROLLBACK FAILED: {err2}"
        return self._finish()

    def _finish(self) -> CommissionResult:
        try:                                    # leave the drive disabled, at rest
            if self.sync is not None and self.client.state402() in (
                    State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE):
                self.client.disable()
        except ServotwinError:
            pass
        if self.sync is not None:
            try:
                self.sync.close()
            except Exception:  # noqa: BLE001
                pass
        try:
            self.r["active"] = self.client.active_set()
        except ServotwinError:
            self.r["active"] = None
        self.client.close()
        stats = {"sdo_transfer_retries": self.client.transfer_retries,
                 "syncs_sent": self.sync.cycles_sent if self.sync else 0,
                 "syncs_resent": self.sync.syncs_resent if self.sync else 0,
                 "tpdos_lost": self.sync.tpdos_lost if self.sync else 0,
                 "simulated_s": self.sync.simulated_time if self.sync else 0.0,
                 "wall_s": sum(s.wall_s for s in self.steps)}
        return CommissionResult(checks=tuple(self.r.pop("checks")), steps=tuple(self.steps),
                                stats=stats, **self.r)


def commission(network: canopen.Network, node_id: int,
               options: CommissionOptions | None = None,
               progress: Progress | None = None) -> CommissionResult:
    """Commission drive ``node_id`` on ``network`` (see the module docstring).

    Never raises for what happens on the drive: the result's ``status`` is
    ``accepted``, ``rejected`` (the previous set is active, ``reason`` says why) or
    ``failed`` (an error; the previous set was committed back when the new one had
    become active). Bad options raise :class:`ConfigError` before anything is sent.
    """
    return _Session(network, node_id, options or CommissionOptions(), progress).run()
