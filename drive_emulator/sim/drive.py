"""`ServoDrive`: one emulated drive, pure (no bus, no clock, no files).

Plant (exact ZOH at Ts) + digital servo loop + computation delay line + trajectory
generator + excitation generator + recorder, advanced by explicit servo samples. This is
the contract the CANopen node builds on (docs/drive-node.md)::

    drive = ServoDrive(DriveConfig(plant="lens", structure="lpp", params={...}))
    drive.enable()                       # or drive.enabled = True
    drive.step(1.0)                      # / start_move(target, v_max, a_max) / ...
    sig = drive.advance(20000)           # dict name -> np.ndarray, one value per sample
    cyc = drive.advance_cycle()          # k = cycle_ratio samples -> CycleResult

Attributes
----------
Ts : float                 servo sample period [s]
cycle_ratio : int          servo samples per communication cycle (k)
delay_samples : int        declared computation delay controller -> plant input [samples]
sim_delay_samples : int    the delay the simulated loop runs (declared + true plant's extra)
structure : str            active controller structure ("lpp", "pid", "sac")
nominal_model : PlantModel the model the drive declares (for the master to design with),
                           at the drive's Ts and delay; with ``minor_pd`` the paddle
                           model with the minor PD loop closed (input u_p)
plant_model : PlantModel   the model actually simulated (the true plant: perturbed, or
                           a --true-plant model)
plant : DiscretePlant      its exact ZOH at Ts
sample_index : int         servo samples run so far (= index of the next sample)
enabled : bool             settable; False: command 0, controller reset, reference
                           tracks the actual position
move_done : bool           the trajectory (move, quick stop, square cycles) has finished
reference : float          the trajectory's reference at the next sample
position_actual : float    last measured position
active_params : Mapping[str, float] | None
excitation : ExcitationGenerator   configure(kind="chirp"|"multisine", f0, f1, amplitude,
                                   point="torque"|"reference", duration_s, seed, sweep=
                                   "linear"|"log", phases="random"|"schroeder", period_s);
                                   start() -> start sample; stop(); active
recorder : Recorder        configure(signals, length, decimation=1, trigger="now"|"move"|
                           "excitation", pre_trigger=0); state (RecorderState IDLE/ARMED/
                           TRIGGERED/DONE); data() -> dict incl. "sample_index"; disarm()
signal_names : tuple[str, ...]

Methods
-------
advance(n) -> dict[str, ndarray]        n servo samples, every signal
advance_cycle() -> CycleResult          cycle_ratio samples, the last values
enable() / disable()                    (or ``enabled = True/False``)
set_position_setpoint(x)                CSP: held reference, no recorder trigger
step(target)                            reference step ("move" trigger)
start_move(target, v_max, a_max)        PP: trapezoidal profile ("move" trigger)
start_trajectory(traj)                  Square, Ramp, Trapezoid, ... ("move" trigger)
quick_stop(decel)                       ramp the reference velocity down to zero
set_disturbance(d)                      held load disturbance at the plant input
param_names(structure=None) -> tuple[str, ...]
validate_params(params, structure=None) ConfigError / UnknownNameError naming the value,
                                        DesignError "closed loop unstable on the
                                        declared model: max |pole| = ..."
apply_params(params, structure=None)    validated whole, then swapped in at once (every
                                        call happens between two samples)
arm_recorder()                          arm at the next sample
state_vector() -> ndarray               [plant states, delay line, controller states]

Signals (advance() and the recorder)
------------------------------------
``reference``   total position reference r[k] (trajectory + reference-point excitation)
``position``    measured feedback ym[k] (with noise and encoder quantisation)
``error``       r - ym (the following error)
``command``     torque command after saturation, as it enters the delay line
``plant_input`` the command that reaches the plant at k (``command`` delayed n samples)
``excitation``  the excitation value at k (either point)
``u_p``         with a minor PD loop only: the outer law's output u_p ahead of the PD loop
                (recorded for per-sample laws such as ``sac``; NaN for linear laws)
and each plant output by its PlantModel name (``lens_position``, ``motor_angle``,
``arm_angle``, ``theta_1``, ``theta_2``, ...): true values, no noise, no quantisation.

Timing and atomicity: every call happens between two samples. ``apply_params`` validates
the whole set once (finite values; the eigenvalues of the realised loop with its delay
on the declared model) and swaps it in, atomically: the next sample (the next
``advance``) runs it, taking over the loop bumplessly (the command continues, the new
set's non-integrator states start at rest). The drive holds no staged set of its own:
staging is the CANopen node's (0x2100 / 0x2106, committed by 0x2102). ``advance`` is
deterministic for a given seed.

Saturation and anti-windup: ``command = clip(u, -torque_limit, torque_limit)``; the
controller's integrator states are held in every saturated sample (integrator clamping,
:mod:`drive_emulator.control.base`).

Fast path: when the structure is linear and no encoder quantisation is configured, blocks
of samples run as one LTI closed loop (:class:`drive_emulator.sim.kernel.LiftedLoop`);
if the torque command would leave the limits, the samples from the first violation run
on the exact per-sample kernel, then the fast path resumes. Both agree to rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from drive_emulator.control.base import (LinearRealization, get_structure, rest_state,
                                         structure_names)
from drive_emulator.control.excitation import ExcitationGenerator
from drive_emulator.control.minor_pd import MinorPD, cascade, pd_realization
from drive_emulator.control.trajectory import (Hold, Ramp, Segment, Stop, Trajectory,
                                               Trapezoid, VelocityRamp)
from drive_emulator.plants.discrete import DiscretePlant, discretize_zoh, plant_model
from drive_emulator.plants.perturb import Perturbation
from drive_emulator.sim.kernel import (KernelFlags, LiftedLoop, build_kernel,
                                       check_stability, closed_loop, zero_realization)
from drive_emulator.sim.recorder import Recorder
from protocol.catalog import PaddleParams
from protocol.errors import ConfigError, DesignError, require_finite, require_positive
from protocol.plant import PlantModel
from protocol.od import RECORDER_DRIVE_SIGNALS, plant_output_signal

__all__ = ["DriveConfig", "ServoDrive", "CycleResult"]

BASE_SIGNALS = tuple(s for s in RECORDER_DRIVE_SIGNALS if s != "u_p")
#: The loops a drive closes (``ServoDrive.set_loop``): the position loop (the set of
#: ``structure``), the velocity loop (the ``velocity-pi`` set) and the torque "loop"
#: (the torque demand goes to the plant: the current loop is ideal).
LOOPS = ("position", "velocity", "torque")
#: u = r: the torque loop's realisation
_TORQUE = LinearRealization(Ac=np.zeros((0, 0)), Bc=np.zeros((0, 3)), Cc=np.zeros(0),
                            Dc=np.array([1.0, 0.0, 0.0]), hold=np.zeros(0),
                            fb_num=np.zeros(1), fb_den=np.ones(1))
FAST_WINDOW = 2048    # samples per fast-path attempt (small: stays in single-threaded BLAS)
SLOW_SPAN = 1024      # samples on the exact kernel after a saturation


@dataclass(frozen=True)
class DriveConfig:
    """Configuration of one emulated drive.

    Parameters
    ----------
    plant : str or PlantModel
        Catalog name (see :mod:`drive_emulator.plants.discrete`) or a model.
    variant : str, optional
        Catalog variant (``"exact"``, ``"P1"``, ``"L=0.435"``).
    overrides : mapping
        Physical parameters of the SIMULATED plant (perturbation, e.g. ``{"L": 0.435}``).
    structure : str
        Controller structure ("lpp", "pid"; "sac" when its module is installed).
    params : mapping, optional
        Initial controller parameter set (validated like ``apply_params``).
    velocity_params : mapping, optional
        Initial velocity loop set (``velocity-pi``; only on an integrating plant).
    Ts : float, optional
        Servo sample period [s] (default: the plant model's).
    delay_samples : int, optional
        Computation delay [samples] (default: the plant model's).
    cycle_ratio : int
        Servo samples per communication cycle.
    torque_limit : float, optional
        |command| <= torque_limit [plant input unit]; None: no saturation.
    encoder_counts_per_rev : int, optional
        Quantisation 2 pi / counts [rad] of the feedback.
    encoder_resolution : float, optional
        Quantisation step of the feedback [output unit] (instead of counts per rev).
    noise_std : float
        Standard deviation of additive feedback noise [output unit].
    seed : int
        Seed of the noise generator (numpy ``default_rng``).
    nominal : PlantModel, optional
        The declared model; default: the catalog plant WITHOUT ``overrides`` (or the
        ``plant`` model itself). The loop's Ts and delay are the declared model's.
    perturbation : Perturbation, optional
        Applied to the simulated plant only (after ``overrides``): a model error the
        drive does not declare (:mod:`drive_emulator.plants.perturb`). Its extra delay,
        like a true plant whose ``delay_samples`` exceed the declared one, lengthens
        the simulated delay line, not the declared delay.
    minor_pd : bool or MinorPD
        Paddle minor PD loop inside the drive (True: kp, kd of the plant's catalog
        parameters, tau = 1 ms).
    fast_path : bool
        Allow the block-wise LTI path (False: every sample on the exact kernel; the
        results agree to rounding, this is for verification).
    """

    plant: str | PlantModel = "lens"
    variant: str | None = None
    overrides: Mapping[str, float] = field(default_factory=dict)
    structure: str = "lpp"
    params: Mapping[str, float] | None = None
    velocity_params: Mapping[str, float] | None = None
    Ts: float | None = None
    delay_samples: int | None = None
    cycle_ratio: int = 10
    torque_limit: float | None = None
    encoder_counts_per_rev: int | None = None
    encoder_resolution: float | None = None
    noise_std: float = 0.0
    seed: int = 0
    nominal: PlantModel | None = None
    perturbation: Perturbation | None = None
    minor_pd: bool | MinorPD = False
    fast_path: bool = True


@dataclass(frozen=True)
class CycleResult:
    """Last values of one communication cycle."""

    sample_index: int                 # index of the next sample after the cycle
    position_actual: float            # measured feedback
    following_error: float            # reference - position
    command: float                    # torque command after saturation
    reference: float
    outputs: Mapping[str, float]      # true plant outputs by name
    move_done: bool
    plant_input: float = 0.0          # the command reaching the plant (after the delay)
    demand_velocity: float = 0.0      # velocity of the demand at the next sample
    saturated: bool = False           # the command hit the torque limit in this cycle


def _check_same_units(true: PlantModel, declared: PlantModel) -> None:
    """The true and the declared plant must agree on the units of input and feedback."""
    for what, a, b in (("input_unit", true.input_unit, declared.input_unit),
                       ("output_units[0]", true.output_units[0], declared.output_units[0])):
        if a and b and a != b:
            raise ConfigError(f"true plant {what} (={a!r}) must equal the declared plant's "
                              f"(={b!r})")


def _int_in(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ConfigError(f"{name} (={v!r}) must be an integer in [{lo}, {hi}]")
    return int(v)


class ServoDrive:
    """One emulated drive (see the module docstring for the whole API)."""

    def __init__(self, config: DriveConfig) -> None:
        cfg = config
        if not isinstance(cfg, DriveConfig):
            raise ConfigError(f"config must be a DriveConfig, got {type(cfg).__name__}")
        if isinstance(cfg.plant, PlantModel):
            if cfg.variant or cfg.overrides:
                raise ConfigError(f"variant (={cfg.variant!r}) and overrides "
                                  f"(={dict(cfg.overrides)!r}) apply to catalog plants only, "
                                  "not to a PlantModel")
            model = cfg.plant
            nominal = cfg.nominal if cfg.nominal is not None else model
        else:
            model = plant_model(cfg.plant, cfg.variant, cfg.overrides)
            nominal = cfg.nominal if cfg.nominal is not None else \
                plant_model(cfg.plant, cfg.variant, {})
        if cfg.perturbation is not None:
            model = cfg.perturbation.apply(model)
        _check_same_units(model, nominal)
        # the loop (Ts, delay) is the declared one; the true plant's delay beyond the
        # declared model's is extra delay the drive does not know of
        Ts = nominal.Ts if cfg.Ts is None else require_positive("Ts", cfg.Ts)
        if not 1e-6 <= Ts <= 1.0:
            raise ConfigError(f"Ts (={Ts!r}) must be in [1e-06, 1] s")
        n = nominal.delay_samples if cfg.delay_samples is None else \
            _int_in("delay_samples", cfg.delay_samples, 0, 1000)
        n_sim = n + model.delay_samples - nominal.delay_samples
        if n_sim < 0:
            raise ConfigError(f"the true plant's delay_samples (={model.delay_samples}) "
                              f"leaves a negative loop delay with the declared "
                              f"{nominal.delay_samples}")
        self.config = cfg
        self.Ts = Ts
        self.delay_samples = n
        self.sim_delay_samples = n_sim
        self.cycle_ratio = _int_in("cycle_ratio", cfg.cycle_ratio, 1, 1_000_000)
        self.plant_model = model
        self.plant: DiscretePlant = discretize_zoh(model, Ts)
        if min(n, n_sim) == 0 and self.plant.Dd[0, 0] != 0.0:
            raise ConfigError("a plant with direct feedthrough (D != 0) needs delay_samples "
                              ">= 1 (otherwise the loop is algebraic)")
        self._nominal_torque = nominal.with_timing(Ts=Ts, delay_samples=n)
        self._nominal_plant = discretize_zoh(self._nominal_torque, Ts)
        # quantisation / noise / limits
        if cfg.encoder_counts_per_rev is not None and cfg.encoder_resolution is not None:
            raise ConfigError("give encoder_counts_per_rev or encoder_resolution, not both")
        self._res: float | None = None
        if cfg.encoder_counts_per_rev is not None:
            cpr = _int_in("encoder_counts_per_rev", cfg.encoder_counts_per_rev, 1, 2 ** 40)
            self._res = 2.0 * math.pi / cpr
        elif cfg.encoder_resolution is not None:
            self._res = require_positive("encoder_resolution", cfg.encoder_resolution)
        self._limit = None if cfg.torque_limit is None else \
            require_positive("torque_limit", cfg.torque_limit)
        try:
            ns = float(cfg.noise_std)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"noise_std (={cfg.noise_std!r}) must be a number") from err
        if not math.isfinite(ns) or ns < 0.0:
            raise ConfigError(f"noise_std (={cfg.noise_std!r}) must be finite and >= 0")
        self._noise_std = ns
        if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, (int, np.integer)):
            raise ConfigError(f"seed (={cfg.seed!r}) must be an integer")
        self._rng = np.random.default_rng(int(cfg.seed))
        # minor PD
        self._pd: MinorPD | None
        if cfg.minor_pd is True:
            # the PD gains are the drive's: the simulated plant's (0x2001 may change
            # them), else the declared model's (a true plant file need not carry them)
            pp = model.params if {"kp", "kd"} <= set(model.params) else nominal.params
            if not {"kp", "kd"} <= set(pp):
                raise ConfigError("minor_pd=True needs a plant with catalog kp, kd (paddle); "
                                  "pass a MinorPD(kp, kd, tau)")
            self._pd = MinorPD(kp=pp["kp"], kd=pp["kd"], tau=1e-3)
        elif cfg.minor_pd is False or cfg.minor_pd is None:
            self._pd = None
        elif isinstance(cfg.minor_pd, MinorPD):
            self._pd = cfg.minor_pd
        else:
            raise ConfigError(f"minor_pd (={cfg.minor_pd!r}) must be a bool or a MinorPD")
        self._declared = self._declare(nominal)
        # state
        self.sample_index = 0
        self._xp = np.zeros(self.plant.n_states)
        self._dl = np.zeros(n_sim)
        self._xc = np.zeros(0)
        self._enabled = False
        self._dist = 0.0
        self._traj: Trajectory = Hold(0.0)
        self._traj_start = 0
        self._last: dict[str, float] = {}
        # recorder names of the plant outputs (renamed where a drive signal has the name)
        self.output_names = tuple(plant_output_signal(nm) for nm in self.plant.output_names)
        # u_p: the outer law's output ahead of the minor PD loop (the paddle's "vibratory
        # input" of Tanemura-Chida); recorded for per-sample laws (sac), NaN otherwise
        self.signal_names = BASE_SIGNALS + (("u_p",) if self._pd is not None else ()) \
            + tuple(self.output_names)
        self._ext_out: list[float] = []
        self.excitation = ExcitationGenerator(Ts, lambda: self.sample_index,
                                              self._on_excitation)
        self.recorder = Recorder(self.signal_names)
        # controller
        self.structure = ""
        self.active_params: Mapping[str, float] | None = None
        self._ctrl: Any = None            # LinearRealization or per-sample law
        self._real: LinearRealization = zero_realization()
        self._compiled: dict[Any, Any] = {}
        self._set_structure_only(cfg.structure)
        # the loops: position (the set above), velocity (its own set), torque
        self.loop = "position"
        self.velocity_structure = "velocity-pi"
        self.velocity_params: Mapping[str, float] | None = None
        self._vreal: LinearRealization | None = None
        self._torque_demand = 0.0          # the torque loop's reference
        self._torque_offset = 0.0          # added to the command of every loop
        self._takeover = False             # a loop switch: new states at the next sample
        self.saturated = False
        self.integrating = self._declared.integrating
        self.acceleration_per_input = self._declared.acceleration_per_input
        if cfg.params is not None:
            self.apply_params(cfg.params, cfg.structure)
        if cfg.velocity_params is not None:
            self.apply_params(cfg.velocity_params, self.velocity_structure)
        y = self.plant.Cd @ self._xp
        self._last = {"position": float(self._measure_scalar(y[0])), "reference": 0.0,
                      "error": 0.0, "command": 0.0, "velocity": 0.0, "additive": 0.0}
        self._last.update({nm: float(v) for nm, v in zip(self.output_names, y)})
        self._traj = Hold(self._last["position"])

    # ------------------------------------------------------------------ model
    def _declare(self, nominal: PlantModel) -> PlantModel:
        if self._pd is not None and "J1" in nominal.params:
            p = replace(PaddleParams.from_params(nominal.params), kp=self._pd.kp,
                        kd=self._pd.kd)
            A, B, C, D = (tuple(tuple(float(x) for x in row) for row in M) for M in p.ss())
            return PlantModel(name=nominal.name, variant=nominal.variant, Ts=self.Ts,
                              delay_samples=self.delay_samples, A=A, B=B, C=C, D=D,
                              input_unit="rad", output_units=nominal.output_units,
                              output_names=nominal.output_names,
                              params={**nominal.params, **p.__dict__},
                              description=nominal.description + ", with minor PD loop")
        return self._nominal_torque

    @property
    def nominal_model(self) -> PlantModel:
        """The declared model at the drive's Ts and delay (with the minor PD loop closed
        when the drive runs one)."""
        return self._declared

    # ------------------------------------------------------------------ params
    def _set_structure_only(self, structure: str) -> None:
        if get_structure(structure).loop != "position":  # raises UnknownNameError
            raise ConfigError(f"structure {structure!r} is the velocity loop's; the drive's "
                              f"structure is a position loop's ({self._position_names()})")
        self.structure = structure

    @staticmethod
    def _position_names() -> str:
        from protocol.paramset import Structure as ParamStructure

        return ", ".join(s.label for s in ParamStructure if s.loop.value == "position")

    def param_names(self, structure: str | None = None) -> tuple[str, ...]:
        """The complete parameter set of ``structure`` (default: the active one)."""
        return get_structure(structure or self.structure).param_names

    def _build(self, params: Mapping[str, float], structure: str) -> Any:
        s = get_structure(structure)
        s.validate(params, self.Ts)
        ctrl = s.build(params, self.Ts)
        if s.loop == "velocity":
            if not self.integrating:
                raise DesignError(
                    f"a velocity loop set needs a plant whose position integrates; the "
                    f"declared {self._declared.name!r} is held by a spring (finite DC "
                    "gain): its velocity modes run through the position loop")
            check_stability(ctrl, self._nominal_plant, self.delay_samples, free=1)
            return ctrl
        if s.kind == "linear":
            real = cascade(ctrl, self._pd, self.Ts) if self._pd is not None else ctrl
            check_stability(real, self._nominal_plant, self.delay_samples)
            return real
        return ctrl

    def validate_params(self, params: Mapping[str, float], structure: str | None = None
                        ) -> None:
        """Check a whole set without staging it.

        Raises
        ------
        ConfigError / UnknownNameError
            Missing, unknown, non-finite or out-of-range value (named).
        DesignError
            ``closed loop unstable on the declared model: max |pole| = ...``.
        """
        self._build(params, structure or self.structure)

    def apply_params(self, params: Mapping[str, float], structure: str | None = None
                     ) -> None:
        """Validate the whole set (once) and swap it in, atomically: the next sample runs
        it. Nothing changes when validation fails."""
        st = structure or self.structure
        ctrl = self._build(params, st)   # raises before anything is touched
        values = {str(k): float(v) for k, v in params.items()}
        if get_structure(st).loop == "velocity":
            self._activate_velocity(values, ctrl)
        else:
            self._activate(st, values, ctrl)

    def _activate_velocity(self, params: Mapping[str, float], ctrl: LinearRealization
                           ) -> None:
        self.velocity_params = params
        self._vreal = ctrl
        self._compiled.clear()
        if self.loop == "velocity":
            self._takeover = self._enabled
            if not self._enabled:
                self._xc = np.zeros(ctrl.n_states)

    def _activate(self, st: str, params: Mapping[str, float], ctrl: Any) -> None:
        same = st == self.structure and self.active_params is not None
        self.structure = st
        self.active_params = params
        self._compiled.clear()
        position = self.loop == "position"    # else the set waits for its loop
        if isinstance(ctrl, LinearRealization):
            if position:
                self._xc = self._takeover_state(ctrl) if self._enabled else \
                    np.zeros(ctrl.n_states)
            self._real = ctrl
            self._ctrl = ctrl
        else:
            if hasattr(ctrl, "reset"):
                ctrl.reset()
            self._ctrl = ctrl
            self._real = self._per_sample_real()
            if position and (self._xc.size != self._real.n_states or not same):
                self._xc = np.zeros(self._real.n_states)

    def _takeover_state(self, real: LinearRealization) -> np.ndarray:
        """The new set's controller state when it takes over an enabled loop: the state
        that keeps the last command for the last reference and measurement with every
        non-integrator state at rest (:func:`drive_emulator.control.base.rest_state`).

        A set committed at standstill then starts exactly where its design has the loop
        at rest, whatever the old set's states were (keeping those, as numbers in
        another set's coordinates, kicked the axis: a transient proportional to the
        position, and to r / (1 + az) through the feedforward)."""
        L = self._last
        exc = L.get("excitation", 0.0) if self.excitation.point == "torque" else 0.0
        u = L.get("command", 0.0) - exc
        x = rest_state(real, np.array([L.get("reference", 0.0), L["position"], 0.0]), u)
        return x if np.all(np.isfinite(x)) else np.zeros(real.n_states)

    def _per_sample_real(self) -> LinearRealization:
        """The linear part around a per-sample law: the minor PD loop, or u = v."""
        return pd_realization(self._pd, self.Ts) if self._pd is not None else \
            LinearRealization(Ac=np.zeros((0, 0)), Bc=np.zeros((0, 3)), Cc=np.zeros(0),
                              Dc=np.array([0.0, 0.0, 1.0]), hold=np.zeros(0),
                              fb_num=np.zeros(1), fb_den=np.ones(1))

    # ------------------------------------------------------------------ loops
    def _loop_real(self) -> LinearRealization:
        """The realisation of the loop that runs now."""
        if self.loop == "velocity":
            assert self._vreal is not None, "set_loop checks the velocity set"
            return self._vreal
        if self.loop == "torque":
            return _TORQUE
        return self._real

    @property
    def has_velocity_params(self) -> bool:
        return self.velocity_params is not None

    def set_loop(self, loop: str) -> None:
        """Close ``loop`` (``position``, ``velocity``, ``torque``) from the next sample;
        while enabled the new loop takes over bumplessly (its states are set so that the
        command continues, :func:`drive_emulator.control.base.rest_state`). The
        trajectory is kept: a mode sets its own after the switch.

        Raises
        ------
        ConfigError
            Unknown loop, or the velocity loop without a velocity set.
        """
        if loop not in LOOPS:
            raise ConfigError(f"loop (={loop!r}) must be one of {list(LOOPS)}")
        if loop == "velocity" and self._vreal is None:
            raise ConfigError("cannot close the velocity loop: no velocity-pi set applied")
        if loop == self.loop:
            return
        if self.loop == "torque":
            # the torque loop tracks no demand: the new loop's starts where the axis is,
            # moving as it moves
            x, v = self._last["position"], self._last.get("velocity", 0.0)
            self._set_traj(Ramp(x, v) if v else Hold(x), event=False)
        self.loop = loop
        if self._enabled:
            self._takeover = True
        else:
            self._xc = np.zeros(self._loop_real().n_states)

    def _take_over(self, r: float) -> None:
        """The new loop's states: the last command continues (see :meth:`set_loop`)."""
        self._takeover = False
        real = self._loop_real()
        L = self._last
        u = L.get("command", 0.0) - L.get("additive", 0.0)
        x = rest_state(real, np.array([r, L["position"], 0.0]), u)
        self._xc = x if np.all(np.isfinite(x)) else np.zeros(real.n_states)
        if self.loop == "position" and self._ctrl is not None and \
                not isinstance(self._ctrl, LinearRealization) and hasattr(self._ctrl, "reset"):
            self._ctrl.reset()

    def set_torque_limit(self, limit: float | None) -> None:
        """The limit of the command besides the configured one (0x6072) [input unit];
        None: the configured limit alone."""
        cfg = self.config.torque_limit
        if limit is None:
            self._limit = cfg
            return
        lim = require_positive("torque limit", limit)
        self._limit = lim if cfg is None else min(float(cfg), lim)

    @property
    def torque_limit(self) -> float | None:
        """|command| <= this [input unit] (None: no limit)."""
        return self._limit

    def set_torque_setpoint(self, torque: float) -> None:
        """The torque loop's reference from the next sample [input unit]."""
        self._torque_demand = require_finite("torque", torque)

    def set_torque_offset(self, torque: float) -> None:
        """Added to the command of every loop (feedforward) [input unit]."""
        self._torque_offset = require_finite("torque offset", torque)
    # ------------------------------------------------------------------ modes
    @property
    def enabled(self) -> bool:
        return self._enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        if on:
            self.enable()
        else:
            self.disable()

    def enable(self) -> None:
        """Close the loop bumplessly: reference held at the actual position, controller state
        that of a loop at rest there (zero command), see :meth:`_bumpless_state`.

        Raises
        ------
        ConfigError
            No controller parameter set has been applied.
        """
        if self._enabled:
            return
        if self.active_params is None:
            raise ConfigError("cannot enable: no controller parameter set applied")
        x0 = self._last["position"]
        self._takeover = False
        if self.loop == "position":
            self._xc = self._bumpless_state(self._real, x0)
        elif self.loop == "velocity":
            self._xc = rest_state(self._loop_real(), np.array([0.0, x0, 0.0]), 0.0)
        else:
            self._xc = np.zeros(0)
        if self._ctrl is not None and not isinstance(self._ctrl, LinearRealization) and \
                hasattr(self._ctrl, "reset"):
            self._ctrl.reset()
        self._enabled = True
        self._set_traj(Hold(self._last["position"]), event=False)

    @staticmethod
    def _bumpless_state(real: LinearRealization, x0: float) -> np.ndarray:
        """Controller state of a loop at rest at r = y = x0 with zero output.

        Enabling at a position x0 != 0 with zeroed controller memory kicks the plant
        (a 2DOF PID gives u = -Kp x0 (alpha + Kd beta / T) in the first sample). A drive
        enables bumplessly: :func:`drive_emulator.control.base.rest_state` for
        w = [x0, x0, 0] and u = 0; zero state when that has no exact solution (no
        integrator to hold the output at 0) or x0 = 0.
        """
        n = real.n_states
        if n == 0 or x0 == 0.0 or not math.isfinite(x0):
            return np.zeros(n)
        w = np.array([x0, x0, 0.0])
        xc = rest_state(real, w, 0.0)
        resid = np.r_[(np.eye(n) - real.Ac) @ xc - real.Bc @ w, real.Cc @ xc + real.Dc @ w]
        if not np.allclose(resid, 0.0, rtol=0.0,
                           atol=1e-9 * abs(x0) * max(1.0, float(np.abs(real.Bc).max()),
                                                     float(np.abs(real.Dc).max()))):
            return np.zeros(n)
        return xc

    def disable(self) -> None:
        """Open the loop: command 0 (pending commands in the delay line dropped)."""
        self._enabled = False
        self._takeover = False
        self._dl[:] = 0.0
        self._xc = np.zeros(self._loop_real().n_states)

    def _set_traj(self, traj: Trajectory, event: bool) -> None:
        self._traj = traj
        self._traj_start = self.sample_index
        if event:
            self.recorder.notify("move", self.sample_index)

    def _traj_time(self) -> float:
        return (self.sample_index - self._traj_start) * self.Ts

    @property
    def reference(self) -> float:
        """The trajectory's reference at the next sample (without excitation)."""
        return float(self._traj.position(np.array([self._traj_time()]))[0])

    def step(self, target: float) -> None:
        """A reference step to ``target`` at the next sample ("move" trigger)."""
        self._set_traj(Hold(target), event=True)

    def start_move(self, target: float, v_max: float, a_max: float,
                   d_max: float | None = None) -> None:
        """PP: trapezoidal profile from the current reference to ``target`` (``d_max``
        the deceleration, default ``a_max``)."""
        x0 = self.reference
        try:
            distance = float(target) - x0
        except (TypeError, ValueError) as err:
            raise ConfigError(f"target (={target!r}) must be a real number") from err
        self._set_traj(Trapezoid(x0, distance, v_max, a_max, d_max), event=True)

    def jog(self, velocity: float, accel: float, decel: float) -> None:
        """PV: ramp the demand velocity from its present value to ``velocity`` (at
        ``accel`` while it grows, ``decel`` while it shrinks) and hold it ("move"
        trigger)."""
        self._set_traj(VelocityRamp(self.reference, self.demand_velocity, velocity, accel,
                                    decel), event=True)

    def set_velocity_setpoint(self, velocity: float) -> None:
        """CSV: the demand moves at ``velocity`` from the next sample (no trigger)."""
        v = require_finite("velocity", velocity)
        self._set_traj(Ramp(self.reference, v) if v else Hold(self.reference), event=False)

    def set_position_setpoint(self, x: float, velocity: float = 0.0) -> None:
        """CSP: reference ``x`` from the next sample, moving on at ``velocity`` (the
        velocity offset) until the next set-point (no recorder trigger)."""
        v = require_finite("velocity", velocity)
        self._set_traj(Ramp(x, v) if v else Hold(x), event=False)

    def interpolate(self, x: float, period: float) -> None:
        """IP: from the present reference to ``x`` in ``period`` seconds, linearly."""
        self._set_traj(Segment(self.reference, x, period), event=False)

    def hold(self, x: float | None = None) -> None:
        """Hold the reference at ``x`` (default: the actual position)."""
        self._set_traj(Hold(self._last["position"] if x is None else x), event=False)

    def start_trajectory(self, traj: Trajectory) -> None:
        """Any trajectory (Square, Ramp, ...), t = 0 at the next sample ("move" trigger)."""
        self._set_traj(traj, event=True)

    def quick_stop(self, decel: float) -> None:
        """Decelerate the reference from its current velocity at ``decel`` to standstill.
        In the torque loop there is no demand to ramp down: the position loop takes
        over from the actual position and velocity."""
        if self.loop == "torque":
            self.set_loop("position")
        t = np.array([self._traj_time()])
        x0 = float(self._traj.position(t)[0])
        v0 = float(self._traj.velocity(t)[0])
        self._set_traj(Stop(x0, v0, decel) if v0 != 0.0 else Hold(x0), event=False)

    @property
    def demand_velocity(self) -> float:
        """The velocity of the demand at the next sample [unit/s] (0 in the torque
        loop)."""
        if self.loop == "torque":
            return 0.0
        return float(self._traj.velocity(np.array([self._traj_time()]))[0])

    @property
    def move_done(self) -> bool:
        return self._traj_time() >= self._traj.duration

    def set_disturbance(self, d: float) -> None:
        """Load disturbance [plant input unit], added at the plant input from the next
        sample, held."""
        self._dist = require_finite("disturbance", d)

    def arm_recorder(self) -> None:
        """Arm the recorder at the next sample."""
        self.recorder.arm(self.sample_index)

    def _on_excitation(self, k: int) -> None:
        self.recorder.notify("excitation", k)

    # ------------------------------------------------------------------ stepping
    def _measure_scalar(self, y: float) -> float:
        return math.floor(y / self._res + 0.5) * self._res if self._res else y

    def _kernel(self, flags: KernelFlags) -> Any:
        key = ("k", flags, self._enabled, self.loop)
        if key not in self._compiled:
            real = self._loop_real() if self._enabled else zero_realization()
            self._compiled[key] = build_kernel(self.plant, real, self.sim_delay_samples,
                                               flags)
        return self._compiled[key]

    def _lifted(self) -> LiftedLoop:
        key = ("lifted", self._enabled, self.loop)
        if key not in self._compiled:
            real = self._loop_real() if self._enabled else zero_realization()
            A, B, C, D = closed_loop(self.plant, real, self.sim_delay_samples)
            self._compiled[key] = LiftedLoop(A, B, C, D)
        return self._compiled[key]

    def advance(self, n: int) -> dict[str, np.ndarray]:
        """Run ``n`` servo samples; return every signal (see :attr:`signal_names`)."""
        n = _int_in("n", n, 0, 100_000_000)
        k0 = self.sample_index
        on = self._enabled
        loop = self.loop
        if on:
            t = (k0 - self._traj_start + np.arange(n)) * self.Ts
            ref = np.asarray(self._traj.position(t), dtype=float)
            vref = np.asarray(self._traj.velocity(t), dtype=float) if loop != "torque" \
                else np.zeros(n)
            exc = self.excitation.values(k0, n)
        else:
            ref = np.zeros(n)
            vref = np.zeros(n)
            exc = None
        exc_t = None
        if exc is not None:
            if self.excitation.point == "reference":
                ref = ref + exc
            else:
                exc_t = exc
        if on and self._torque_offset != 0.0:
            exc_t = np.full(n, self._torque_offset) if exc_t is None \
                else exc_t + self._torque_offset
        # the loop's reference: the position, the velocity or the torque demand
        r = ref if loop == "position" else vref if loop == "velocity" else \
            np.full(n, self._torque_demand)
        if on and self._takeover and n:
            self._take_over(float(r[0]))
        noise = self._rng.standard_normal(n) * self._noise_std if self._noise_std > 0 \
            else None
        external = on and loop == "position" and not isinstance(self._ctrl,
                                                                 LinearRealization)
        Z = self._run(r, exc_t, noise, external)
        ym = Z[:, 0]
        tracks = on and loop != "torque"
        sig: dict[str, np.ndarray] = {}
        sig["reference"] = ref if tracks else ym.copy()
        sig["position"] = ym
        sig["error"] = sig["reference"] - ym if tracks else np.zeros(n)
        sig["command"] = Z[:, 1]
        sig["plant_input"] = Z[:, 2]
        sig["excitation"] = exc if exc is not None else np.zeros(n)
        sig["velocity"] = np.diff(ym, prepend=self._last.get("position", ym[0] if n else 0.0)
                                  ) / self.Ts if n else np.zeros(0)
        sig["velocity_reference"] = vref
        if self._pd is not None:
            sig["u_p"] = np.array(self._ext_out, dtype=float) if external and on \
                else np.full(n, np.nan)
            self._ext_out = []
        for i, nm in enumerate(self.output_names):
            sig[nm] = Z[:, 3 + i]
        self.recorder.feed(k0, sig)
        self.sample_index = k0 + n
        lim = self._limit
        self.saturated = bool(on and lim is not None and n and
                              np.max(np.abs(sig["command"])) >= lim * (1.0 - 1e-9))
        if n:
            self._last = {s: float(v[-1]) for s, v in sig.items()}
            self._last["additive"] = float(exc_t[-1]) if exc_t is not None else 0.0
        return sig

    def _split(self, x: np.ndarray) -> None:
        npl, n = self.plant.n_states, self.sim_delay_samples
        x = np.asarray(x, dtype=float)
        self._xp = x[:npl].copy()
        self._dl = x[npl:npl + n].copy()
        if self._enabled:      # a disabled drive runs without controller states
            self._xc = x[npl + n:].copy()

    def _run(self, ref: np.ndarray, exc: np.ndarray | None, noise: np.ndarray | None,
             external: bool) -> np.ndarray:
        n = ref.size
        nz = 3 + len(self.output_names)
        Z = np.empty((n, nz))
        x = np.concatenate((self._xp, self._dl, self._xc) if self._enabled else
                           (self._xp, self._dl))
        lim = self._limit
        fast_ok = self.config.fast_path and not external and self._res is None
        pos = 0
        if fast_ok:
            cols = [ref]
            sel = [0]
            if exc is not None:
                cols.append(exc)
                sel.append(1)
            if noise is not None:
                cols.append(noise)
                sel.append(2)
            if self._dist != 0.0:
                cols.append(np.full(n, self._dist))
                sel.append(3)
            W = np.column_stack(cols)
            lifted = self._lifted()
            selt = tuple(sel)
        while pos < n:
            if fast_ok:
                end = min(n, pos + FAST_WINDOW)
                Zb, xe = lifted.run(x, W[pos:end], selt)
                j = end - pos
                if lim is not None:
                    # conservative margin: a command within rounding of the limit is
                    # decided by the exact kernel
                    viol = np.flatnonzero(np.abs(Zb[:, 1]) > lim * (1.0 - 1e-9))
                    if viol.size:
                        j = int(viol[0])
                if j == end - pos:
                    Z[pos:end] = Zb
                    x = xe
                    pos = end
                    continue
                if j > 0:
                    Zb, x = lifted.run(x, W[pos:pos + j], selt)
                    Z[pos:pos + j] = Zb
                    pos += j
            end = min(n, pos + SLOW_SPAN) if fast_ok else n
            x, Zs = self._run_kernel(x, ref[pos:end], None if exc is None else exc[pos:end],
                                     None if noise is None else noise[pos:end], external)
            Z[pos:end] = Zs
            pos = end
        self._split(x)
        return Z

    def _run_kernel(self, x: np.ndarray, ref: np.ndarray, exc: np.ndarray | None,
                    noise: np.ndarray | None, external: bool) -> tuple[np.ndarray, np.ndarray]:
        flags = KernelFlags(exc=exc is not None, noise=noise is not None,
                            dist=self._dist != 0.0, quant=self._res is not None,
                            sat=self._limit is not None, external=external)
        kern = self._kernel(flags)
        lim = self._limit if self._limit is not None else 0.0
        ext = None
        if external:
            law, outs = self._ctrl.step, self._ext_out

            def ext(r: float, y: float) -> float:
                v = law(r, y)
                outs.append(v)
                return v
        out = kern(x.tolist(), ref.tolist(), None if exc is None else exc.tolist(),
                   None if noise is None else noise.tolist(), self._dist, -lim, lim,
                   self._res or 1.0, ext)
        return np.array(out[0], dtype=float), np.array(out[1:], dtype=float).T.reshape(
            ref.size, -1)

    def advance_cycle(self) -> CycleResult:
        """One communication cycle (``cycle_ratio`` samples); the last values."""
        self.advance(self.cycle_ratio)
        L = self._last
        return CycleResult(sample_index=self.sample_index, position_actual=L["position"],
                           following_error=L["error"], command=L["command"],
                           reference=L["reference"],
                           outputs={nm: L[nm] for nm in self.output_names},
                           move_done=self.move_done, plant_input=L["plant_input"],
                           demand_velocity=self.demand_velocity, saturated=self.saturated)

    # ------------------------------------------------------------------ views
    @property
    def position_actual(self) -> float:
        return self._last["position"]

    @property
    def last(self) -> Mapping[str, float]:
        """The last sample's value of every signal."""
        return dict(self._last)

    def state_vector(self) -> np.ndarray:
        """[plant states, delay line (newest first), controller states] (a copy)."""
        return np.concatenate((self._xp, self._dl, self._xc))

    @staticmethod
    def structures() -> tuple[str, ...]:
        return structure_names()

