"""The CANopen device around one servo drive (pure: frames in, frames out, time explicit).

:class:`DriveNode` is a CiA 301 / CiA 402 slave built on the table of
:mod:`protocol.od`. It never touches a bus, a clock or a file: the runner
(:mod:`drive_emulator.node.runner`) feeds it ``handle(frame, now)`` and ``tick(now)`` and
sends what they return; persistence goes through an injected
:class:`~drive_emulator.node.store.ParameterStore`.

What it does
------------
* NMT slave: boot-up frame and automatic PRE-OPERATIONAL after power-on, reset node
  and reset communication; heartbeat producer (0x1017) from then on.
* SDO server (:mod:`.sdo`): expedited, segmented, block upload; CiA 301 abort codes;
  value-range checks of every write from the table; rejected writes change nothing.
* SYNC consumer (0x1005, optional counter 0x1019). Lockstep mode: each SYNC applies the
  synchronous RPDOs, runs one communication cycle (k servo samples), then sends the
  synchronous TPDOs. The loop runs on SYNC in PRE-OPERATIONAL too (only the PDOs need
  OPERATIONAL). Real-time mode: the runner's pacer calls :meth:`run_cycle`; SYNC only
  samples and sends the TPDOs.
* PDOs: 4 RPDOs and 4 TPDOs, transmission types 0-240 and 254/255 (inhibit time and
  event timer), re-mapping by SDO per the CiA 301 procedure, live.
* EMCY producer with 0x1001 and the 0x1003 history.
* Store/restore (0x1010 'save' / 0x1011 'load').
* CiA 402 state machine (table in :mod:`.cia402`), PP and CSP, following error monitor
  (0x6065/0x6066, statusword bit 13, fault, EMCY 0x8611), quick stop.
* Manufacturer objects: plant, loop, staged/active controller set with commit,
  recorder, excitation generator, statistics.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from drive_emulator.node import cia402
from drive_emulator.node.drive_port import DriveCore, DriveFactory
from drive_emulator.node.sdo import SdoAbortError, SdoServer
from drive_emulator.node.store import MemoryStore, ParameterStore
from protocol import codecs
from protocol.errors import ConfigError, DesignError, ServotwinError
from protocol.od import (
    LOAD_SIGNATURE, MAX_PARAMS, MAX_PLANT_PARAMS, OD, SAVE_SIGNATURE, ControllerStructure,
    Controlword, EmcyCode, Entry, ErrorRegister, ModeOfOperation, NmtCommand, NmtState,
    ObjectDictionary, SdoAbort, State402, Statusword, decode_value, encode_value, type_size,
)

S = State402
Key = tuple[int, int]


@dataclass(frozen=True)
class Frame:
    """A CAN frame as data (11-bit id)."""

    can_id: int
    data: bytes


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
    """

    node_id: int
    increments_per_unit: float = 1000.0
    realtime: bool = False
    sdo_timeout: float = 5.0

    def __post_init__(self) -> None:
        if isinstance(self.node_id, bool) or not isinstance(self.node_id, int) \
                or not 1 <= self.node_id <= 127:
            raise ConfigError(f"node_id (={self.node_id!r}) must be an integer in [1, 127]")
        if not math.isfinite(self.increments_per_unit) or self.increments_per_unit <= 0:
            raise ConfigError(f"increments_per_unit (={self.increments_per_unit!r}) "
                              "must be finite and > 0")


_STRUCT_CODES = {"lpp": ControllerStructure.LPP, "pid": ControllerStructure.PID,
                 "sac": ControllerStructure.SAC}
_I32 = (-(1 << 31), (1 << 31) - 1)


