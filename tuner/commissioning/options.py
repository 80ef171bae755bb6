"""What a commissioning run is asked to do: the options, and the defaults per method.

Pure: the CLI flags and the Zenoh ``TuneRequest`` map onto :class:`CommissionOptions`;
bad values raise :class:`~protocol.errors.ConfigError` before anything is sent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from protocol.errors import ConfigError, UnknownNameError
from protocol.plant import PlantModel
from protocol.schemas import TuneRequest, VerifyThresholds
from tuner.commissioning.design import METHODS
from tuner.commissioning.measure import MarginTolerance
from tuner.commissioning.quality import QualityThresholds
from tuner.commissioning.move import MoveSpec
from tuner.commissioning.sac import square_wave
from tuner.commissioning.velocity import METHOD as VELOCITY_METHOD
from tuner.design.constrained import DEFAULT_CONSTRAINTS, MarginConstraints
from tuner.design.ident import antiresonances, resonances
from tuner.design.uncertainty import DEFAULT_UNCERTAINTY, UncertaintySet


@dataclass(frozen=True)
class CommissionOptions:
    """What to do (the CLI flags and the Zenoh ``TuneRequest`` map onto this).

    Parameters
    ----------
    method : str, optional
        ``lpp-pzc``, ``pid-pzc`` or ``pfc-sac``; default from the drive's controller
        structure. ``velocity-pi`` with ``loop="velocity"`` (its default there).
    loop : str
        The loop commissioned: ``position`` (the set 0x2100, default) or ``velocity``
        (the velocity loop's set 0x2110 of PV / CSV, ``velocity-pi``, verified with a
        velocity step in PV; the model ``declared`` or a given one).
    velocity_step : float, optional
        The velocity loop's verification step [plant unit/s]; default 1, raised to 100
        times the velocity the noise floor shows (max(sigma, encoder step) / Ts) when
        the position loop holds the axis for a floor measurement.
    model : str or PlantModel
        ``"declared"``, ``"identify"`` or a model (e.g. read from a file); ``pfc-sac``
        takes ``declared`` or a model only.
    tau : float, optional
        LPP tau [s] (an override); default the fastest tau meeting ``constraints``
        on the model and stable over ``uncertainty``.
    radius : float, optional
        The older automatic rule (an override): the smallest tau whose determined
        poles stay inside this radius, (0, 1].
    pole : float, optional
        Triple pole of the PID design [rad/s] (an override); default the fastest pole
        meeting ``constraints``.
    constraints : MarginConstraints
        GM, PM, Ms and delay margin the automatic design (and the bootstrap set, on
        the worst corners of ``uncertainty``) must meet on the model
        (``docs/robust-design.md``).
    uncertainty : UncertaintySet
        The model error the automatic design must stay stable over.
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
    quality : QualityThresholds
        The model-quality gate (fit error, coherence, per-mode confidence, unsupported
        right-half-plane roots): a model past them is refused.
    ident_retries : int
        Further identifications when the gate refuses one, each with twice the
        excitation (up to ``ident_max_amplitude``) and twice the record (more Welch
        averages, up to the recorder's 200000 samples).
    ident_max_amplitude : float, optional
        Torque limit of the excitation [input unit] (default 4 x the first amplitude).
    params : Mapping[str, float], optional
        Use this set instead of the design (expert / test override).
    settle_s : float, optional
        Time the plant rests, disabled, before each move [s] (default per method).
    hold_s : float, optional
        A fixed hold, enabled, after each run instead of waiting until the axis is
        measured at rest [s].
    rest_s : float, optional
        At rest means: velocity and following error below the noise-floor limits over
        a window of this length [s] (default per method, :func:`default_settle`).
    rest_timeout_s : float
        Simulated time to wait for rest before the run fails [s].
    noise_samples : int
        Standstill record of the noise floor [samples].
    loop_margins : bool
        Measure GM / PM / Ms / delay margin of the new loop on the drive (excitation at
        the controller output, loop closed) and accept only when they meet
        ``constraints`` within ``margin_tolerance``.
    margin_tolerance : MarginTolerance
    margin_samples : int
        Record of the loop-margin experiment [samples] (one multisine period, Welch
        estimate).
    margin_amplitude : float, optional
        Excitation peak at the controller output [input unit] (default: the
        identification's).
    sdo_timeout, retries, sync_timeout : float, int, float
        Transport: SDO response timeout [s], whole-transfer retries, SYNC handshake
        timeout [s].
    torque_limit : float, optional
        The amplifier's peak command [plant input unit]; the tuner also reads the
        drive's max torque 0x6072 x rated torque 0x6076 and keeps the smaller. The
        identification's excitation stays within half of it, and the verify move is
        slowed until its predicted peak command stays within 80 % of it.
    upload_rereads : int
        A recorder capture whose CRC-32 fails is read again up to this many times
        before the job fails, [0, 10].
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
        Scale the SAC reference so that y_p settles on the command (docs/design-notes.md).
    sac_band : str
        Centre of the vibratory-input band: ``"measured"`` (the u_p spectral peak of the
        baseline run within 0.5-2x the declared anti-resonance; the declared one when no
        baseline runs) or ``"declared"`` (the declared model's anti-resonance).
    """

    method: str | None = None
    model: str | PlantModel = "declared"
    loop: str = "position"
    velocity_step: float | None = None
    tau: float | None = None
    radius: float | None = None
    pole: float | None = None
    constraints: MarginConstraints = DEFAULT_CONSTRAINTS
    uncertainty: UncertaintySet = DEFAULT_UNCERTAINTY
    verify: VerifyThresholds | None = None
    store: bool = True
    move: MoveSpec | None = None
    baseline: bool = True
    ident_samples: int = 8192
    ident_amplitude: float | None = None
    ident_order: int | None = None
    ident_seed: int = 1
    quality: QualityThresholds = QualityThresholds()
    ident_retries: int = 2
    ident_max_amplitude: float | None = None
    params: Mapping[str, float] | None = None
    settle_s: float | None = None
    hold_s: float | None = None
    rest_s: float | None = None
    rest_timeout_s: float = 10.0
    noise_samples: int = 1024
    loop_margins: bool = True
    margin_tolerance: MarginTolerance = MarginTolerance()
    margin_samples: int = 4096
    margin_amplitude: float | None = None
    sdo_timeout: float = 0.3
    retries: int = 4
    sync_timeout: float = 0.25
    upload_rereads: int = 3
    torque_limit: float | None = None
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
        if self.loop not in ("position", "velocity"):
            raise ConfigError(f"loop (={self.loop!r}) must be 'position' or 'velocity'")
        if self.loop == "velocity":
            if self.method is None:
                object.__setattr__(self, "method", VELOCITY_METHOD)
            elif self.method != VELOCITY_METHOD:
                raise ConfigError(f"method (={self.method!r}) designs a position loop set: "
                                  f"the velocity loop takes {VELOCITY_METHOD!r}")
            if self.model == "identify":
                raise ConfigError("model 'identify' is not supported for the velocity loop: "
                                  "commission the position loop with it (the plant is the "
                                  "same) and give the identified model file, or 'declared'")
            if self.velocity_step is not None and not (
                    isinstance(self.velocity_step, (int, float))
                    and not isinstance(self.velocity_step, bool)
                    and math.isfinite(self.velocity_step) and self.velocity_step != 0
                    and abs(self.velocity_step) <= 1e6):
                raise ConfigError(f"velocity_step (={self.velocity_step!r}) must be a "
                                  "non-zero number in [-1e6, 1e6] [plant unit/s]")
        elif self.method == VELOCITY_METHOD:
            raise ConfigError(f"method {VELOCITY_METHOD!r} commissions the velocity loop: "
                              "give loop 'velocity' (--loop velocity)")
        if self.method is not None and self.method not in METHODS + (VELOCITY_METHOD,):
            raise UnknownNameError(f"method (={self.method!r}) must be one of {list(METHODS)}")
        if isinstance(self.model, str) and self.model not in ("declared", "identify"):
            raise ConfigError(f"model (={self.model!r}) must be 'declared', 'identify' or a "
                              "plant model file")
        if not isinstance(self.model, (str, PlantModel)):
            raise ConfigError("model must be 'declared', 'identify' or a PlantModel")
        if self.radius is not None and not (isinstance(self.radius, (int, float))
                                            and 0 < self.radius <= 1):
            raise ConfigError(f"radius (={self.radius!r}) must be in (0, 1]")
        if self.tau is not None and not (isinstance(self.tau, (int, float))
                                         and math.isfinite(self.tau) and 0 < self.tau <= 10):
            raise ConfigError(f"tau (={self.tau!r}) must be in (0, 10] s")
        if self.tau is not None and self.radius is not None:
            raise ConfigError(f"tau (={self.tau!r}) and radius (={self.radius!r}) both "
                              "choose tau: give one of them")
        if self.pole is not None and not (isinstance(self.pole, (int, float))
                                          and math.isfinite(self.pole) and self.pole != 0):
            raise ConfigError(f"pole (={self.pole!r}) must be a finite non-zero number "
                              "[rad/s]")
        if not isinstance(self.constraints, MarginConstraints):
            raise ConfigError("constraints must be a MarginConstraints")
        for name, lo, hi in (("hold_s", 0.0, 100.0), ("rest_s", 1e-4, 100.0),
                             ("ident_max_amplitude", 1e-12, 1e12),
                             ("rest_timeout_s", 0.0, 1000.0),
                             ("margin_amplitude", 1e-12, 1e12),
                             ("torque_limit", 1e-12, 1e12)):
            v = getattr(self, name)
            if v is None and name != "rest_timeout_s":
                continue
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"{name} (={v!r}) must be a number in [{lo:g}, {hi:g}]")
        if isinstance(self.ident_retries, bool) or not isinstance(self.ident_retries, int) \
                or not 0 <= self.ident_retries <= 5:
            raise ConfigError(f"ident_retries (={self.ident_retries!r}) must be an integer "
                              "in [0, 5]")
        if not isinstance(self.quality, QualityThresholds):
            raise ConfigError("quality must be a QualityThresholds")
        for name, lo in (("noise_samples", 16), ("margin_samples", 256)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 200000:
                raise ConfigError(f"{name} (={v!r}) must be an integer in [{lo}, 200000] "
                                  "(the recorder's 0x2200:2 range)")
        if isinstance(self.ident_samples, bool) or not isinstance(self.ident_samples, int) \
                or not 256 <= self.ident_samples <= 200000:
            raise ConfigError(f"ident_samples (={self.ident_samples!r}) must be in "
                              "[256, 200000] (the recorder's 0x2200:2 range)")
        if self.method == "pfc-sac" and self.model == "identify":
            raise ConfigError("model 'identify' is not supported by method 'pfc-sac' "
                              "(the PD-closed paddle is not identified): use 'declared' or "
                              "a plant model file")
        if isinstance(self.upload_rereads, bool) or not isinstance(self.upload_rereads, int) \
                or not 0 <= self.upload_rereads <= 10:
            raise ConfigError(f"upload_rereads (={self.upload_rereads!r}) must be an "
                              "integer in [0, 10]")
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
    the margin constraints, verification thresholds, store and the pfc-sac square
    wave."""
    model: str | PlantModel = req.model if isinstance(req.model, str) else \
        PlantModel.from_dict(req.model)
    sq: dict[str, Any] = {} if req.square is None else {
        "sac_amplitude": req.square.amplitude, "sac_half_period_s": req.square.half_period_s,
        "sac_half_periods": req.square.half_periods}
    c = {} if req.constraints is None else dict(req.constraints)
    constraints = MarginConstraints(**{**DEFAULT_CONSTRAINTS.as_dict(), **c})
    return CommissionOptions(method=req.method, model=model, tau=req.tau,
                             radius=req.radius, constraints=constraints, verify=req.verify,
                             store=req.store, **sq)


def ident_record(Ts: float, samples: int, modes_hz: list[float], integrating: bool,
                 amplitude: float) -> int:
    """The identification record: ``samples``, doubled (up to the recorder's 200000)
    until the multisine band starts a factor 3 below every declared mode, instead of
    refusing a mode below the band."""
    from tuner.design.excitation_plan import plan_excitation

    n = samples
    while True:
        try:
            plan_excitation(Ts, n, "integrating" if integrating else "stable", amplitude,
                            kind="multisine", n_periods=1, phase="random",
                            modes_hz=modes_hz)
            return n
        except ConfigError as err:
            if "not resolved" not in str(err) or n >= 200000:
                raise
            n = min(2 * n, 200000)


def ident_attempts(amplitude: float, samples: int, retries: int,
                   max_amplitude: float | None) -> list[tuple[float, int]]:
    """(excitation amplitude, record samples) of the first identification and of each
    retry: twice the amplitude (at most ``max_amplitude``, default 4 x the first) and
    twice the record (at most 200000 samples) each time; a retry that would repeat the
    previous experiment is left out."""
    cap = max_amplitude if max_amplitude is not None else 4.0 * amplitude
    out = [(min(amplitude, cap), samples)]
    for _ in range(retries):
        a, n = out[-1]
        nxt = (min(2.0 * a, cap), min(2 * n, 200000))
        if nxt == out[-1]:
            break
        out.append(nxt)
    return out


def default_thresholds(method: str) -> VerifyThresholds:
    """Verification limits per method (lens: <= 1 % overshoot; arm: <= 10 %)."""
    if method == "pid-pzc":
        return VerifyThresholds(max_overshoot_pct=10.0, max_prediction_error=0.2)
    if method == "pfc-sac":          # square wave: vibratory input not worse than before
        return VerifyThresholds(max_overshoot_pct=100.0, min_vibration_ratio=1.0)
    if method == VELOCITY_METHOD:    # the velocity step (the design allows 5 %)
        return VerifyThresholds(max_overshoot_pct=5.0, max_prediction_error=0.2)
    return VerifyThresholds(max_overshoot_pct=1.0, max_prediction_error=0.2)


def default_move(method: str, Ts: float) -> MoveSpec:
    """The verification move: lens a near step (1 unit in 4 samples), arm Fig. 21's
    trapezoid (0.5 rad, 5 rad/s, 100 rad/s^2)."""
    if method == "pid-pzc":
        return MoveSpec(0.5, 5.0, 100.0, duration=0.6)
    t = 4 * Ts
    a = 4.0 / (t * t)
    return MoveSpec(1.0, a * t, a, duration=300 * Ts)


#: the rest window covers this many periods of the slowest lightly damped mode
REST_PERIODS = 3.0
#: ... but no more than this [s]
REST_WINDOW_MAX = 1.0


def rest_window(method: str, model: PlantModel | None) -> float:
    """The window over which the axis must be measured at rest [s]: the method's
    (:func:`default_settle`), widened to :data:`REST_PERIODS` periods of the model's
    slowest lightly damped resonance or anti-resonance (a closed loop rings near
    them), at most :data:`REST_WINDOW_MAX`. A window shorter than one period of a
    residual ring reads the ring as a drift, and the noise keeps such a ring alive on
    a lightly damped axis (docs/autotune.md, "At rest")."""
    base = default_settle(method)[1]
    if model is None or base == 0.0:
        return base
    f = [m.f_hz for m in resonances(model) + antiresonances(model) if m.f_hz > 0]
    if not f:
        return base
    return max(base, min(REST_WINDOW_MAX, REST_PERIODS / min(f)))


def default_settle(method: str) -> tuple[float, float]:
    """(rest disabled before the first enable, the window over which the axis must be
    measured at rest after each run -- or the fixed hold when ``hold_s`` asks for one)
    [s].

    The drive stays enabled from the first move to the end: each move returns to its
    start and holds there, the commit happens at standstill, and the next move starts
    at rest at the same place, as the prediction assumes. "At rest" is measured
    (:func:`tuner.commissioning.measure.rest_check` over the window, until
    ``rest_timeout_s``): the arm over 0.2 s (three periods of its 16.5 Hz
    anti-resonance), the lens over 20 ms. The square wave rests 0.1 s and holds nothing
    (each run ends disabled)."""
    if method == "pfc-sac":
        return (0.1, 0.0)
    return (0.3, 0.2) if method in ("pid-pzc", VELOCITY_METHOD) else (0.1, 0.02)
