"""The thin seam between the CANopen node and the pure servo core.

:class:`DriveCore` is what :class:`~drive_emulator.node.device.DriveNode` uses;
:class:`ServoDrivePort` implements it on :class:`drive_emulator.sim.drive.ServoDrive`
(the emulator core, owned elsewhere) without changing it. The adapter only translates:
CANopen codes (integers in the object dictionary) to the core's names ("chirp",
"torque", "move"), the recorder's states to :class:`protocol.od.RecorderState`, the
recorder's arrays to :class:`protocol.codecs.RecorderData`, and exposes the simulated
plant's catalog name, variant and physical parameters.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from drive_emulator.control.excitation import KINDS, POINTS
from drive_emulator.sim.drive import CycleResult, DriveConfig, ServoDrive
from drive_emulator.sim.recorder import TRIGGERS
from drive_emulator.sim.recorder import RecorderState as CoreRecorderState
from protocol.codecs import RecorderData
from protocol.catalog import physical_ranges
from protocol.errors import ConfigError, UnknownNameError
from protocol.od import ExcitationKind, InjectionPoint, RecorderState, RecorderTrigger
from protocol.plant import PlantModel


class RecorderCore(Protocol):
    @property
    def state_code(self) -> int: ...
    @property
    def captured(self) -> int: ...
    @property
    def signals(self) -> tuple[str, ...]: ...  # the names 0x2200:1 may use

    def configure(self, signals: Sequence[str], length: int, decimation: int,
                  trigger: int) -> None: ...

    def arm(self) -> None: ...

    def stop(self) -> None: ...

    def capture(self) -> RecorderData | None: ...


class ExcitationCore(Protocol):
    @property
    def active(self) -> bool: ...

    def start(self, kind: int, f0: float, f1: float, amplitude: float, point: int,
              duration_s: float, seed: int) -> None: ...

    def stop(self) -> None: ...


class DriveCore(Protocol):
    """What the node needs from a drive (see :class:`ServoDrivePort`); the node only
    reads these members, except ``enabled``."""

    @property
    def Ts(self) -> float: ...
    @property
    def cycle_ratio(self) -> int: ...
    @property
    def delay_samples(self) -> int: ...
    @property
    def structure(self) -> str: ...
    @property
    def sample_index(self) -> int: ...
    enabled: bool
    @property
    def nominal_model(self) -> PlantModel: ...
    @property
    def plant_name(self) -> str: ...
    @property
    def plant_variant(self) -> str: ...
    @property
    def plant_param_names(self) -> tuple[str, ...]: ...
    @property
    def plant_param_values(self) -> tuple[float, ...]: ...
    @property
    def plant_param_ranges(self) -> tuple[tuple[float, float] | None, ...]:
        ...  # physical [low, high]
    @property
    def active_params(self) -> Mapping[str, float] | None: ...
    @property
    def has_params(self) -> bool: ...
    @property
    def move_done(self) -> bool: ...
    @property
    def recorder(self) -> RecorderCore: ...
    @property
    def excitation(self) -> ExcitationCore: ...
    # the velocity loop, the torque loop, what the plant offers
    @property
    def loop(self) -> str: ...
    @property
    def velocity_structure(self) -> str: ...
    @property
    def velocity_params(self) -> Mapping[str, float] | None: ...
    @property
    def has_velocity_params(self) -> bool: ...
    @property
    def integrating(self) -> bool: ...  # the declared plant's position integrates
    @property
    def acceleration_per_input(self) -> float:
        ...  # C A B of the declared model [unit/s^2 per input]
    @property
    def demand_velocity(self) -> float: ...
    @property
    def reference(self) -> float: ...  # the position demand [plant unit]
    @property
    def torque_limit(self) -> float | None: ...
    @property
    def saturated(self) -> bool: ...

    def param_names(self, structure: str | None = None) -> tuple[str, ...]: ...

    def validate_params(self, params: Mapping[str, float],
                        structure: str | None = None) -> None: ...

    def apply_params(self, params: Mapping[str, float],
                     structure: str | None = None) -> None: ...

    def set_loop(self, loop: str) -> None: ...

    def set_position_setpoint(self, x: float, velocity: float = 0.0) -> None: ...

    def set_velocity_setpoint(self, velocity: float) -> None: ...

    def set_torque_setpoint(self, torque: float) -> None: ...

    def set_torque_offset(self, torque: float) -> None: ...

    def set_torque_limit(self, limit: float | None) -> None: ...

    def start_move(self, target: float, v_max: float, a_max: float,
                   d_max: float | None = None) -> None: ...

    def jog(self, velocity: float, accel: float, decel: float) -> None: ...

    def interpolate(self, x: float, period: float) -> None: ...

    def hold(self, x: float | None = None) -> None: ...

    def quick_stop(self, decel: float) -> None: ...

    def advance_cycle(self) -> CycleResult: ...


DriveFactory = Callable[[Mapping[str, float]], DriveCore]

_REC_STATE = {CoreRecorderState.IDLE: RecorderState.IDLE,
              CoreRecorderState.ARMED: RecorderState.ARMED,
              CoreRecorderState.TRIGGERED: RecorderState.RECORDING,
              CoreRecorderState.DONE: RecorderState.DONE}


class _RecorderPort:
    def __init__(self, drive: ServoDrive) -> None:
        self._d = drive

    @property
    def state_code(self) -> int:
        return int(_REC_STATE[self._d.recorder.state])

    @property
    def captured(self) -> int:
        r = self._d.recorder
        return int(r.count) if r.length else 0

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(self._d.recorder.available)

    def configure(self, signals: Sequence[str], length: int, decimation: int,
                  trigger: int) -> None:
        try:
            trig = TRIGGERS[RecorderTrigger(trigger)]
        except (ValueError, IndexError) as err:
            raise ConfigError(f"recorder trigger (={trigger}) must be 0 now, 1 move, "
                              "2 excitation") from err
        self._d.recorder.configure(tuple(signals), int(length), int(decimation), trig)

    def arm(self) -> None:
        self._d.arm_recorder()

    def stop(self) -> None:
        self._d.recorder.disarm()

    def capture(self) -> RecorderData | None:
        r = self._d.recorder
        if not r.length or r.count == 0:
            return None
        data = r.data()
        idx = data.pop("sample_index")
        cols = np.column_stack([data[s] for s in r.signals])
        return RecorderData(tuple(r.signals), self._d.Ts * r.decimation, int(idx[0]), cols)


class _ExcitationPort:
    def __init__(self, drive: ServoDrive) -> None:
        self._d = drive

    @property
    def active(self) -> bool:
        return bool(self._d.excitation.active)

    def start(self, kind: int, f0: float, f1: float, amplitude: float, point: int,
              duration_s: float, seed: int) -> None:
        try:
            k = KINDS[ExcitationKind(kind) - 1]
            p = POINTS[InjectionPoint(point)]
        except (ValueError, IndexError) as err:
            raise ConfigError(f"excitation type (={kind}) must be 1 chirp or 2 multisine, "
                              f"injection point (={point}) 0 torque or 1 reference") from err
        self._d.excitation.configure(kind=k, f0=f0, f1=f1, amplitude=amplitude, point=p,
                                     duration_s=duration_s, seed=seed)
        self._d.excitation.start()

    def stop(self) -> None:
        self._d.excitation.stop()


class ServoDrivePort:
    """:class:`DriveCore` on a :class:`ServoDrive` (delegation, no behaviour of its own)."""

    def __init__(self, drive: ServoDrive) -> None:
        self.core = drive
        self.recorder = _RecorderPort(drive)
        self.excitation = _ExcitationPort(drive)
        cfg = drive.config
        # what the drive declares: the catalog name, or the declared model's name
        declared = cfg.nominal if cfg.nominal is not None else cfg.plant
        self.plant_name = declared if isinstance(declared, str) else declared.name
        self.plant_variant = cfg.variant or (declared.variant if isinstance(
            declared, PlantModel) else drive.plant_model.variant) or ""
        params = dict(drive.plant_model.params)
        self.plant_param_names = tuple(params)
        self.plant_param_values = tuple(float(v) for v in params.values())
        try:       # the catalog's physical ranges; none for a plant given as a model
            ranges = physical_ranges(cfg.plant) if isinstance(cfg.plant, str) else {}
        except UnknownNameError:
            ranges = {}
        self.plant_param_ranges = tuple(ranges.get(n) for n in self.plant_param_names)

    # plain delegation
    Ts = property(lambda self: self.core.Ts)
    cycle_ratio = property(lambda self: self.core.cycle_ratio)
    delay_samples = property(lambda self: self.core.delay_samples)
    structure = property(lambda self: self.core.structure)
    sample_index = property(lambda self: self.core.sample_index)
    nominal_model = property(lambda self: self.core.nominal_model)
    active_params = property(lambda self: self.core.active_params)
    move_done = property(lambda self: self.core.move_done)
    loop = property(lambda self: self.core.loop)
    velocity_structure = property(lambda self: self.core.velocity_structure)
    velocity_params = property(lambda self: self.core.velocity_params)
    has_velocity_params = property(lambda self: self.core.has_velocity_params)
    integrating = property(lambda self: self.core.integrating)
    acceleration_per_input = property(lambda self: self.core.acceleration_per_input)
    demand_velocity = property(lambda self: self.core.demand_velocity)
    reference = property(lambda self: self.core.reference)
    torque_limit = property(lambda self: self.core.torque_limit)
    saturated = property(lambda self: self.core.saturated)

    @property
    def has_params(self) -> bool:
        return self.core.active_params is not None

    @property
    def enabled(self) -> bool:
        return self.core.enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        self.core.enabled = on

    def param_names(self, structure: str | None = None) -> tuple[str, ...]:
        return self.core.param_names(structure)

    def validate_params(self, params: Mapping[str, float],
                        structure: str | None = None) -> None:
        self.core.validate_params(params, structure)

    def apply_params(self, params: Mapping[str, float],
                     structure: str | None = None) -> None:
        self.core.apply_params(params, structure)

    def set_loop(self, loop: str) -> None:
        self.core.set_loop(loop)

    def set_position_setpoint(self, x: float, velocity: float = 0.0) -> None:
        self.core.set_position_setpoint(x, velocity)

    def set_velocity_setpoint(self, velocity: float) -> None:
        self.core.set_velocity_setpoint(velocity)

    def set_torque_setpoint(self, torque: float) -> None:
        self.core.set_torque_setpoint(torque)

    def set_torque_offset(self, torque: float) -> None:
        self.core.set_torque_offset(torque)

    def set_torque_limit(self, limit: float | None) -> None:
        self.core.set_torque_limit(limit)

    def start_move(self, target: float, v_max: float, a_max: float,
                   d_max: float | None = None) -> None:
        self.core.start_move(target, v_max, a_max, d_max)

    def jog(self, velocity: float, accel: float, decel: float) -> None:
        self.core.jog(velocity, accel, decel)

    def interpolate(self, x: float, period: float) -> None:
        self.core.interpolate(x, period)

    def hold(self, x: float | None = None) -> None:
        self.core.hold(x)

    def quick_stop(self, decel: float) -> None:
        self.core.quick_stop(decel)

    def advance_cycle(self) -> CycleResult:
        # a loop that blows up overflows in numpy; the node sees the non-finite or
        # runaway state and faults (EMCY), so no RuntimeWarning goes to stderr
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self.core.advance_cycle()


def servo_drive_factory(config: DriveConfig) -> DriveFactory:
    """A factory building a :class:`ServoDrivePort` from ``config`` with the plant
    physical-parameter overrides the node holds (0x2001) merged in."""

    def build(overrides: Mapping[str, float]) -> DriveCore:
        merged: dict[str, Any] = dict(config.overrides)
        merged.update(overrides)
        return ServoDrivePort(ServoDrive(replace(config, overrides=merged)))

    return build
