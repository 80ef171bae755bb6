"""The CANopen device around one servo drive (pure: frames in, frames out, time explicit).

:class:`DriveNode` is an object-dictionary store: the values of every entry of the table
of :mod:`protocol.od`, and per-object read and write handlers that feature modules
(:mod:`drive_emulator.node.features`) register, the way ``canopen.LocalNode`` takes
``add_read_callback`` / ``add_write_callback``. An access to an object without a handler
reads or stores its value; a handler computes the value or checks and applies the write
(and refuses it with an SDO abort code, having changed nothing). The node never touches a
bus, a clock or a file: the runner (:mod:`drive_emulator.node.runner`) feeds it
``handle(frame, now)`` and ``tick(now)`` and sends what they return; persistence goes
through an injected :class:`~drive_emulator.node.store.ParameterStore`.

The features, each in its own module:

* communication -- NMT slave (boot-up, automatic PRE-OPERATIONAL, reset node and reset
  communication), heartbeat producer 0x1017, SYNC consumer 0x1005 / 0x1019, EMCY
  producer with 0x1001 and the 0x1003 history;
* pdo -- 4 RPDOs and 4 TPDOs, transmission types 0-240 and 254/255 (inhibit time,
  event timer), re-mapping by SDO per the CiA 301 procedure, live;
* device control -- the CiA 402 state machine (table in :mod:`.cia402`), controlword and
  statusword, following error monitor (0x6065/0x6066, statusword bit 13, fault, EMCY
  0x8611), quick stop, and the modes of operation (profile position, cyclic synchronous
  position: one module each);
* controller set -- staged / active set with commit (0x2100-0x2106);
* recorder (0x2200/0x2201), excitation (0x2300), plant and loop (0x2000-0x2010);
* persistence -- store / restore (0x1010 'save' / 0x1011 'load');
* statistics (0x2400).

The SDO server (:mod:`.sdo`) talks to the store through :meth:`DriveNode.sdo_read` /
:meth:`DriveNode.sdo_write`; RPDOs write through :meth:`DriveNode.write_entry`, TPDOs
read through :meth:`DriveNode.read_entry` -- one path for every access.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Sequence

from drive_emulator.node.drive_port import DriveCore, DriveFactory
from drive_emulator.node.features.base import Feature, Key, ReadHandler, WriteHandler, abort
from drive_emulator.node.features.communication import (
    Emergency, HeartbeatConsumer, Nmt, Sync,
)
from drive_emulator.node.features.controller import ControllerSet
from drive_emulator.node.features.cyclic_position import CyclicSynchronousPosition
from drive_emulator.node.features.cyclic_torque import CyclicSynchronousTorque
from drive_emulator.node.features.cyclic_velocity import CyclicSynchronousVelocity
from drive_emulator.node.features.device_control import DeviceControl
from drive_emulator.node.features.excitation import Excitation
from drive_emulator.node.features.homing import Homing
from drive_emulator.node.features.interpolated_position import InterpolatedPosition
from drive_emulator.node.features.modes import OperationMode
from drive_emulator.node.features.pdo import Pdo
from drive_emulator.node.features.persistence import Persistence
from drive_emulator.node.features.plant import Plant
from drive_emulator.node.features.profile_position import ProfilePosition
from drive_emulator.node.features.profile_velocity import ProfileVelocity
from drive_emulator.node.features.recorder import Recorder
from drive_emulator.node.features.statistics import Statistics
from drive_emulator.node.frame import Frame
from drive_emulator.node.sdo import SdoServer
from drive_emulator.node.store import MemoryStore, ParameterStore
from drive_emulator.sim.switches import AxisSwitches
from protocol.busload import DEFAULT_BITRATE
from protocol.errors import ConfigError, ServotwinError
from protocol.od import (
    APPLICATION_AREA, COMMUNICATION_AREA, OD, EmcyCode, Entry, ErrorRegister, FunctionCode,
    Index, Loop, LoopSub, NmtState, ObjectDictionary, SdoAbort, State402, Statistic, decode_value,
    encode_value, type_size,
)

__all__ = ["DriveNode", "Frame", "NodeConfig", "MODES"]

#: The modes of operation a drive runs by default (0x6060 values 1, 3, 6, 7, 8, 9, 10).
MODES: tuple[type[OperationMode], ...] = (ProfilePosition, ProfileVelocity, Homing,
                                          InterpolatedPosition, CyclicSynchronousPosition,
                                          CyclicSynchronousVelocity, CyclicSynchronousTorque)


@dataclass(frozen=True)
class NodeConfig:
    """Configuration of one node.

    Parameters
    ----------
    node_id : int
        1..127.
    increments_per_unit : float
        Position increments per plant output unit (um, rad, ...).
    realtime : bool
        False: lockstep (each SYNC runs a cycle); True: the runner's pacer runs cycles.
    sdo_timeout : float
        SDO transfer timeout [s]; longer than a client's own response timeout so that a
        client's block-upload retransmission request still finds the transfer open.
    bitrate : int
        Bitrate of the bus [bit/s] the configured load (0x2400:8-11) is computed for.
    switches : AxisSwitches
        The limit switches and the index pulse of the axis (plant positions).
    """

    node_id: int
    increments_per_unit: float = 1000.0
    realtime: bool = False
    sdo_timeout: float = 5.0
    bitrate: int = DEFAULT_BITRATE
    switches: AxisSwitches = AxisSwitches()

    def __post_init__(self) -> None:
        if isinstance(self.node_id, bool) or not isinstance(self.node_id, int) \
                or not 1 <= self.node_id <= 127:
            raise ConfigError(f"node_id (={self.node_id!r}) must be an integer in [1, 127]")
        if not math.isfinite(self.increments_per_unit) or self.increments_per_unit <= 0:
            raise ConfigError(f"increments_per_unit (={self.increments_per_unit!r}) "
                              "must be finite and > 0")
        if isinstance(self.bitrate, bool) or not isinstance(self.bitrate, int) \
                or self.bitrate <= 0:
            raise ConfigError(f"bitrate (={self.bitrate!r}) must be a positive integer "
                              "[bit/s]")


@dataclass(frozen=True)
class _Writer:
    fn: WriteHandler
    range_check: bool


class DriveNode:
    """One CANopen drive: the object dictionary store and its features.

    Parameters
    ----------
    config : NodeConfig
    drive_factory : DriveFactory
        ``drive_factory(plant_overrides) -> DriveCore``; called at power-on, reset node
        and when a physical plant parameter (0x2001) is written.
    store : ParameterStore, optional
        Where 0x1010 saves; defaults to memory.
    od : ObjectDictionary
        The table (default :data:`protocol.od.OD`).
    modes : sequence of OperationMode classes
        The CiA 402 modes of operation (default :data:`MODES`).
    """

    def __init__(self, config: NodeConfig, drive_factory: DriveFactory,
                 store: ParameterStore | None = None, od: ObjectDictionary = OD,
                 modes: Sequence[type[OperationMode]] = MODES) -> None:
        self.config = config
        self.node_id = config.node_id
        self.od = od
        self._factory = drive_factory
        self.store: ParameterStore = store if store is not None else MemoryStore()
        self.values: dict[Key, Any] = {}
        self.plant_overrides: dict[str, float] = {}
        self.drive: DriveCore
        self.sdo: SdoServer
        self.started = False
        self._readers: dict[tuple[int, int | None], ReadHandler] = {}
        self._reader_of: dict[Key, ReadHandler | None] = {}     # resolved per entry
        self._writers: dict[tuple[int, int | None], _Writer] = {}
        self._pending_out: list[Frame] = []
        # the features, in the order their hooks run
        self.statistics = Statistics(self)
        self.nmt = Nmt(self)
        self.sync = Sync(self)
        self.emergency = Emergency(self)
        self.heartbeat = HeartbeatConsumer(self)
        self.pdo = Pdo(self)
        self.control = DeviceControl(self, modes)
        self.controller = ControllerSet(self)
        self.velocity_controller = ControllerSet(self, Loop.VELOCITY)
        self.recorder = Recorder(self)
        self.excitation = Excitation(self)
        self.plant = Plant(self)
        self.persistence = Persistence(self)
        self.features: tuple[Feature, ...] = (
            self.statistics, self.nmt, self.sync, self.emergency, self.heartbeat, self.pdo,
            self.control, self.controller, self.velocity_controller, self.recorder,
            self.excitation, self.plant, self.persistence)
        # the features that implement each frequent hook (a cycle calls only those)
        self._hooks = {name: tuple(f for f in self.features
                                   if getattr(type(f), name) is not getattr(Feature, name))
                       for name in ("before_cycle", "after_cycle", "mirror", "tick",
                                    "next_deadline")}
        self._build_drive()          # fail early on a bad drive configuration

    # ========================================================== registration
    def add_read_callback(self, index: int, callback: ReadHandler,
                          subindex: int | None = None) -> None:
        """Serve reads of ``index`` (all its sub-indices, or one) with ``callback(entry)``.

        Raises
        ------
        ValueError
            The object already has a read handler (each object has one owner).
        """
        key = (int(index), subindex)
        if key in self._readers:
            raise ValueError(f"0x{index:04X}:{subindex} has a read handler already")
        self._readers[key] = callback
        self._reader_of.clear()

    def add_write_callback(self, index: int, callback: WriteHandler,
                           subindex: int | None = None, range_check: bool = True) -> None:
        """Serve writes of ``index`` (all sub-indices, or one) with
        ``callback(entry, value) -> frames``; the callback stores the value itself.

        ``range_check``: the node checks the entry's [low, high] and finiteness first
        (False for a handler that checks later, e.g. a staged value checked at commit).

        Raises
        ------
        ValueError
            The object already has a write handler.
        """
        key = (int(index), subindex)
        if key in self._writers:
            raise ValueError(f"0x{index:04X}:{subindex} has a write handler already")
        self._writers[key] = _Writer(callback, range_check)

    # ================================================================= state
    @property
    def nmt_state(self) -> NmtState:
        return self.nmt.state

    @property
    def state402(self) -> State402:
        return self.control.state

    @property
    def cycle_period(self) -> float:
        """Communication cycle k * Ts [s]."""
        return float(self.values[(Index.LOOP, LoopSub.CYCLE)])

    # ================================================================= power
    @property
    def store_status(self) -> str:
        """What the last power-on / reset found in the store: ``none`` (no store yet),
        ``loaded``, or ``corrupt: <why>; defaults used``."""
        return self.persistence.status

    def power_on(self, now: float) -> list[Frame]:
        """Power-on: load defaults and the store, build the drive, boot-up frame (and
        EMCY 0x6310 after it when the store was corrupt)."""
        self._boot_application(now, initial=True)
        self.started = True
        return self.nmt.boot(now) + self.persistence.boot_emcy()

    def reset_node(self, now: float) -> list[Frame]:
        """NMT reset node: the application and communication areas from the store."""
        self._boot_application(now, initial=False)
        return self.nmt.boot(now) + self.persistence.boot_emcy()

    def _boot_application(self, now: float, initial: bool) -> None:
        stored = self.persistence.load()
        overrides = dict(stored.get("plant", {})) if stored else {}
        rebuild = not initial or overrides != self.plant_overrides  # __init__'s drive fits
        self.plant_overrides = overrides
        try:
            self._reset_application(stored, rebuild=rebuild)
        except (ServotwinError, ValueError) as err:
            # the stored plant overrides do not build a drive: the store is refused
            self.persistence.refuse(f"plant parameters refused ({err})")
            stored = None
            self.plant_overrides = {}
            self._reset_application(None, rebuild=True)
        self._reset_communication(stored)

    def reset_communication(self, now: float) -> list[Frame]:
        """NMT reset communication: the communication area from the store."""
        self._reset_communication(self.persistence.load(report=False))
        return self.nmt.boot(now)

    def _defaults(self, area: tuple[int, int]) -> None:
        lo, hi = area
        for e in self.od.entries():
            if lo <= e.index < hi:
                self.values[(e.index, e.subindex)] = e.default_for(self.node_id)

    def _overlay(self, stored: Any, area: tuple[int, int]) -> None:
        if not stored:
            return
        lo, hi = area
        for key, value in dict(stored.get("entries", {})).items():
            try:
                idx_s, sub_s = key.split(":")
                idx, sub = int(idx_s, 16), int(sub_s, 16)
            except (ValueError, AttributeError):
                continue
            e = self.od.entry(idx, sub)
            if e is None or not e.persist or not lo <= idx < hi:
                continue
            try:
                encode_value(e.data_type, value)
            except (ConfigError, TypeError, ValueError, OverflowError, struct.error):
                continue
            if e.check_range(value) is None:
                self.values[(idx, sub)] = value

    def _reset_application(self, stored: Any, rebuild: bool = True) -> None:
        self._defaults(APPLICATION_AREA)
        if rebuild:
            self.drive = self._factory(dict(self.plant_overrides))
        for f in self.features:
            f.drive_built()
        self._overlay(stored, APPLICATION_AREA)
        for f in self.features:
            f.reset_application(stored)

    def _reset_communication(self, stored: Any) -> None:
        self.sdo = SdoServer(self, timeout=self.config.sdo_timeout, on_abort=self._count_abort)
        self._defaults(COMMUNICATION_AREA)
        self._overlay(stored, COMMUNICATION_AREA)
        for f in self.features:
            f.reset_communication(stored)

    def _build_drive(self) -> None:
        self.drive = self._factory(dict(self.plant_overrides))
        for f in self.features:
            f.drive_built()

    def rebuild_drive(self, overrides: dict[str, float]) -> None:
        """Rebuild the drive with new plant overrides while the node runs; all or nothing.

        Raises
        ------
        SdoAbortError
            0x06090030 when the drive cannot be built (nothing changed).
        """
        saved = dict(self.values)
        old_drive, old_overrides = self.drive, self.plant_overrides
        self.plant_overrides = dict(overrides)
        try:
            self._build_drive()
        except (ServotwinError, ValueError) as err:
            self.plant_overrides = old_overrides
            self.drive = old_drive
            self.values.clear()
            self.values.update(saved)
            raise abort(SdoAbort.INVALID_VALUE, str(err)) from err
        for f in self.features:
            f.drive_rebuilt(saved)

    # ================================================================ frames
    def handle(self, frame: Frame, now: float) -> list[Frame]:
        """Process one received frame; return the frames to send."""
        if not self.started:
            return []
        return self._outgoing(self._dispatch(frame, now))

    def _dispatch(self, frame: Frame, now: float) -> list[Frame]:
        cid = frame.can_id
        if frame.rtr:
            if self.nmt.state is NmtState.OPERATIONAL:
                return self.pdo.on_remote_request(cid, now)
            return []
        if cid == FunctionCode.NMT:
            return self.nmt.on_command(frame.data, now)
        if self.heartbeat.monitors(cid):          # NMT error control: also when STOPPED
            return self.heartbeat.on_heartbeat(cid, frame.data, now)
        if self.nmt.state is NmtState.STOPPED:
            return []
        if cid == self.sync.can_id:
            return self.sync.on_sync(frame.data, now)
        if cid == FunctionCode.SDO_RX + self.node_id:
            return self.sdo_request(frame.data, now)
        if self.nmt.state is NmtState.OPERATIONAL:
            n = self.pdo.rpdo_for(cid)
            if n is not None:
                return self.pdo.on_rpdo(n, frame.data, now)
        return []

    def _outgoing(self, frames: list[Frame]) -> list[Frame]:
        """In STOPPED only NMT error control leaves the node (CiA 301): no EMCY."""
        if self.nmt.state is not NmtState.STOPPED:
            return frames
        return [f for f in frames if f.can_id != self.emergency.can_id]

    def consumes(self, can_id: int) -> bool:
        """Whether a frame with this identifier is for this node (local delivery)."""
        if not self.started:
            return False
        return can_id in (FunctionCode.NMT, self.sync.can_id,
                          FunctionCode.SDO_RX + self.node_id) or \
            self.pdo.rpdo_for(can_id) is not None or self.heartbeat.monitors(can_id)

    def tick(self, now: float) -> list[Frame]:
        """Time-driven work: heartbeat, SDO timeout, event-driven TPDOs."""
        out: list[Frame] = []
        if not self.started:
            return out
        out.extend(self.nmt.tick(now))
        out.extend(Frame(FunctionCode.SDO_TX + self.node_id, d) for d in self.sdo.poll(now))
        for f in self._hooks["tick"]:
            if f is not self.nmt:
                out.extend(f.tick(now))
        return self._outgoing(out)

    def next_deadline(self, now: float) -> float:
        """When :meth:`tick` next has work (for the runner's receive timeout)."""
        t = now + 0.05
        for f in self._hooks["next_deadline"]:
            d = f.next_deadline(now)
            if d is not None:
                t = min(t, d)
        return max(t, now)

    def emcy(self, code: EmcyCode | int, register: ErrorRegister | int = 0,
             info: bytes = b"") -> Frame:
        """Produce an EMCY frame, update 0x1001 and the 0x1003 history."""
        return self.emergency.emcy(code, register, info)

    # ================================================================= cycle
    def run_cycle(self, now: float) -> list[Frame]:
        """One communication cycle: set-points in, k servo samples, monitors."""
        for f in self._hooks["before_cycle"]:
            f.before_cycle()
        res = self.drive.advance_cycle()
        out: list[Frame] = []
        for f in self._hooks["after_cycle"]:
            out.extend(f.after_cycle(res, now))
        self.mirror()
        return self._outgoing(out)

    def mirror(self) -> None:
        """Copy the drive's own state (recorder, excitation) into the dictionary."""
        for f in self._hooks["mirror"]:
            f.mirror()

    def snapshot(self) -> dict[str, Any]:
        """The body 0x1010 saves: persistent entries, plant overrides, active set."""
        return self.persistence.snapshot()

    def count_overrun(self) -> None:
        """The real-time pacer started a cycle more than one period late (0x2400:2)."""
        self.statistics.count(Statistic.OVERRUNS)

    def count_delayed(self) -> None:
        """The runner held a frame of this node back to keep the bitrate (0x2400:12)."""
        self.statistics.count(Statistic.FRAMES_DELAYED)

    def statistic(self, sub: int) -> int:
        """0x2400:sub (1 cycles, 2 overruns, 3 SDO aborts, 4 SYNC, 5 RPDO, 6 TPDO)."""
        return self.statistics.get(sub)

    # ============================================================ OD access
    def _reader(self, e: Entry) -> ReadHandler | None:
        key = (e.index, e.subindex)
        try:
            return self._reader_of[key]
        except KeyError:
            r = self._readers.get(key) or self._readers.get((e.index, None))
            self._reader_of[key] = r
            return r

    def _writer(self, e: Entry) -> _Writer | None:
        return self._writers.get((e.index, e.subindex)) or self._writers.get((e.index, None))

    def read_entry(self, e: Entry) -> Any:
        """The current value of an entry (through its read handler, if any)."""
        reader = self._reader(e)
        return reader(e) if reader is not None else self.values[(e.index, e.subindex)]

    def write_entry(self, e: Entry, value: Any) -> list[Frame]:
        """Write one entry through its checks and side effects (SDO and RPDO path).

        Raises
        ------
        SdoAbortError
            The write is refused; nothing changed.
        """
        writer = self._writer(e)
        if writer is None or writer.range_check:
            code = e.check_range(value)
            if code is not None:
                raise abort(code, f"0x{e.index:04X}:{e.subindex} = {value!r} outside "
                                  f"[{e.low}, {e.high}]")
        if writer is None:
            self.values[(e.index, e.subindex)] = value
            return []
        return list(writer.fn(e, value))

    def _entry(self, index: int, subindex: int) -> Entry:
        e = self.od.lookup(index, subindex)
        if isinstance(e, SdoAbort):
            raise abort(e)
        return e

    def sdo_fixed_size(self, index: int, subindex: int) -> int | None:
        e = self.od.entry(index, subindex)
        return None if e is None else type_size(e.data_type)

    def sdo_read(self, index: int, subindex: int) -> bytes:
        e = self._entry(index, subindex)
        if not e.access.readable:
            raise abort(SdoAbort.WRITE_ONLY)
        return encode_value(e.data_type, self.read_entry(e))

    def sdo_check_write(self, index: int, subindex: int, size: int | None) -> None:
        e = self._entry(index, subindex)
        if not e.access.writable:
            raise abort(SdoAbort.READ_ONLY)
        fixed = e.size
        if fixed is not None and size is not None and size != fixed:
            raise abort(SdoAbort.LENGTH_TOO_HIGH if size > fixed else SdoAbort.LENGTH_TOO_LOW)

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        self.sdo_check_write(index, subindex, len(data))
        e = self._entry(index, subindex)
        try:
            value = decode_value(e.data_type, data)
        except ConfigError as err:
            raise abort(SdoAbort.LENGTH_MISMATCH, str(err)) from err
        self._pending_out.extend(self.write_entry(e, value))
        self.pdo.touch()

    def sdo_request(self, data: bytes, now: float) -> list[Frame]:
        """SDO frame in, response frames out (plus side-effect frames such as EMCY)."""
        self._pending_out = []
        resp = [Frame(FunctionCode.SDO_TX + self.node_id, d)
                for d in self.sdo.handle(data, now)]
        side, self._pending_out = self._pending_out, []
        return side + resp

    def _count_abort(self, code: int) -> None:
        self.statistics.count(Statistic.SDO_ABORTS)
