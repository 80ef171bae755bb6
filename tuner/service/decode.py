"""Pure decoders: CAN frames in, telemetry samples, drive state and events out.

Nothing here opens a bus or a Zenoh session or reads a clock: every input carries its
time. :class:`BusMonitor` is the one ``notify(can_id, data, t)`` seam of the service's
bus side (the signature of ``canopen.Network.notify``); it returns what happened as data
(:class:`DriveSample`, :class:`~protocol.schemas.DriveState`,
:class:`~protocol.schemas.DriveEvent`, :class:`Liveliness`, :class:`StartNode`) and the
I/O layer publishes it.

Frames decoded (CiA 301 pre-defined connection set, COB-ID = function code + node id):

* ``0x700 + n`` boot-up (one byte 0x00) and heartbeat (one byte NMT state);
* ``0x080 + n`` EMCY (U16 error code, U8 error register, 5 bytes manufacturer info);
* ``0x180/0x280/0x380/0x480 + n`` TPDO 1-4, decoded with the drive's TPDO mapping
  (:class:`TpdoLayout`, by default the EDS defaults of :mod:`protocol.od`);
* ``0x080`` (SYNC) is the master's own frame and closes a communication cycle
  (:meth:`BusMonitor.on_sync`).

A drive's sample of a cycle is made only when all its synchronous TPDOs of that cycle
came in (a cycle with one missing is no sample: the batcher turns it into a gap record).
Its cycle number is the drive's own cycle counter 0x2400:1 when a synchronous TPDO maps
it (the lockstep handshake does) and ``drive_clock`` is on (lockstep), unwrapped past
2**32; otherwise the number of the SYNC it answered. A boot-up starts a new run
(``boot`` + 1): the drive's counter starts again at 0.

What the service has not seen it does not show: after a boot-up the active set is
unknown (None) until it is read again, and while the heartbeat is lost NMT and CiA 402
states are ``UNKNOWN``.

Telemetry values are bus values: positions and following errors in increments (the
drive's 0x2010:7 gives increments per plant output unit), statusword as an integer.
``torque`` is the first torque object mapped in a TPDO (0x6074 torque demand, in TPDO3
by default; 0x6077 torque actual; 0x6071 target torque), in per mille of the motor rated
torque 0x6076; NaN when a drive maps none.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence, Union

from protocol.errors import ConfigError
from protocol.paramset import crc_text
from protocol.keys import drive_id
from protocol.od import (
    OD, DataType, EmcyCode, ErrorRegister, FunctionCode, NmtState, ObjectDictionary,
    State402, decode_value, state_from_statusword, type_size,
)
from protocol.schemas import DriveEvent, DriveState
from tuner.service.telemetry import Sample

SYNC_ID = 0x080
_EMCY = struct.Struct("<HB5s")
_TPDO_FUNCS = (FunctionCode.TPDO1, FunctionCode.TPDO2, FunctionCode.TPDO3,
               FunctionCode.TPDO4)
_RPDO_FUNCS = (FunctionCode.RPDO1, FunctionCode.RPDO2, FunctionCode.RPDO3,
               FunctionCode.RPDO4)
_SIZES = {dt: s for dt in DataType if (s := type_size(dt)) is not None}
POSITION = (0x6064, 0)
FOLLOWING_ERROR_32 = (0x60F4, 0)
FOLLOWING_ERROR_16 = (0x2105, 0)
STATUSWORD = (0x6041, 0)
MODE_DISPLAY = (0x6061, 0)
TORQUE_OBJECTS = ((0x6074, 0), (0x6077, 0), (0x6071, 0))
CYCLE_COUNTER = (0x2400, 1)
UNKNOWN = "UNKNOWN"
#: statusword (mask, value) -> CiA 402 state (the statusword table of CiA 402;
#: protocol.od.STATE_BITS are the values this drive sets)
NMT_NAMES: Mapping[int, str] = {NmtState.INITIALISING: "INITIALISING",
                                NmtState.STOPPED: "STOPPED",
                                NmtState.OPERATIONAL: "OPERATIONAL",
                                NmtState.PRE_OPERATIONAL: "PRE-OPERATIONAL"}


# ----------------------------------------------------------------- frame-level
def classify(can_id: int) -> tuple[str, int]:
    """``(kind, node id)`` of an 11-bit identifier.

    kind is one of ``nmt``, ``sync``, ``emcy``, ``tpdo1``..``tpdo4``, ``rpdo``, ``sdo_tx``,
    ``sdo_rx``, ``heartbeat``, ``other``; node id 0 where the frame has none.
    """
    if can_id == 0:
        return "nmt", 0
    if can_id == SYNC_ID:
        return "sync", 0
    func, node = can_id & 0x780, can_id & 0x7F
    if node == 0 or can_id > 0x7FF:
        return "other", 0
    if func == FunctionCode.EMCY:
        return "emcy", node
    for i, f in enumerate(_TPDO_FUNCS, 1):
        if func == f:
            return f"tpdo{i}", node
    if func in _RPDO_FUNCS:
        return "rpdo", node
    if func == FunctionCode.SDO_TX:
        return "sdo_tx", node
    if func == FunctionCode.SDO_RX:
        return "sdo_rx", node
    if func == FunctionCode.HEARTBEAT:
        return "heartbeat", node
    return "other", 0


def state402(statusword: int) -> State402:
    """The CiA 402 state a statusword shows."""
    return state_from_statusword(statusword) or State402.NOT_READY_TO_SWITCH_ON


def state402_name(state: State402) -> str:
    return state.name.replace("_", " ")


def nmt_name(state: int) -> str:
    return NMT_NAMES.get(state, f"UNKNOWN(0x{state:02X})")


@dataclass(frozen=True)
class Emcy:
    """A decoded EMCY frame (code, error register 0x1001, manufacturer bytes)."""

    code: int
    register: int
    info: bytes

    @property
    def name(self) -> str:
        try:
            return EmcyCode(self.code).name
        except ValueError:
            return f"0x{self.code:04X}"

    @property
    def register_bits(self) -> tuple[str, ...]:
        return tuple(b.name or "" for b in ErrorRegister if self.register & b)

    def to_dict(self) -> dict[str, object]:
        return {"code": self.code, "code_hex": f"0x{self.code:04X}", "name": self.name,
                "register": self.register, "register_bits": list(self.register_bits),
                "info": self.info.hex()}


def decode_emcy(data: bytes) -> Emcy:
    """Decode an EMCY payload (CiA 301: 8 bytes; shorter payloads are zero padded).

    Raises
    ------
    ConfigError
        When the payload has fewer than 3 bytes (no code and register).
    """
    if len(data) < 3:
        raise ConfigError(f"EMCY payload has {len(data)} bytes, needs >= 3")
    code, reg, info = _EMCY.unpack(bytes(data[:8]).ljust(8, b"\0"))
    return Emcy(code, reg, info)


# ------------------------------------------------------------------ TPDO layout
@dataclass(frozen=True)
class TpdoLayout:
    """Mapping of one node's TPDOs: COB-ID -> mapped objects in order.

    ``pdos`` maps the COB-ID to a tuple of ``((index, subindex), DataType)``;
    ``cyclic`` holds the COB-IDs sent after every SYNC (transmission type 1), i.e. those
    a communication cycle waits for (None: all of ``pdos``).
    """

    pdos: Mapping[int, tuple[tuple[tuple[int, int], DataType], ...]]
    cyclic: frozenset[int] | None = None

    @property
    def per_cycle(self) -> frozenset[int]:
        """COB-IDs expected after each SYNC."""
        return frozenset(self.pdos) if self.cyclic is None else self.cyclic

    @property
    def counter_cob(self) -> int | None:
        """The synchronous TPDO that maps the cycle counter 0x2400:1, if one does."""
        for cob in sorted(self.per_cycle):
            if any(k == (0x2400, 1) for k, _ in self.pdos.get(cob, ())):
                return cob
        return None

    def decode(self, cob_id: int, data: bytes) -> dict[tuple[int, int], int | float]:
        """Values of one TPDO, keyed by (index, subindex).

        Raises
        ------
        ConfigError
            When the COB-ID is not mapped or the payload is shorter than the mapping.
        """
        entries = self.pdos.get(cob_id)
        if entries is None:
            raise ConfigError(f"COB-ID 0x{cob_id:03X} is not a TPDO of this layout")
        out: dict[tuple[int, int], int | float] = {}
        off = 0
        for k, dt in entries:
            size = _SIZES[dt]
            if off + size > len(data):
                raise ConfigError(f"TPDO 0x{cob_id:03X} has {len(data)} bytes, its "
                                  f"mapping needs {sum(_SIZES[d] for _, d in entries)}")
            out[k] = decode_value(dt, bytes(data[off:off + size]))
            off += size
        return out

    @classmethod
    def from_od_defaults(cls, node_id: int, od: ObjectDictionary = OD) -> "TpdoLayout":
        """The EDS default mapping of ``node_id`` (valid PDOs only)."""
        tpdos = {}
        for n in range(1, 5):
            cob = od.entry(0x1800 + n - 1, 1)
            count = od.entry(0x1A00 + n - 1, 0)
            assert cob is not None and count is not None
            words = []
            for i in range(1, int(count.default) + 1):
                w = od.entry(0x1A00 + n - 1, i)
                assert w is not None
                words.append(int(w.default))
            trans = od.entry(0x1800 + n - 1, 2)
            assert trans is not None
            tpdos[n] = (int(cob.default_for(node_id)), words, int(trans.default))
        return cls.from_entries(node_id, tpdos, od)

    @classmethod
    def from_entries(cls, node_id: int,
                     tpdos: Mapping[int, tuple[int, Sequence[int]] | tuple[int, Sequence[int],
                                                                           int]],
                     od: ObjectDictionary = OD) -> "TpdoLayout":
        """Build from raw 0x1800+n:1 COB-IDs, 0x1A00+n mapping words and (optionally)
        0x1800+n:2 transmission types, as read by SDO.

        Raises
        ------
        ConfigError
            When a mapping word names an object that is not in the dictionary.
        """
        pdos = {}
        cyclic = set()
        for n, spec in tpdos.items():
            cob, words = int(spec[0]), spec[1]
            trans = int(spec[2]) if len(spec) > 2 else 1
            if cob & 0x80000000 or not words:
                continue
            entries = []
            for w in words:
                idx, sub, bits = w >> 16, (w >> 8) & 0xFF, w & 0xFF
                e = od.entry(idx, sub)
                if e is None or e.bits != bits:
                    raise ConfigError(f"TPDO{n} of node {node_id} maps 0x{idx:04X}:{sub} "
                                      f"({bits} bits), not a mappable object of the EDS")
                entries.append(((idx, sub), e.data_type))
            pdos[cob & 0x7FF] = tuple(entries)
            if trans == 1:
                cyclic.add(cob & 0x7FF)
        return cls(pdos, frozenset(cyclic))


# ---------------------------------------------------------- heartbeat consumer
@dataclass
class _Heartbeat:
    last: float
    period: float
    learned: bool = False


class HeartbeatConsumer:
    """Heartbeat loss detection per node, time explicit.

    A node is lost when no heartbeat came for ``factor`` heartbeat periods (CiA 301
    consumer time); the period is the drive's 0x1017 when told (:meth:`set_period`),
    else the last interval observed between two frames of the node (boot-up or
    heartbeat), else ``default_period``. With ``factor`` < 3 the loss is declared within
    3 periods when :meth:`check` runs at least every ``(3 - factor)`` periods.

    Parameters
    ----------
    default_period : float
        Period assumed before one is known [s].
    factor : float
        Consumer timeout in producer periods, in (1, 3).
    """

    def __init__(self, default_period: float = 1.0, factor: float = 2.0) -> None:
        if not (isinstance(default_period, (int, float)) and default_period > 0):
            raise ConfigError(f"default heartbeat period (={default_period!r}) must be > 0 s")
        if not (isinstance(factor, (int, float)) and 1.0 < factor < 3.0):
            raise ConfigError(f"heartbeat timeout factor (={factor!r}) must be in (1, 3)")
        self.default_period = float(default_period)
        self.factor = float(factor)
        self._nodes: dict[int, _Heartbeat] = {}

    def seen(self, node: int, t: float, bootup: bool = False) -> bool:
        """Record a heartbeat (or boot-up) of ``node`` at ``t``; True if it was not alive."""
        hb = self._nodes.get(node)
        if hb is None:
            self._nodes[node] = _Heartbeat(t, self.default_period)
            return True
        if not hb.learned and t > hb.last and not bootup:
            hb.period = t - hb.last
        hb.last = t
        return False

    def set_period(self, node: int, period: float) -> None:
        """The producer period read from the drive (0x1017 [ms] / 1000) [s]."""
        hb = self._nodes.get(node)
        if hb is not None and period > 0:
            hb.period = float(period)
            hb.learned = True

    def period(self, node: int) -> float:
        hb = self._nodes.get(node)
        return hb.period if hb is not None else self.default_period

    def deadline(self, node: int) -> float:
        """Time at which ``node`` counts as lost if nothing more arrives [s]."""
        hb = self._nodes[node]
        return hb.last + self.factor * hb.period

    def check(self, t: float) -> list[int]:
        """Nodes whose heartbeat timed out at ``t`` (forgotten: the next one is new)."""
        lost = [n for n, hb in self._nodes.items() if t > hb.last + self.factor * hb.period]
        for n in lost:
            del self._nodes[n]
        return lost

    @property
    def alive(self) -> tuple[int, ...]:
        return tuple(sorted(self._nodes))


# ------------------------------------------------------------------- outputs
@dataclass(frozen=True)
class Liveliness:
    """The drive's ``alive`` token must be declared (True) or undeclared (False)."""

    drive: str
    node: int
    alive: bool


