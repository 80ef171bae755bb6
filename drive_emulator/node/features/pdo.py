"""Process data objects: 4 RPDOs and 4 TPDOs (0x1400-0x1BFF), CiA 301.

Transmission types 0-240 (synchronous: RPDOs apply at the next SYNC, TPDOs go out at
every n-th SYNC, 0 on change) and 254/255 (event driven: RPDOs apply on reception, TPDOs
on change with the inhibit time 0x18xx:3 and the event timer 0x18xx:5); TPDOs also 252
(sampled at SYNC, sent on a remote request) and 253 (sent on a remote request). A TPDO
whose COB-ID has bit 30 = 0 answers a remote request (RTR frame) on its CAN id with its
current data. Re-mapping per the CiA 301 procedure (invalidate, sub-index 0 = 0, entries,
sub-index 0 = n, validate) takes effect live.

The CiA 301 rules of the parameters: a COB-ID uses an 11-bit CAN id outside the
restricted set (0x06090030 otherwise, also for the 29-bit frame bit: extended frames
are not supported) and changes its id only while the PDO is not valid; the mapping
(sub-index 0 included) changes only while the PDO is not valid (0x08000022); the inhibit
time and the SYNC start value likewise (0x06010000).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

from drive_emulator.node.features.base import Feature, Stored, abort
from drive_emulator.node.frame import Frame
from protocol.errors import ConfigError, SdoAbortError
from protocol.od import (
    CAN_ID_MASK, PDO_COUNT, CobId, EmcyCode, Entry, ErrorRegister, Index, NmtState,
    PdoComm, SdoAbort, Statistic, decode_value, encode_value, is_restricted_can_id,
)

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode
    from drive_emulator.sim.drive import CycleResult

#: Highest transmission type of the synchronous range (1..240 = every n-th SYNC).
SYNC_MAX = 240
#: Event-driven transmission types (manufacturer specific, device profile specific).
EVENT_TYPES = (254, 255)
#: TPDO transmission types sent on a remote request only: sampled at SYNC / on event.
RTR_SYNC, RTR_EVENT = 252, 253
_PDO_BITS = 64
#: CAN-id bits 11-28 of a COB-ID (a 29-bit identifier)
_EXTENDED_ID_BITS = (CobId.EXTENDED - 1) & ~CAN_ID_MASK
#: communication parameters written only while the PDO is not valid
_FIXED_WHILE_VALID = (PdoComm.INHIBIT_TIME, PdoComm.SYNC_START)
# plain ints for the frame path
_TPDO_COM, _TPDO_MAP = int(Index.TPDO_COMMUNICATION), int(Index.TPDO_MAPPING)
_COB_ID, _TT = int(PdoComm.COB_ID), int(PdoComm.TRANSMISSION_TYPE)
_INVALID = int(CobId.INVALID)


@dataclass
class _TpdoState:
    last: bytes | None = None
    t_last: float = -math.inf
    syncs: int = 0
    armed: bool = False
    dirty: bool = True
    sampled: bytes | None = None      # type 252: the data of the last SYNC


def _pdos(base: Index) -> range:
    return range(base, base + PDO_COUNT)


class Pdo(Feature):
    """RPDO reception and TPDO transmission, the PDO parameter objects."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        for base in (Index.RPDO_COMMUNICATION, Index.RPDO_MAPPING,
                     Index.TPDO_COMMUNICATION, Index.TPDO_MAPPING):
            for index in _pdos(base):
                node.add_write_callback(index, self._write)
        self._map_cache: dict[int, list[Entry]] = {}
        self._rpdo_pending: dict[int, bytes] = {}
        self._tpdo = {n: _TpdoState() for n in range(1, PDO_COUNT + 1)}

    # ------------------------------------------------------------ life cycle
    def reset_communication(self, stored: Stored) -> None:
        self._map_cache = {}
        self._rpdo_pending = {}
        self._tpdo = {n: _TpdoState() for n in range(1, PDO_COUNT + 1)}

    def nmt_changed(self, old: NmtState, new: NmtState) -> list[Frame]:
        if new is NmtState.OPERATIONAL:
            self.touch()
        return []

    def touch(self) -> None:
        """Mapped data may have changed: event-driven TPDOs compare at the next tick."""
        for st in self._tpdo.values():
            st.dirty = True

    # --------------------------------------------------------------- access
    def _com(self, base: Index, n: int, sub: PdoComm) -> Any:
        return self.node.values[(base + n - 1, sub)]

    def mapping(self, map_index: int) -> list[Entry]:
        """The entries a PDO maps (cached until a PDO parameter is written)."""
        cached = self._map_cache.get(map_index)
        if cached is not None:
            return cached
        v = self.node.values
        out = []
        for i in range(1, int(v[(map_index, 0)]) + 1):
            m = v[(map_index, i)]
            e = self.node.od.entry(m >> 16, (m >> 8) & 0xFF)
            if e is not None:
                out.append(e)
        self._map_cache[map_index] = out
        return out

    def rpdo_for(self, can_id: int) -> int | None:
        """The number of the valid RPDO received on ``can_id``, else None."""
        for n in range(1, PDO_COUNT + 1):
            cob = self._com(Index.RPDO_COMMUNICATION, n, PdoComm.COB_ID)
            if not cob & CobId.INVALID and cob & CAN_ID_MASK == can_id:
                return n
        return None

    # ---------------------------------------------------------------- RPDOs
    def on_rpdo(self, n: int, data: bytes, now: float) -> list[Frame]:
        node = self.node
        node.statistics.count(Statistic.RPDO)
        entries = self.mapping(Index.RPDO_MAPPING + n - 1)
        need = sum(e.size or 0 for e in entries)
        if len(data) < need:
            return [node.emcy(EmcyCode.PDO_LENGTH, ErrorRegister.COMMUNICATION)]
        out: list[Frame] = []
        if len(data) > need:
            out.append(node.emcy(EmcyCode.PDO_LENGTH_EXCEEDED, ErrorRegister.COMMUNICATION))
        if self._com(Index.RPDO_COMMUNICATION, n, PdoComm.TRANSMISSION_TYPE) <= SYNC_MAX:
            self._rpdo_pending[n] = bytes(data)
            return out
        out.extend(self._apply_rpdo(n, data))
        return out

    def sync_rpdos(self, operational: bool) -> list[Frame]:
        """At SYNC: the synchronous RPDOs received since the last one take effect."""
        out: list[Frame] = []
        if operational:
            for n, payload in sorted(self._rpdo_pending.items()):
                out.extend(self._apply_rpdo(n, payload))
        self._rpdo_pending.clear()
        return out

    def _apply_rpdo(self, n: int, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        off = 0
        writes = []
        for e in self.mapping(Index.RPDO_MAPPING + n - 1):
            size = e.size or 0
            writes.append((e, data[off:off + size]))
            off += size
        # the whole PDO is one set-point: data first, the controlword (which may latch a
        # new set-point or change state) last
        writes.sort(key=lambda w: w[0].index == Index.CONTROLWORD)
        for e, chunk in writes:
            try:
                out.extend(self.node.write_entry(e, decode_value(e.data_type, chunk)))
            except (SdoAbortError, ConfigError):
                pass    # an RPDO value out of range is dropped, the others still apply
        self.touch()
        return out

    # ---------------------------------------------------------------- TPDOs
    def _pack(self, n: int) -> bytes:
        return b"".join(encode_value(e.data_type, self.node.read_entry(e))
                        for e in self.mapping(Index.TPDO_MAPPING + n - 1))

    def _tpdo_can_id(self, n: int) -> int | None:
        v = self.node.values
        cob = v[(_TPDO_COM + n - 1, _COB_ID)]
        if cob & _INVALID or not v[(_TPDO_MAP + n - 1, 0)]:
            return None
        return cob & CAN_ID_MASK

    def _sent(self, st: _TpdoState, data: bytes, now: float) -> None:
        st.last = data
        st.t_last = now
        self.node.statistics.count(Statistic.TPDO)

    def sync_tpdos(self, counter: int | None, now: float) -> list[Frame]:
        """At SYNC: the synchronous TPDOs that are due."""
        out: list[Frame] = []
        for n in range(1, PDO_COUNT + 1):
            cob = self._tpdo_can_id(n)
            if cob is None:
                continue
            tt = self.node.values[(_TPDO_COM + n - 1, _TT)]
            st = self._tpdo[n]
            if tt == RTR_SYNC:
                st.sampled = self._pack(n)
                continue
            if tt > SYNC_MAX:
                continue
            start = self._com(Index.TPDO_COMMUNICATION, n, PdoComm.SYNC_START)
            if start and self.node.values[(Index.SYNC_OVERFLOW, 0)] and not st.armed:
                if counter != start:
                    continue
                st.armed = True
                st.syncs = 0
            data = self._pack(n)
            if tt == 0:                     # acyclic synchronous: on change, at SYNC
                if data == st.last:
                    continue
            else:
                st.syncs += 1
                if (st.syncs - 1) % tt:
                    continue
            self._sent(st, data, now)
            out.append(Frame(cob, data))
        return out

    def on_remote_request(self, can_id: int, now: float) -> list[Frame]:
        """An RTR frame: the TPDO on ``can_id`` that allows remote requests answers."""
        for n in range(1, PDO_COUNT + 1):
            cob = self._com(Index.TPDO_COMMUNICATION, n, PdoComm.COB_ID)
            if self._tpdo_can_id(n) != can_id or cob & CobId.NO_RTR:
                continue
            st = self._tpdo[n]
            tt = self._com(Index.TPDO_COMMUNICATION, n, PdoComm.TRANSMISSION_TYPE)
            data = st.sampled if tt == RTR_SYNC and st.sampled is not None \
                else self._pack(n)
            self._sent(st, data, now)
            return [Frame(can_id, data)]
        return []

    def tick(self, now: float) -> list[Frame]:
        """The event-driven TPDOs (OPERATIONAL only)."""
        if self.node.nmt.state is not NmtState.OPERATIONAL:
            return []
        out: list[Frame] = []
        for n in range(1, PDO_COUNT + 1):
            cob = self._tpdo_can_id(n)
            if cob is None:
                continue
            if self.node.values[(_TPDO_COM + n - 1, _TT)] < EVENT_TYPES[0]:
                continue
            st = self._tpdo[n]
            inhibit = self._com(Index.TPDO_COMMUNICATION, n, PdoComm.INHIBIT_TIME) * 1e-4
            timer = self._com(Index.TPDO_COMMUNICATION, n, PdoComm.EVENT_TIMER) / 1000.0
            if now - st.t_last < inhibit:
                continue
            data = self._pack(n) if st.dirty or timer else None
            changed = data is not None and data != st.last
            due = timer > 0 and now - st.t_last >= timer
            st.dirty = False
            if (changed or due) and data is not None:
                self._sent(st, data, now)
                out.append(Frame(cob, data))
        return out

    # ------------------------------------------------------------ parameters
    def _check_map_entry(self, value: int, rpdo: bool) -> None:
        if value == 0:
            return
        idx, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        e = self.node.od.entry(idx, sub)
        if e is None:
            raise abort(SdoAbort.NO_OBJECT if idx not in self.node.od else SdoAbort.NO_SUBINDEX)
        if not e.pdo:
            raise abort(SdoAbort.NOT_MAPPABLE, f"0x{idx:04X}:{sub} is not PDO mappable")
        if bits != e.bits:
            raise abort(SdoAbort.INCOMPATIBLE, f"0x{idx:04X}:{sub} has {e.bits} bits")
        if rpdo and not e.access.writable:
            raise abort(SdoAbort.NOT_MAPPABLE, f"0x{idx:04X}:{sub} is read-only (RPDO)")

    def _write(self, e: Entry, value: int) -> Sequence[Frame]:
        idx, sub = e.index, e.subindex
        value = int(value)
        v = self.node.values
        rpdo = idx < Index.TPDO_COMMUNICATION
        is_map = idx in _pdos(Index.RPDO_MAPPING) or idx in _pdos(Index.TPDO_MAPPING)
        if is_map:
            com = idx - (Index.RPDO_MAPPING - Index.RPDO_COMMUNICATION)
            valid = not v[(com, PdoComm.COB_ID)] & CobId.INVALID
            if sub == 0:
                if valid:
                    raise abort(SdoAbort.DEVICE_STATE, "invalidate the PDO first")
                bits = 0
                for i in range(1, value + 1):
                    m = v[(idx, i)]
                    if m == 0:
                        raise abort(SdoAbort.INCOMPATIBLE, f"mapping entry {i} is empty")
                    self._check_map_entry(m, rpdo)
                    bits += m & 0xFF
                if bits > _PDO_BITS:
                    raise abort(SdoAbort.PDO_LENGTH, f"{bits} bits > {_PDO_BITS}")
            else:
                if v[(idx, 0)] != 0 or valid:
                    raise abort(SdoAbort.DEVICE_STATE,
                                "set sub-index 0 to 0 and invalidate the PDO first")
                self._check_map_entry(value, rpdo)
        elif sub == PdoComm.COB_ID:
            old = v[(idx, sub)]
            if value & (CobId.EXTENDED | _EXTENDED_ID_BITS):
                raise abort(SdoAbort.INVALID_VALUE, "29-bit CAN ids (bit 29) are not "
                                                    "supported: an 11-bit id only")
            if not value & CobId.INVALID and is_restricted_can_id(value & CAN_ID_MASK):
                raise abort(SdoAbort.INVALID_VALUE, f"CAN id 0x{value & CAN_ID_MASK:03X} is "
                                                    "restricted (CiA 301)")
            if not old & CobId.INVALID and not value & CobId.INVALID and \
                    (old & CAN_ID_MASK) != (value & CAN_ID_MASK):
                raise abort(SdoAbort.INVALID_VALUE, "invalidate the PDO to change its id")
        elif sub == PdoComm.TRANSMISSION_TYPE:
            allowed = (RTR_SYNC, RTR_EVENT) if not rpdo else ()
            if SYNC_MAX < value < EVENT_TYPES[0] and value not in allowed:
                kinds = "0-240, 254, 255" if rpdo else "0-240, 252-255"
                raise abort(SdoAbort.INVALID_VALUE,
                            f"transmission type {value} not supported ({kinds})")
        elif sub in _FIXED_WHILE_VALID and not v[(idx, PdoComm.COB_ID)] & CobId.INVALID:
            raise abort(SdoAbort.UNSUPPORTED_ACCESS, f"sub-index {sub} is written only while "
                                                     "the PDO is not valid")
        v[(idx, sub)] = value
        self._map_cache.clear()
        if idx in _pdos(Index.TPDO_COMMUNICATION) or idx in _pdos(Index.TPDO_MAPPING):
            n = (idx - Index.TPDO_COMMUNICATION) % (Index.TPDO_MAPPING
                                                    - Index.TPDO_COMMUNICATION) + 1
            st = self._tpdo[n]          # the timers keep running (t_last stays)
            st.last, st.armed, st.syncs, st.dirty, st.sampled = None, False, 0, True, None
        return []

    def after_cycle(self, result: "CycleResult", now: float) -> list[Frame]:
        self.touch()
        return []