def _sat(x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        return hi if x > 0 else lo if x < 0 else 0
    return int(max(lo, min(hi, round(x))))


def _abort(code: SdoAbort | int, msg: str = "") -> SdoAbortError:
    return SdoAbortError(int(code), msg)


class DriveNode:
    """One CANopen drive.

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
    """

    def __init__(self, config: NodeConfig, drive_factory: DriveFactory,
                 store: ParameterStore | None = None, od: ObjectDictionary = OD) -> None:
        self.config = config
        self.node_id = config.node_id
        self.od = od
        self._factory = drive_factory
        self.store: ParameterStore = store if store is not None else MemoryStore()
        self.sdo: SdoServer
        self.nmt_state = NmtState.INITIALISING
        self.values: dict[Key, Any] = {}
        self._plant_overrides: dict[str, float] = {}
        self.drive: DriveCore
        self._stats = {k: 0 for k in range(1, 8)}
        self._pending_out: list[Frame] = []
        self.started = False
        self._build_drive()          # fail early on a bad drive configuration

    # =================================================================== power
    def power_on(self, now: float) -> list[Frame]:
        """Power-on: load defaults and the store, build the drive, boot-up frame."""
        stored = self._load_store()
        overrides = dict(stored.get("plant", {})) if stored else {}
        fresh = overrides == self._plant_overrides      # the drive built in __init__ fits
        self._plant_overrides = overrides
        self._reset_application(stored, rebuild=not fresh)
        self._reset_communication(stored)
        self.started = True
        return self._boot(now)

    def _load_store(self) -> Mapping[str, Any] | None:
        try:
            return self.store.load()
        except (ServotwinError, OSError):
            return None        # a corrupt store is ignored: defaults (and no half-apply)

    def _defaults(self, lo: int, hi: int) -> None:
        for e in self.od.entries():
            if lo <= e.index < hi:
                self.values[(e.index, e.subindex)] = e.default_for(self.node_id)

    def _overlay(self, stored: Mapping[str, Any] | None, lo: int, hi: int) -> None:
        if not stored:
            return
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
            except (ConfigError, TypeError, ValueError, struct.error):
                continue
            if e.check_range(value) is None:
                self.values[(idx, sub)] = value

    def _reset_application(self, stored: Mapping[str, Any] | None, rebuild: bool = True
                           ) -> None:
        self._defaults(0x2000, 0x10000)
        if rebuild:
            self.drive = self._factory(dict(self._plant_overrides))
        self._publish_drive()
        self._overlay(stored, 0x2000, 0x10000)
        self._init_402()
        self._restore_controller(stored)
        self._stage_from_active()

    def _reset_communication(self, stored: Mapping[str, Any] | None) -> None:
        self.sdo = SdoServer(self, timeout=self.config.sdo_timeout, on_abort=self._count_abort)
        self._defaults(0x1000, 0x2000)
        self._overlay(stored, 0x1000, 0x2000)
        self._map_cache: dict[int, list[Entry]] = {}
        self._rpdo_pending: dict[int, bytes] = {}
        self._tpdo_state = {n: {"last": None, "t_last": -math.inf,
                                "syncs": 0, "armed": False, "dirty": True}
                            for n in range(1, 5)}
        self._hb_next = 0.0

    def _boot(self, now: float) -> list[Frame]:
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self._hb_next = now + self.values[(0x1017, 0)] / 1000.0
        return [Frame(0x700 + self.node_id, b"\x00")]

    def _build_drive(self) -> None:
        self.drive = self._factory(dict(self._plant_overrides))
        self._publish_drive()

    def _publish_drive(self) -> None:
        """The drive's plant, loop and controller set into the object dictionary."""
        d = self.drive
        v = self.values
        v[(0x2000, 1)] = d.plant_name
        v[(0x2000, 2)] = d.plant_variant
        names, vals = d.plant_param_names, d.plant_param_values
        if len(names) > MAX_PLANT_PARAMS:
            raise ConfigError(f"plant {d.plant_name!r} has {len(names)} physical parameters, "
                              f"0x2001 holds at most {MAX_PLANT_PARAMS}")
        v[(0x2000, 3)] = ",".join(names)
        v[(0x2001, 0)] = len(names)
        for i in range(1, MAX_PLANT_PARAMS + 1):
            v[(0x2001, i)] = float(vals[i - 1]) if i <= len(names) else 0.0
        v[(0x2010, 1)] = d.Ts
        v[(0x2010, 2)] = d.delay_samples
        v[(0x2010, 3)] = int(_STRUCT_CODES.get(d.structure, 0))
        v[(0x2010, 4)] = d.cycle_ratio
        v[(0x2010, 5)] = d.Ts * d.cycle_ratio
        v[(0x2010, 6)] = 1 if self.config.realtime else 0
        v[(0x2010, 7)] = self.config.increments_per_unit
        v[(0x2010, 8)] = d.structure
        names = tuple(d.param_names())
        if len(names) > MAX_PARAMS:
            raise ConfigError(f"structure {d.structure!r} has {len(names)} parameters, "
                              f"the object dictionary holds at most {MAX_PARAMS}")
        self._param_names = names
        v[(0x2101, 0)] = ",".join(names)
        v[(0x2100, 0)] = len(names)
        v[(0x2104, 0)] = len(names)
        ap = d.active_params
        self._set_active(0, [float(ap[n]) for n in names] if ap else [])
        self._pos_prev: float | None = None

    @property
    def cycle_period(self) -> float:
        """Communication cycle k * Ts [s]."""
        return float(self.values[(0x2010, 5)])

    # ================================================================= frames
    def handle(self, frame: Frame, now: float) -> list[Frame]:
        """Process one received frame; return the frames to send."""
        if not self.started:
            return []
        cid = frame.can_id
        if cid == 0:
            return self._on_nmt(frame.data, now)
        if self.nmt_state is NmtState.STOPPED:
            return []
        sync_id = self.values[(0x1005, 0)] & 0x7FF
        if cid == sync_id:
            return self._on_sync(frame.data, now)
        if cid == 0x600 + self.node_id:
            return self.sdo_request(frame.data, now)
        if self.nmt_state is NmtState.OPERATIONAL:
            n = self._rpdo_for(cid)
            if n is not None:
                return self._on_rpdo(n, frame.data, now)
        return []

    def consumes(self, can_id: int) -> bool:
        """Whether a frame with this identifier is for this node (local delivery)."""
        if not self.started:
            return False
        return can_id in (0, self.values[(0x1005, 0)] & 0x7FF, 0x600 + self.node_id) or \
            self._rpdo_for(can_id) is not None

    def tick(self, now: float) -> list[Frame]:
        """Time-driven work: heartbeat, SDO timeout, event-driven TPDOs."""
        out: list[Frame] = []
        if not self.started:
            return out
        hb = self.values[(0x1017, 0)]
        if hb and now >= self._hb_next:
            out.append(Frame(0x700 + self.node_id, bytes([int(self.nmt_state)])))
            period = hb / 1000.0
            self._hb_next += period
            if self._hb_next <= now:
                self._hb_next = now + period
        out.extend(Frame(0x580 + self.node_id, d) for d in self.sdo.poll(now))
        if self.nmt_state is NmtState.OPERATIONAL:
            out.extend(self._event_tpdos(now))
        return out

    def next_deadline(self, now: float) -> float:
        """When :meth:`tick` next has work (for the runner's receive timeout)."""
        t = now + 0.05
        hb = self.values[(0x1017, 0)]
        if hb:
            t = min(t, self._hb_next)
        return max(t, now)

    # ==================================================================== NMT
    def _on_nmt(self, data: bytes, now: float) -> list[Frame]:
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return []
        try:
            cs = NmtCommand(data[0])
        except ValueError:
            return []
        if cs is NmtCommand.START:
            self.nmt_state = NmtState.OPERATIONAL
            for st in self._tpdo_state.values():
                st["dirty"] = True
        elif cs is NmtCommand.STOP:
            self.nmt_state = NmtState.STOPPED
        elif cs is NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt_state = NmtState.PRE_OPERATIONAL
        elif cs is NmtCommand.RESET_NODE:
            stored = self._load_store()
            self._plant_overrides = dict(stored.get("plant", {})) if stored else {}
            self._reset_application(stored)
            self._reset_communication(stored)
            return self._boot(now)
        elif cs is NmtCommand.RESET_COMMUNICATION:
            self._reset_communication(self._load_store())
            return self._boot(now)
        return []

    # =================================================================== EMCY
    def emcy(self, code: EmcyCode | int, register: ErrorRegister | int = 0,
             info: bytes = b"") -> Frame:
        """Produce an EMCY frame, update 0x1001 and the 0x1003 history."""
        code = int(code)
        if code != 0:
            reg = int(self.values[(0x1001, 0)]) | int(register) | ErrorRegister.GENERIC
            n = int(self.values[(0x1003, 0)])
            for i in range(min(n, 7), 0, -1):
                self.values[(0x1003, i + 1)] = self.values[(0x1003, i)]
            self.values[(0x1003, 1)] = code
            self.values[(0x1003, 0)] = min(n + 1, 8)
        else:
            reg = int(register)
        self.values[(0x1001, 0)] = reg
        data = struct.pack("<HB", code, reg) + info[:5].ljust(5, b"\0")
        return Frame(self.values[(0x1014, 0)] & 0x7FF, data)

    # ================================================================== SYNC
    def _on_sync(self, data: bytes, now: float) -> list[Frame]:
        out: list[Frame] = []
        self._stats[4] += 1
        counter = data[0] if data else None
        # synchronous RPDOs received since the last SYNC take effect now
        if self.nmt_state is NmtState.OPERATIONAL:
            for n, payload in sorted(self._rpdo_pending.items()):
                out.extend(self._apply_rpdo(n, payload))
        self._rpdo_pending.clear()
        if not self.config.realtime:
            out.extend(self.run_cycle(now))
        if self.nmt_state is NmtState.OPERATIONAL:
            out.extend(self._sync_tpdos(counter, now))
        return out

    # ================================================================= cycle
    def run_cycle(self, now: float) -> list[Frame]:
        """One communication cycle: CiA 402 set-points in, k servo samples, monitors."""
        out: list[Frame] = []
        d = self.drive
        inc = self.config.increments_per_unit
        mode = self.values[(0x6061, 0)]
        if self.state402 is S.OPERATION_ENABLED and mode == ModeOfOperation.CYCLIC_SYNC_POSITION:
            d.set_position_setpoint(self.values[(0x607A, 0)] / inc)
        res = d.advance_cycle()
        self._stats[1] += 1
        self._stats[7] = d.sample_index & 0xFFFFFFFF
        pos = float(res.position_actual)
        ref = float(res.reference)
        dt = self.cycle_period
        vel = 0.0 if self._pos_prev is None or dt <= 0 else (pos - self._pos_prev) / dt
        self._pos_prev = pos
        fe = ref - pos
        v = self.values
        v[(0x6064, 0)] = _sat(pos * inc, *_I32)
        v[(0x6062, 0)] = _sat(ref * inc, *_I32)
        v[(0x6074, 0)] = _sat(float(res.command) * 1e6 / v[(0x6076, 0)], -32768, 32767)
        v[(0x606C, 0)] = _sat(vel * inc, *_I32)
        v[(0x60F4, 0)] = _sat(fe * inc, *_I32)
        v[(0x2105, 0)] = _sat(fe * inc, -32768, 32767)
        # following error monitor (0x6065 window, 0x6066 time out)
        window = v[(0x6065, 0)]
        if self.state402 is S.OPERATION_ENABLED and window != 0xFFFFFFFF \
                and abs(fe * inc) > window:
            self._fe_time += dt
            self._fe_flag = True
            if self._fe_time * 1000.0 >= v[(0x6066, 0)] - 1e-9:
                out.extend(self._fault(EmcyCode.FOLLOWING_ERROR, ErrorRegister.DEVICE_PROFILE))
        else:
            self._fe_time = 0.0
            self._fe_flag = False
        # quick stop completion (transition 12 for option codes 0-4)
        if self.state402 is S.QUICK_STOP_ACTIVE and d.move_done \
                and v[(0x605A, 0)] not in cia402.STAY_IN_QUICK_STOP:
            self._set_state(S.SWITCH_ON_DISABLED)
        # target reached (PP): profile done and within the position window
        tgt = self._pp_target
        if tgt is not None:
            within = abs(pos * inc - tgt) <= v[(0x6067, 0)]
            self._win_time = self._win_time + dt if (d.move_done and within) else 0.0
            self._target_reached = d.move_done and within and \
                self._win_time * 1000.0 >= v[(0x6068, 0)]
        self._refresh_recorder()
        self._update_statusword()
        self._touch()
        return out

    # ================================================================ CiA 402
    def _init_402(self) -> None:
        self.state402 = S.NOT_READY_TO_SWITCH_ON
        self._cw_prev = 0
        self._fe_time = 0.0
        self._fe_flag = False
        self._pp_target: int | None = None
        self._target_reached = True
        self._win_time = 0.0
        self._setpoint_ack = False
        self.drive.enabled = False
        self._set_state(S.SWITCH_ON_DISABLED)            # transition 1 (automatic)

    def _set_state(self, new: State402) -> None:
        old = getattr(self, "state402", None)
        self.state402 = new
        d = self.drive
        if new in cia402.ENABLED_STATES and old not in cia402.ENABLED_STATES:
            d.enabled = True
            self._pp_target = None
            self._target_reached = True
            if self.values[(0x6061, 0)] == ModeOfOperation.CYCLIC_SYNC_POSITION:
                d.set_position_setpoint(self.values[(0x607A, 0)]
                                        / self.config.increments_per_unit)
        elif new not in cia402.ENABLED_STATES and old in cia402.ENABLED_STATES:
            d.enabled = False
        if new is S.QUICK_STOP_ACTIVE and old is not S.QUICK_STOP_ACTIVE:
            d.quick_stop(self.values[(0x6085, 0)] / self.config.increments_per_unit)
        self._update_statusword()

    def _fault(self, code: EmcyCode, register: ErrorRegister) -> list[Frame]:
        if self.state402 in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return []
        self._set_state(S.FAULT_REACTION_ACTIVE)         # transition 13
        self.values[(0x603F, 0)] = int(code)
        frame = self.emcy(code, register)
        self._set_state(S.FAULT)                          # transition 14: drive disabled
        return [frame]

    def _on_controlword(self, cw: int) -> list[Frame]:
        out: list[Frame] = []
        prev = self._cw_prev
        self._cw_prev = cw
        cmd = cia402.decode_command(cw, prev)
        new, taken = cia402.step(self.state402, cmd, int(self.values[(0x605A, 0)]))
        if new in cia402.ENABLED_STATES and self.state402 not in cia402.ENABLED_STATES \
                and not self.drive.has_params:
            self._cw_prev = prev
            raise _abort(SdoAbort.DEVICE_STATE, "no controller set: commit one (0x2102) "
                                                "before enabling operation")
        self.values[(0x6040, 0)] = cw
        if taken:
            if 15 in taken:
                self.values[(0x603F, 0)] = 0
                self._fe_flag = False
                out.append(self.emcy(EmcyCode.ERROR_RESET, 0))
            # walk the intermediate states so that enable/disable side effects run
            self._set_state(new)
        # profile position: new set-point handshake (bit 4 edge, bit 12 acknowledge)
        if self.state402 is S.OPERATION_ENABLED and \
                self.values[(0x6061, 0)] == ModeOfOperation.PROFILE_POSITION:
            if cw & Controlword.NEW_SETPOINT and not prev & Controlword.NEW_SETPOINT:
                self._start_pp_move(bool(cw & Controlword.RELATIVE))
            if cw & Controlword.HALT and not prev & Controlword.HALT:
                self.drive.quick_stop(self.values[(0x6084, 0)] / self.config.increments_per_unit)
        if not cw & Controlword.NEW_SETPOINT:
            self._setpoint_ack = False
        self._update_statusword()
        return out

    def _start_pp_move(self, relative: bool) -> None:
        inc = self.config.increments_per_unit
        target = int(self.values[(0x607A, 0)])
        if relative:
            base = self._pp_target if self._pp_target is not None else self.values[(0x6062, 0)]
            target = _sat(base + target, *_I32)
        self.drive.start_move(target / inc, self.values[(0x6081, 0)] / inc,
                              self.values[(0x6083, 0)] / inc)
        self._pp_target = target
        self._target_reached = False
        self._win_time = 0.0
        self._setpoint_ack = True
        self._refresh_recorder()           # a "move" trigger may have started the recorder

    def _update_statusword(self) -> None:
        sw = cia402.state_bits(self.state402) | Statusword.REMOTE
        mode = self.values.get((0x6061, 0), 0)
        if mode == ModeOfOperation.PROFILE_POSITION:
            if self._target_reached:
                sw |= Statusword.TARGET_REACHED
            if self._setpoint_ack:
                sw |= Statusword.SETPOINT_ACK
        elif mode == ModeOfOperation.CYCLIC_SYNC_POSITION:
            if self.state402 is S.OPERATION_ENABLED:
                sw |= Statusword.SETPOINT_ACK      # drive follows the command value
        if self._fe_flag:
            sw |= Statusword.FOLLOWING_ERROR
        if self.values.get((0x1001, 0), 0) and self.state402 is not S.FAULT:
            sw |= Statusword.WARNING       # an error was reported by EMCY (0x1001 != 0)
        self.values[(0x6041, 0)] = int(sw)

    # ============================================================ controller
    def _set_active(self, set_id: int, values: Sequence[float]) -> None:
        v = self.values
        v[(0x2103, 1)] = int(set_id)
        v[(0x2103, 2)] = codecs.param_set_crc32(values)
        v[(0x2103, 3)] = len(values)
        v[(0x2102, 0)] = int(set_id)
        for i in range(1, MAX_PARAMS + 1):
            v[(0x2104, i)] = float(values[i - 1]) if i <= len(values) else 0.0

    def _stage_from_active(self) -> None:
        for i in range(1, MAX_PARAMS + 1):
            self.values[(0x2100, i)] = self.values[(0x2104, i)]

    def _active_values(self) -> list[float]:
        n = int(self.values[(0x2103, 3)])
        return [self.values[(0x2104, i)] for i in range(1, n + 1)]

    def _restore_controller(self, stored: Mapping[str, Any] | None) -> None:
        ctl = (stored or {}).get("controller")
        if not isinstance(ctl, dict) or ctl.get("structure") != self.drive.structure:
            return
        values = ctl.get("values")
        if not isinstance(values, list) or len(values) != len(self._param_names):
            return
        try:
            vals = [float(x) for x in values]
            params = dict(zip(self._param_names, vals))
            self.drive.validate_params(params)
            self.drive.apply_params(params)
        except (ServotwinError, TypeError, ValueError):
            return                                    # stored set refused: keep defaults
        self._set_active(int(ctl.get("set_id", 0)) & 0xFFFFFFFF, vals)

    def commit(self, set_id: int) -> None:
        """Validate the whole staged set and swap it in (0x2102); all or nothing.

        Raises
        ------
        SdoAbortError
            0x08000022 in fault reaction or while a profile move runs; 0x06090030 for a
            non-finite or out-of-range value; 0x08000020 for a set the loop refuses
            (closed loop unstable on the declared model).
        """
        if self.state402 is S.FAULT_REACTION_ACTIVE or (
                self.state402 in cia402.ENABLED_STATES and not self.drive.move_done):
            raise _abort(SdoAbort.DEVICE_STATE, "a move is running")
        n = len(self._param_names)
        vals = [float(self.values[(0x2100, i)]) for i in range(1, n + 1)]
        params = dict(zip(self._param_names, vals))
        try:
            codecs.check_finite(self._param_names, vals)
            self.drive.validate_params(params)
        except DesignError as err:
            raise _abort(SdoAbort.CANNOT_STORE, str(err)) from err
        except ConfigError as err:
            raise _abort(SdoAbort.INVALID_VALUE, str(err)) from err
        try:
            self.drive.apply_params(params)
        except DesignError as err:
            raise _abort(SdoAbort.CANNOT_STORE, str(err)) from err
        except ConfigError as err:
            raise _abort(SdoAbort.INVALID_VALUE, str(err)) from err
        self._set_active(set_id, vals)

    # ============================================================== recorder
    def _refresh_recorder(self) -> None:
        rec = self.drive.recorder
        self.values[(0x2200, 6)] = int(rec.state_code)
        self.values[(0x2200, 7)] = int(rec.captured)
        self.values[(0x2300, 9)] = 1 if self.drive.excitation.active else 0

    def _recorder_control(self, value: int) -> None:
        rec = self.drive.recorder
        v = self.values
        if value == 1:
            try:
                rec.configure(signals=codecs.split_names(v[(0x2200, 1)]),
                              length=int(v[(0x2200, 2)]), decimation=int(v[(0x2200, 3)]),
                              trigger=int(v[(0x2200, 4)]))
                rec.arm()
            except ConfigError as err:
                raise _abort(SdoAbort.INVALID_VALUE, str(err)) from err
        elif value == 2:
            rec.stop()
        self._refresh_recorder()

    def _recorder_blob(self) -> bytes:
        data = self.drive.recorder.capture()
        if data is None:
            raise _abort(SdoAbort.NO_DATA, "nothing recorded")
        return data.encode()

    def _excitation_control(self, value: int) -> None:
        v = self.values
        exc = self.drive.excitation
        if value == 1:
            try:
                exc.start(kind=int(v[(0x2300, 1)]), f0=v[(0x2300, 2)], f1=v[(0x2300, 3)],
                          amplitude=v[(0x2300, 4)], point=int(v[(0x2300, 5)]),
                          duration_s=v[(0x2300, 6)], seed=int(v[(0x2300, 7)]))
            except ConfigError as err:
                raise _abort(SdoAbort.INVALID_VALUE, str(err)) from err
        else:
            exc.stop()
        self._refresh_recorder()

    # ================================================================== store
    def snapshot(self) -> dict[str, Any]:
        """The body 0x1010 saves: persistent entries, plant overrides, active set."""
        entries = {f"{e.index:04X}:{e.subindex:02X}": self.values[(e.index, e.subindex)]
                   for e in self.od.entries() if e.persist and e.index != 0x2001}
        if not self._active_values():
            return {"node_id": self.node_id, "entries": entries,
                    "plant": dict(self._plant_overrides)}
        return {"node_id": self.node_id, "entries": entries,
                "plant": dict(self._plant_overrides),
                "controller": {"structure": self.drive.structure,
                               "set_id": int(self.values[(0x2103, 1)]),
                               "crc32": int(self.values[(0x2103, 2)]),
                               "names": list(self._param_names),
                               "values": self._active_values()}}

    # ==================================================================== PDO
    def _rpdo_for(self, cid: int) -> int | None:
        for n in range(1, 5):
            cob = self.values[(0x1400 + n - 1, 1)]
            if not cob & 0x80000000 and cob & 0x7FF == cid:
                return n
        return None

    def _mapping(self, map_index: int) -> list[Entry]:
        cached = self._map_cache.get(map_index)
        if cached is not None:
            return cached
        out = []
        for i in range(1, int(self.values[(map_index, 0)]) + 1):
            m = self.values[(map_index, i)]
            e = self.od.entry(m >> 16, (m >> 8) & 0xFF)
            if e is not None:
                out.append(e)
        self._map_cache[map_index] = out
        return out

    def _on_rpdo(self, n: int, data: bytes, now: float) -> list[Frame]:
        self._stats[5] += 1
        entries = self._mapping(0x1600 + n - 1)
        need = sum(e.size or 0 for e in entries)
        if len(data) < need:
            return [self.emcy(EmcyCode.PDO_LENGTH, ErrorRegister.COMMUNICATION)]
        out: list[Frame] = []
        if len(data) > need:
            out.append(self.emcy(EmcyCode.PDO_LENGTH_EXCEEDED, ErrorRegister.COMMUNICATION))
        if self.values[(0x1400 + n - 1, 2)] <= 240:
            self._rpdo_pending[n] = bytes(data)
            return out
        out.extend(self._apply_rpdo(n, data))
        return out

    def _apply_rpdo(self, n: int, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        off = 0
        writes = []
        for e in self._mapping(0x1600 + n - 1):
            size = e.size or 0
            writes.append((e, data[off:off + size]))
            off += size
        # the whole PDO is one set-point: data first, the controlword (which may latch a
        # new set-point or change state) last
        writes.sort(key=lambda w: w[0].index == 0x6040)
        for e, chunk in writes:
            try:
                out.extend(self.write_entry(e, decode_value(e.data_type, chunk)))
            except (SdoAbortError, ConfigError):
                pass    # an RPDO value out of range is dropped, the others still apply
        self._touch()
        return out

    def _pack_tpdo(self, n: int) -> bytes:
        return b"".join(encode_value(e.data_type, self.read_entry(e))
                        for e in self._mapping(0x1A00 + n - 1))

    def _tpdo_enabled(self, n: int) -> int | None:
        cob = self.values[(0x1800 + n - 1, 1)]
        if cob & 0x80000000 or not self.values[(0x1A00 + n - 1, 0)]:
            return None
        return cob & 0x7FF

    def _sync_tpdos(self, counter: int | None, now: float) -> list[Frame]:
        out: list[Frame] = []
        for n in range(1, 5):
            cob = self._tpdo_enabled(n)
            if cob is None:
                continue
            tt = self.values[(0x1800 + n - 1, 2)]
            st = self._tpdo_state[n]
            if tt > 240:
                continue
            start = self.values[(0x1800 + n - 1, 6)]
            if start and self.values[(0x1019, 0)] and not st["armed"]:
                if counter != start:
                    continue
                st["armed"] = True
                st["syncs"] = 0
            data = self._pack_tpdo(n)
            if tt == 0:                     # acyclic synchronous: on change, at SYNC
                if data == st["last"]:
                    continue
            else:
                st["syncs"] += 1
                if (st["syncs"] - 1) % tt:
                    continue
            st["last"] = data
            st["t_last"] = now
            self._stats[6] += 1
            out.append(Frame(cob, data))
        return out

    def _event_tpdos(self, now: float) -> list[Frame]:
        out: list[Frame] = []
        for n in range(1, 5):
            cob = self._tpdo_enabled(n)
            if cob is None:
                continue
            ci = 0x1800 + n - 1
            if self.values[(ci, 2)] < 254:
                continue
            st = self._tpdo_state[n]
            inhibit = self.values[(ci, 3)] * 1e-4
            timer = self.values[(ci, 5)] / 1000.0
            if now - st["t_last"] < inhibit:
                continue
            data = self._pack_tpdo(n) if st["dirty"] or timer else None
            changed = data is not None and data != st["last"]
            due = timer > 0 and now - st["t_last"] >= timer
            st["dirty"] = False
            if changed or due:
                st["last"] = data
                st["t_last"] = now
                self._stats[6] += 1
                out.append(Frame(cob, data))  # type: ignore[arg-type]
        return out

    def _check_map_entry(self, value: int, rpdo: bool = False) -> None:
        if value == 0:
            return
        idx, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        e = self.od.entry(idx, sub)
        if e is None:
            raise _abort(SdoAbort.NO_OBJECT if idx not in self.od else SdoAbort.NO_SUBINDEX)
        if not e.pdo:
            raise _abort(SdoAbort.NOT_MAPPABLE, f"0x{idx:04X}:{sub} is not PDO mappable")
        if bits != e.bits:
            raise _abort(SdoAbort.INCOMPATIBLE, f"0x{idx:04X}:{sub} has {e.bits} bits")
        if rpdo and not e.access.writable:
            raise _abort(SdoAbort.NOT_MAPPABLE, f"0x{idx:04X}:{sub} is read-only (RPDO)")

    def _pdo_write(self, e: Entry, value: int) -> None:
        idx, sub = e.index, e.subindex
        is_map = idx >= 0x1600 and (0x1600 <= idx < 0x1800 or 0x1A00 <= idx < 0x1C00)
        if is_map:
            com = idx - 0x200
            valid = not self.values[(com, 1)] & 0x80000000
            if sub == 0:
                if value and valid:
                    raise _abort(SdoAbort.DEVICE_STATE, "invalidate the PDO first")
                bits = 0
                for i in range(1, value + 1):
                    m = self.values[(idx, i)]
                    if m == 0:
                        raise _abort(SdoAbort.INCOMPATIBLE, f"mapping entry {i} is empty")
                    self._check_map_entry(m, rpdo=idx < 0x1800)
                    bits += m & 0xFF
                if bits > 64:
                    raise _abort(SdoAbort.PDO_LENGTH, f"{bits} bits > 64")
            else:
                if self.values[(idx, 0)] != 0 or valid:
                    raise _abort(SdoAbort.DEVICE_STATE,
                                 "set sub-index 0 to 0 and invalidate the PDO first")
                self._check_map_entry(value, rpdo=idx < 0x1800)
        elif sub == 1:
            old = self.values[(idx, 1)]
            if value & 0x1FFFF800 and not value & 0x20000000:
                raise _abort(SdoAbort.INVALID_VALUE, "only 11-bit CAN ids")
            if not old & 0x80000000 and not value & 0x80000000 and \
                    (old & 0x7FF) != (value & 0x7FF):
                raise _abort(SdoAbort.INVALID_VALUE, "invalidate the PDO to change its id")
        elif sub == 2:
            if 241 <= value <= 253:
                raise _abort(SdoAbort.INVALID_VALUE,
                             f"transmission type {value} not supported (0-240, 254, 255)")
        self.values[(idx, sub)] = value
        self._map_cache.clear()
        n = (idx & 0x1FF) + 1
        if 0x1800 <= idx < 0x1C00 and n in self._tpdo_state:
            self._tpdo_state[n].update(last=None, armed=False, syncs=0, dirty=True)

    # =========================================================== OD access
    def sdo_fixed_size(self, index: int, subindex: int) -> int | None:
        e = self.od.entry(index, subindex)
        return None if e is None else type_size(e.data_type)

    def _entry(self, index: int, subindex: int) -> Entry:
        e = self.od.lookup(index, subindex)
        if isinstance(e, SdoAbort):
            raise _abort(e)
        return e

    def sdo_read(self, index: int, subindex: int) -> bytes:
        e = self._entry(index, subindex)
        if not e.access.readable:
            raise _abort(SdoAbort.WRITE_ONLY)
        return encode_value(e.data_type, self.read_entry(e))

    def read_entry(self, e: Entry) -> Any:
        """The current value of an entry (dynamic ones computed)."""
        key = (e.index, e.subindex)
        if key == (0x2002, 0):
            return codecs.encode_plant_model(self.drive.nominal_model)
        if key == (0x2201, 0):
            return self._recorder_blob()
        if key == (0x2106, 0):
            return codecs.pack_params([self.values[(0x2100, i)] for i in
                                       range(1, len(self._param_names) + 1)])
        if key == (0x1010, 1) or key == (0x1011, 1):
            return 1
        if e.index == 0x2400 and e.subindex:
            return self._stats[e.subindex] & 0xFFFFFFFF
        return self.values[key]

    def sdo_check_write(self, index: int, subindex: int, size: int | None) -> None:
        e = self._entry(index, subindex)
        if not e.access.writable:
            raise _abort(SdoAbort.READ_ONLY)
        fixed = e.size
        if fixed is not None and size is not None and size != fixed:
            raise _abort(SdoAbort.LENGTH_TOO_HIGH if size > fixed else SdoAbort.LENGTH_TOO_LOW)

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        self.sdo_check_write(index, subindex, len(data))
        e = self._entry(index, subindex)
        try:
            value = decode_value(e.data_type, data)
        except ConfigError as err:
            raise _abort(SdoAbort.LENGTH_MISMATCH, str(err)) from err
        self._pending_out.extend(self.write_entry(e, value))
        self._touch()

    def _touch(self) -> None:
        """Mapped data may have changed: event-driven TPDOs compare at the next tick."""
        for st in self._tpdo_state.values():
            st["dirty"] = True

    def write_entry(self, e: Entry, value: Any) -> list[Frame]:
        """Write one entry through its checks and side effects (SDO and RPDO path).

        Raises
        ------
        SdoAbortError
            The write is refused; nothing changed.
        """
        idx, sub = e.index, e.subindex
        staged = idx == 0x2100
        if not staged:
            code = e.check_range(value)
            if code is not None:
                raise _abort(code, f"0x{idx:04X}:{sub} = {value!r} outside "
                                   f"[{e.low}, {e.high}]")
        if staged or idx == 0x2001:
            limit = len(self._param_names) if staged else int(self.values[(0x2001, 0)])
            if sub > limit:
                raise _abort(SdoAbort.NO_SUBINDEX, f"entry {sub} > {limit} in use")
        if idx == 0x6040:
            return self._on_controlword(int(value))
        if idx == 0x6060:
            try:
                mode = ModeOfOperation(value)
            except ValueError as err:
                raise _abort(SdoAbort.INVALID_VALUE, f"mode {value} not supported "
                                                     "(0, 1 PP, 8 CSP)") from err
            self.values[(0x6060, 0)] = int(mode)
            self.values[(0x6061, 0)] = int(mode)
            self._pp_target = None
            self._target_reached = True
            self._update_statusword()
            return []
        if idx == 0x1010:
            if value != SAVE_SIGNATURE:
                raise _abort(SdoAbort.CANNOT_STORE, "signature must be 'save' (0x65766173)")
            try:
                self.store.save(self.snapshot())
            except (OSError, ServotwinError, ValueError) as err:
                raise _abort(SdoAbort.CANNOT_STORE, f"store failed: {err}") from err
            return []
        if idx == 0x1011:
            if value != LOAD_SIGNATURE:
                raise _abort(SdoAbort.CANNOT_STORE, "signature must be 'load' (0x64616F6C)")
            try:
                self.store.clear()
            except OSError as err:
                raise _abort(SdoAbort.CANNOT_STORE, f"restore failed: {err}") from err
            return []
        if idx == 0x1003:
            if value != 0:
                raise _abort(SdoAbort.INVALID_VALUE, "only 0 clears the error history")
            for i in range(0, 9):
                self.values[(0x1003, i)] = 0
            return []
        if 0x1400 <= idx < 0x1C00:
            self._pdo_write(e, int(value))
            return []
        if idx == 0x1005 and value & 0xFFFFF800:
            raise _abort(SdoAbort.INVALID_VALUE, "this node consumes SYNC only (bit 30 "
                                                 "generate, 29-bit ids not supported)")
        if idx == 0x2102:
            self.commit(int(value))
            return []
        if idx == 0x2106:
            n = len(self._param_names)
            if len(value) != 8 * n:
                raise _abort(SdoAbort.LENGTH_TOO_HIGH if len(value) > 8 * n
                             else SdoAbort.LENGTH_TOO_LOW, f"need {8 * n} bytes")
            vals = codecs.unpack_params(value)
            for i, x in enumerate(vals, 1):
                self.values[(0x2100, i)] = x
            return []
        if idx == 0x2001:
            self._write_plant_param(sub, float(value))
            return []
        if idx == 0x2200 and sub == 5:
            self._recorder_control(int(value))
            return []
        if idx == 0x2300 and sub == 8:
            self._excitation_control(int(value))
            return []
        self.values[(idx, sub)] = value
        return []

    def _write_plant_param(self, sub: int, value: float) -> None:
        if self.state402 in cia402.ENABLED_STATES or self.state402 is S.FAULT_REACTION_ACTIVE:
            raise _abort(SdoAbort.DEVICE_STATE, "plant parameters are writable only when "
                                                "not operation enabled")
        name = self.drive.plant_param_names[sub - 1]
        old_over = dict(self._plant_overrides)
        old_drive = self.drive
        saved = {k: self.values[k] for k in self.values if k[0] in (0x2000, 0x2001, 0x2010,
                                                                     0x2100, 0x2101, 0x2102,
                                                                     0x2103, 0x2104)}
        active = dict(zip(self._param_names, self._active_values()))
        set_id = self.values[(0x2103, 1)]
        self._plant_overrides[name] = value
        try:
            self._build_drive()
        except (ServotwinError, ValueError) as err:
            self._plant_overrides = old_over
            self.drive = old_drive
            self.values.update(saved)
            raise _abort(SdoAbort.INVALID_VALUE, str(err)) from err
        try:   # keep the active set when it is still valid on the new declared model
            if active and tuple(active) == self._param_names:
                self.drive.validate_params(active)
                self.drive.apply_params(active)
                self._set_active(set_id, list(active.values()))
        except ServotwinError:
            pass
        self._stage_from_active()
        self.drive.enabled = False

    # ============================================================== helpers
    def _count_abort(self, code: int) -> None:
        self._stats[3] += 1

    def count_overrun(self) -> None:
        """The real-time pacer started a cycle more than one period late (0x2400:2)."""
        self._stats[2] += 1

    def statistic(self, sub: int) -> int:
        """0x2400:sub (1 cycles, 2 overruns, 3 SDO aborts, 4 SYNC, 5 RPDO, 6 TPDO)."""
        return self._stats[sub]

    def sdo_request(self, data: bytes, now: float) -> list[Frame]:
        """SDO frame in, response frames out (plus side-effect frames such as EMCY)."""
        self._pending_out = []
        resp = [Frame(0x580 + self.node_id, d) for d in self.sdo.handle(data, now)]
        side, self._pending_out = self._pending_out, []
        return side + resp