@dataclass(frozen=True)
class StartNode:
    """The master should send NMT START to ``node`` (it booted or sits pre-operational)."""

    node: int


@dataclass(frozen=True)
class DriveSample:
    """One communication cycle's telemetry of one drive."""

    drive: str
    node: int
    sample: Sample


Output = Union[DriveSample, DriveState, DriveEvent, Liveliness, StartNode]


@dataclass
class _Drive:
    node: int
    name: str
    layout: TpdoLayout
    nmt: int = NmtState.INITIALISING
    statusword: int | None = None
    mode: int = 0
    set_id: int | None = None
    set_crc: int | None = None
    set_verified: bool | None = None
    boot: int = 0
    counter_last: int | None = None     # unwrapped drive cycle counter of the last sample
    cycle: dict[tuple[int, int], int | float] = field(default_factory=dict)
    cycle_cobs: set[int] = field(default_factory=set)
    last_state: DriveState | None = None
    start_sent: bool = False
    pending: bool = False          # TPDOs of the last SYNC still expected
    lost: bool = False             # its heartbeat timed out (until it is seen again)
    awaiting: bool = False         # seen or booted, not yet discovered by the service


class BusMonitor:
    """The service's view of every drive on one bus, fed frame by frame.

    Parameters
    ----------
    bus_name : str
        ``<bus>`` of the drive ids (``udp``, ``can0``, ...).
    cycle : float
        Communication cycle = SYNC period [s]; sample time = SYNC index * cycle.
    heartbeat : HeartbeatConsumer, optional
    start_nodes : bool
        Ask for NMT START of drives that boot or report PRE-OPERATIONAL (the service is
        the bus master; without START no PDO flows).
    layouts : mapping node -> TpdoLayout, optional
        Known TPDO mappings; others use the EDS defaults.
    """

    def __init__(self, bus_name: str, cycle: float = 1e-3,
                 heartbeat: HeartbeatConsumer | None = None, start_nodes: bool = True,
                 layouts: Mapping[int, TpdoLayout] | None = None,
                 drive_clock: bool = True) -> None:
        if not (isinstance(cycle, (int, float)) and cycle > 0):
            raise ConfigError(f"cycle (={cycle!r}) must be > 0 s")
        drive_id(bus_name, 1)
        self.bus_name = bus_name
        self.cycle = float(cycle)
        self.heartbeat = heartbeat or HeartbeatConsumer()
        self.start_nodes = start_nodes
        self._layouts = dict(layouts or {})
        self.drives: dict[int, _Drive] = {}
        self.drive_clock = drive_clock
        self.sync_index = 0            # the last SYNC sent (its TPDOs are arriving)
        self.samples = 0               # complete cycles decoded into samples
        self.incomplete_cycles = 0     # cycles of which some TPDOs never came
        self.unknown_frames = 0
        self.bad_frames = 0
        self.unmapped_tpdos = 0

    # ------------------------------------------------------------ helpers
    def drive_name(self, node: int) -> str:
        return drive_id(self.bus_name, node)

    def _drive(self, node: int) -> _Drive:
        d = self.drives.get(node)
        if d is None:
            layout = self._layouts.get(node) or TpdoLayout.from_od_defaults(node)
            d = _Drive(node, self.drive_name(node), layout)
            self.drives[node] = d
        return d

    def set_layout(self, node: int, layout: TpdoLayout) -> None:
        self._layouts[node] = layout
        if node in self.drives:
            self.drives[node].layout = layout

    def cycle_complete(self) -> bool:
        """Every operational drive has delivered all its TPDOs of the current cycle
        (each drive's sample is closed when its last TPDO arrives)."""
        return not any(d.pending and d.nmt == NmtState.OPERATIONAL and d.layout.per_cycle
                       and not d.lost for d in self.drives.values())

    def counter(self, node: int) -> int | None:
        """The unwrapped cycle counter of ``node``'s last sample (None: not reported)."""
        d = self.drives.get(node)
        return None if d is None else d.counter_last

    def operational(self) -> bool:
        return any(d.nmt == NmtState.OPERATIONAL for d in self.drives.values())

    def ready(self) -> bool:
        """The free run may go: some drive is operational and, when the drives' own
        counters close the cycles (``drive_clock``), none waits for its discovery (so
        that its first sample already counts on the drive's clock)."""
        return self.operational() and not (self.drive_clock and any(
            d.awaiting and not d.lost for d in self.drives.values()))

    def discovered(self, node: int) -> None:
        """The service read ``node``'s layout (or gave up trying)."""
        d = self.drives.get(node)
        if d is not None:
            d.awaiting = False

    def time(self, index: int | None = None) -> float:
        """Drive time of SYNC ``index`` (default: the last one) [s]."""
        return (self.sync_index if index is None else index) * self.cycle

    # --------------------------------------------------------------- seam
    def notify(self, can_id: int, data: bytes, t: float) -> list[Output]:
        """Feed one received frame at time ``t`` [s]; return what it means."""
        kind, node = classify(can_id)
        if kind == "heartbeat":
            return self._on_heartbeat(node, data, t)
        if kind.startswith("tpdo"):
            d = self._drive(node)
            if can_id not in d.layout.pdos:     # e.g. a commissioning's handshake TPDO
                self.unmapped_tpdos += 1
                return []
            try:
                values = d.layout.decode(can_id, data)
            except ConfigError:
                self.bad_frames += 1
                return []
            if self._counted(d) and can_id in d.cycle_cobs:
                # a frame of the next cycle: this one's report (TPDO4) was lost, and
                # what came of it cannot be told from the next one's: no sample
                self.incomplete_cycles += 1
                d.cycle_cobs, d.cycle = set(), {}
            d.cycle.update(values)
            d.cycle_cobs.add(can_id)
            out: list[Output] = []
            if d.nmt != NmtState.OPERATIONAL:   # a PDO proves the node is operational
                out.extend(self._nmt_change(d, NmtState.OPERATIONAL, t))
            if self._counted(d):
                # the drive's cycle counter closes its cycle: the frames since the last
                # one are this cycle's (one sender's frames stay in order), whatever the
                # SYNC timing; complete or no sample
                if CYCLE_COUNTER in values:
                    if d.layout.per_cycle <= d.cycle_cobs:
                        out.extend(self._close(d))
                    else:
                        self.incomplete_cycles += 1
                        self._cycle_of(d, d.cycle)          # the counter moves on
                        d.cycle_cobs, d.cycle = set(), {}
                    d.pending = False
            elif d.layout.per_cycle and d.layout.per_cycle <= d.cycle_cobs:
                out.extend(self._close(d))              # the cycle's TPDOs are all in
                d.pending = False
            return out
        if kind == "emcy":
            return self._on_emcy(node, data, t)
        if kind in ("sync", "nmt", "sdo_tx", "sdo_rx", "rpdo"):
            return []
        self.unknown_frames += 1
        return []

    def on_sync(self, index: int) -> list[Output]:
        """The master is about to send SYNC number ``index`` (1, 2, ...).

        The cycle of SYNC ``index - 1`` is closed: a drive whose TPDOs of it came only in
        part yields its sample now. The TPDOs sent after SYNC ``k`` carry the values at
        the end of the cycle that SYNC ran: drive time ``k * cycle``.
        """
        out: list[Output] = []
        for d in self.drives.values():
            if d.cycle_cobs and not self._counted(d):
                # some TPDOs of the last cycle never came: no sample
                self.incomplete_cycles += 1
                d.cycle_cobs = set()
                d.cycle = {}
            d.pending = d.nmt == NmtState.OPERATIONAL
        self.sync_index = index
        return out

    def check(self, t: float) -> list[Output]:
        """Heartbeat consumer check at time ``t`` [s]."""
        out: list[Output] = []
        hb = self.heartbeat
        before = {n: (hb._nodes[n].last, hb._nodes[n].period) for n in hb.alive}
        for node in hb.check(t):
            d = self.drives.get(node)
            if d is None:
                continue
            last, period = before[node]
            d.lost = True
            d.start_sent = False
            d.cycle_cobs = set()
            d.pending = False
            out.append(Liveliness(d.name, node, False))
            out.append(DriveEvent(d.name, "heartbeat_lost", t,
                                  f"no heartbeat for {hb.factor:g} periods of {period:g} s",
                                  {"node": node, "last_heartbeat": last, "period_s": period,
                                   "timeout_s": hb.factor * period}))
            out.extend(self._state(d, t))
        return out

    def set_active_set(self, node: int, set_id: int, crc: int, t: float,
                       verified: bool | None = None) -> list[Output]:
        """The active parameter set id and CRC read back by SDO; ``verified`` as the
        service knows it (see :class:`~protocol.schemas.DriveState`)."""
        d = self._drive(node)
        d.set_id, d.set_crc = int(set_id), int(crc) & 0xFFFFFFFF
        d.set_verified = verified
        return self._state(d, t)

    def state(self, node: int) -> DriveState:
        """The current state record of ``node`` (time: drive time of its last sample,
        else of the last SYNC)."""
        d = self._drive(node)
        cia = state402_name(state402(d.statusword)) \
            if d.statusword is not None and not d.lost else UNKNOWN
        t = d.counter_last * self.cycle if d.counter_last is not None else self.time()
        return DriveState(drive=d.name, nmt=UNKNOWN if d.lost else nmt_name(d.nmt),
                          cia402=cia, mode=d.mode, active_set_id=d.set_id,
                          active_set_crc=None if d.set_crc is None else crc_text(d.set_crc),
                          time=t, set_verified=d.set_verified)

    # ------------------------------------------------------------ internals
    def _counted(self, d: _Drive) -> bool:
        """The drive reports its cycle counter in a synchronous TPDO, and it is used."""
        return self.drive_clock and d.layout.counter_cob is not None

    def _cycle_of(self, d: _Drive, v: Mapping[tuple[int, int], int | float]
                  ) -> tuple[int, str]:
        """(cycle, time base) of a complete sample."""
        if self.drive_clock and CYCLE_COUNTER in v:
            raw = int(v[CYCLE_COUNTER]) & 0xFFFFFFFF
            last = d.counter_last
            if last is None:
                c = raw
            else:                    # unwrap: the counter only moves forward by < 2**31
                c = last + ((raw - last) & 0xFFFFFFFF)
                if (raw - last) & 0xFFFFFFFF >= 1 << 31:
                    c = raw          # it went back: a reset (a boot-up not seen)
            d.counter_last = c
            return c, "drive"
        return self.sync_index, "sync"

    def _close(self, d: _Drive) -> list[Output]:
        out: list[Output] = []
        v = d.cycle
        cycle, base = self._cycle_of(d, v)
        t = cycle * self.cycle
        sw = int(v.get(STATUSWORD, d.statusword if d.statusword is not None else 0))
        fe = v.get(FOLLOWING_ERROR_32, v.get(FOLLOWING_ERROR_16, math.nan))
        torque = next((float(v[k]) for k in TORQUE_OBJECTS if k in v), math.nan)
        self.samples += 1
        out.append(DriveSample(d.name, d.node, Sample(
            time=t, position=float(v.get(POSITION, math.nan)),
            following_error=float(fe), torque=torque, statusword=sw, cycle=cycle,
            boot=d.boot, time_base=base)))
        prev_sw = d.statusword
        d.statusword = sw
        if MODE_DISPLAY in v:
            d.mode = int(v[MODE_DISPLAY])
        if prev_sw is not None and state402(prev_sw) is not State402.FAULT \
                and state402(sw) is State402.FAULT:
            out.append(DriveEvent(d.name, "fault", t, "drive entered FAULT",
                                  {"statusword": sw}))
        out.extend(self._state(d, t))
        d.cycle_cobs = set()
        d.cycle = {}
        return out

    def _state(self, d: _Drive, t: float) -> list[Output]:
        s = self.state(d.node)
        last = d.last_state
        if last is not None and (last.nmt, last.cia402, last.mode, last.active_set_id,
                                 last.active_set_crc, last.set_verified) == (
                s.nmt, s.cia402, s.mode, s.active_set_id, s.active_set_crc,
                s.set_verified):
            return []
        d.last_state = s
        return [s]

    def _on_heartbeat(self, node: int, data: bytes, t: float) -> list[Output]:
        if len(data) < 1:
            self.bad_frames += 1
            return []
        st = data[0] & 0x7F
        bootup = st == NmtState.INITIALISING
        d = self._drive(node)
        out: list[Output] = []
        if self.heartbeat.seen(node, t, bootup):
            d.awaiting = True
            out.append(Liveliness(d.name, node, True))
            if not bootup:
                out.append(DriveEvent(d.name, "heartbeat_back", t,
                                      "heartbeat back" if d.lost else "heartbeat seen",
                                      {"node": node, "nmt": nmt_name(st),
                                       "after_loss": d.lost}))
            d.lost = False
        if bootup:
            d.start_sent = False
            d.statusword = None
            d.cycle_cobs = set()
            d.cycle = {}
            d.pending = False
            d.boot += 1                  # a new run: its cycle counter starts again
            d.awaiting = True
            d.counter_last = None
            d.set_id = d.set_crc = d.set_verified = None   # unknown until read again
            out.append(DriveEvent(d.name, "bootup", t, "boot-up", {"node": node}))
            # after boot-up the node is pre-operational (CiA 301)
            out.extend(self._nmt_change(d, NmtState.PRE_OPERATIONAL, t, event=False))
        elif st != d.nmt:
            out.extend(self._nmt_change(d, st, t))
        if self.start_nodes and d.nmt == NmtState.PRE_OPERATIONAL and not d.start_sent:
            d.start_sent = True
            out.append(StartNode(node))
            # the master commands OPERATIONAL (CiA 301 NMT master); the next heartbeat
            # confirms or corrects it
            out.extend(self._nmt_change(d, NmtState.OPERATIONAL, t))
        return out

    def _nmt_change(self, d: _Drive, st: int, t: float, event: bool = True) -> list[Output]:
        old = d.nmt
        d.nmt = st
        out: list[Output] = []
        if event and old != st:
            out.append(DriveEvent(d.name, "nmt", t, f"{nmt_name(old)} -> {nmt_name(st)}",
                                  {"from": nmt_name(old), "to": nmt_name(st)}))
        out.extend(self._state(d, t))
        return out

    def _on_emcy(self, node: int, data: bytes, t: float) -> list[Output]:
        try:
            e = decode_emcy(data)
        except ConfigError:
            self.bad_frames += 1
            return []
        d = self._drive(node)
        msg = "error reset" if e.code == EmcyCode.ERROR_RESET else f"EMCY {e.name}"
        return [DriveEvent(d.name, "emcy", t, msg, e.to_dict())]


def outputs_of(kind: type, outputs: Iterable[Output]) -> list:
    """The outputs of one type (tests, logging)."""
    return [o for o in outputs if isinstance(o, kind)]
