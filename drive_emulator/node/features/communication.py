"""CiA 301 communication objects: NMT slave and heartbeat, SYNC consumer, EMCY producer.

* :class:`Nmt` -- the NMT state machine (boot-up, PRE-OPERATIONAL, OPERATIONAL, STOPPED,
  reset node, reset communication) and the heartbeat producer (0x1017).
* :class:`Sync` -- the SYNC consumer (0x1005, counter 0x1019): each SYNC applies the
  synchronous RPDOs, runs one cycle in lockstep mode, then sends the synchronous TPDOs.
* :class:`Emergency` -- EMCY frames, the error register 0x1001 and the history 0x1003.
* :class:`HeartbeatConsumer` -- the nodes this drive monitors (0x1016): a missing
  heartbeat sends EMCY 0x8130 and applies the abort connection option code 0x6007.
"""
from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any, Sequence

from drive_emulator.node.features.base import Feature, Stored, abort
from drive_emulator.node.frame import Frame
from protocol.od import (
    CAN_ID_MASK, ERROR_HISTORY, HEARTBEAT_CONSUMERS, EmcyCode, Entry, ErrorRegister,
    FunctionCode, Index, NmtCommand, NmtState, SdoAbort, Statistic, is_restricted_can_id,
)

#: An NMT command frame: command specifier and node id (CiA 301), exactly two bytes.
NMT_LENGTH = 2
#: 0x1019 value 1 is reserved (the counter overflow values are 0 and 2-240).
_RESERVED_OVERFLOW = 1

if TYPE_CHECKING:
    from drive_emulator.node.device import DriveNode


class Nmt(Feature):
    """NMT slave and heartbeat producer."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        self.state = NmtState.INITIALISING
        self._hb_next = 0.0

    def reset_communication(self, stored: Stored) -> None:
        self._hb_next = 0.0

    def boot(self, now: float) -> list[Frame]:
        """Boot-up frame; the automatic transition to PRE-OPERATIONAL."""
        self.state = NmtState.PRE_OPERATIONAL
        self._hb_next = now + self.node.values[(Index.HEARTBEAT_TIME, 0)] / 1000.0
        return [Frame(FunctionCode.HEARTBEAT + self.node.node_id, b"\x00")]

    def on_command(self, data: bytes, now: float) -> list[Frame]:
        """An NMT command frame (CAN id 0)."""
        if len(data) != NMT_LENGTH or data[1] not in (0, self.node.node_id):
            return []
        try:
            cs = NmtCommand(data[0])
        except ValueError:
            return []
        if cs is NmtCommand.RESET_NODE:
            return self.node.reset_node(now)
        if cs is NmtCommand.RESET_COMMUNICATION:
            return self.node.reset_communication(now)
        new = {NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
               NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL}[cs]
        old, self.state = self.state, new
        out: list[Frame] = []
        for f in self.node.features:
            out.extend(f.nmt_changed(old, new))
        return out

    def tick(self, now: float) -> list[Frame]:
        hb = self.node.values[(Index.HEARTBEAT_TIME, 0)]
        if not hb or now < self._hb_next:
            return []
        period = hb / 1000.0
        self._hb_next += period
        if self._hb_next <= now:
            self._hb_next = now + period
        return [Frame(FunctionCode.HEARTBEAT + self.node.node_id, bytes([int(self.state)]))]

    def next_deadline(self, now: float) -> float | None:
        return self._hb_next if self.node.values[(Index.HEARTBEAT_TIME, 0)] else None


class Sync(Feature):
    """SYNC consumer (0x1005; 0x1019 counter)."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        self._length_error = False
        node.add_write_callback(Index.SYNC_COB_ID, self._write_cob_id)
        node.add_write_callback(Index.SYNC_OVERFLOW, self._write_overflow)

    @property
    def can_id(self) -> int:
        return self.node.values[(Index.SYNC_COB_ID, 0)] & CAN_ID_MASK

    def reset_communication(self, stored: Stored) -> None:
        self._length_error = False

    def _write_cob_id(self, e: Entry, value: int) -> Sequence[Frame]:
        if value & ~CAN_ID_MASK:
            raise abort(SdoAbort.INVALID_VALUE, "this node consumes SYNC only (bit 30 "
                                                "generate, 29-bit ids not supported)")
        if is_restricted_can_id(value & CAN_ID_MASK):
            raise abort(SdoAbort.INVALID_VALUE, f"CAN id 0x{value & CAN_ID_MASK:03X} is "
                                                "restricted (CiA 301)")
        self.node.values[(e.index, e.subindex)] = value
        return []

    def _write_overflow(self, e: Entry, value: int) -> Sequence[Frame]:
        if self.node.values[(Index.COMMUNICATION_CYCLE, 0)]:
            raise abort(SdoAbort.DEVICE_STATE, "0x1019 is written only while the "
                                               "communication cycle period 0x1006 is 0")
        if value == _RESERVED_OVERFLOW:
            raise abort(SdoAbort.INVALID_VALUE, "0x1019 = 1 is reserved (0, 2-240)")
        self.node.values[(e.index, e.subindex)] = value
        return []

    def on_sync(self, data: bytes, now: float) -> list[Frame]:
        node = self.node
        out: list[Frame] = []
        node.statistics.count(Statistic.SYNC)
        expected = 1 if node.values[(Index.SYNC_OVERFLOW, 0)] else 0
        if len(data) != expected:        # not processed; reported once per episode
            if self._length_error:
                return []
            self._length_error = True
            return [node.emcy(EmcyCode.SYNC_LENGTH, ErrorRegister.COMMUNICATION,
                              bytes([len(data)]))]
        self._length_error = False
        counter = data[0] if data else None
        operational = node.nmt.state is NmtState.OPERATIONAL
        node.pdo.sync_rpdos(operational)       # received since the last SYNC: now
        if not node.config.realtime:
            out.extend(node.run_cycle(now))
        if operational:
            out.extend(node.pdo.sync_tpdos(counter, now))
        return out


class Emergency(Feature):
    """EMCY producer, error register 0x1001, pre-defined error field 0x1003."""

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        node.add_write_callback(Index.ERROR_FIELD, self._write_history, subindex=0)
        node.add_read_callback(Index.ERROR_FIELD, self._read_history)

    @property
    def can_id(self) -> int:
        """The CAN id of this node's EMCY frames."""
        return self.node.values[(Index.EMCY_COB_ID, 0)] & CAN_ID_MASK

    def _read_history(self, e: Entry) -> Any:
        v = self.node.values
        if e.subindex > v[(Index.ERROR_FIELD, 0)]:
            raise abort(SdoAbort.NO_DATA, f"the history holds {v[(Index.ERROR_FIELD, 0)]} "
                                          f"errors, not {e.subindex}")
        return v[(e.index, e.subindex)]

    def emcy(self, code: EmcyCode | int, register: ErrorRegister | int = 0,
             info: bytes = b"") -> Frame:
        """An EMCY frame; 0x1001 and the 0x1003 history updated (code 0: error reset)."""
        v = self.node.values
        code = int(code)
        reg: int
        if code != 0:
            reg = int(v[(Index.ERROR_REGISTER, 0)]) | int(register) | ErrorRegister.GENERIC
            n = int(v[(Index.ERROR_FIELD, 0)])
            for i in range(min(n, ERROR_HISTORY - 1), 0, -1):
                v[(Index.ERROR_FIELD, i + 1)] = v[(Index.ERROR_FIELD, i)]
            v[(Index.ERROR_FIELD, 1)] = code
            v[(Index.ERROR_FIELD, 0)] = min(n + 1, ERROR_HISTORY)
        else:
            reg = int(register)
        v[(Index.ERROR_REGISTER, 0)] = reg
        data = struct.pack("<HB", code, reg) + info[:5].ljust(5, b"\0")
        return Frame(self.can_id, data)

    def _write_history(self, e: Entry, value: Any) -> Sequence[Frame]:
        if value != 0:
            raise abort(SdoAbort.INVALID_VALUE, "only 0 clears the error history")
        for i in range(0, ERROR_HISTORY + 1):
            self.node.values[(Index.ERROR_FIELD, i)] = 0
        return []


def _consumer_entry(value: int) -> tuple[int, int]:
    """(node id, time [ms]) of a 0x1016 entry."""
    return (value >> 16) & 0xFF, value & 0xFFFF


class HeartbeatConsumer(Feature):
    """0x1016: heartbeat consumer entries (node id << 16 | time [ms]).

    Monitoring of an entry starts at the first heartbeat (or boot-up) of its node; when
    the next one is later than the entry's time, the drive sends EMCY 0x8130 once and
    applies the abort connection option code 0x6007 (CiA 402); the entry waits for that
    node's next heartbeat to monitor again.
    """

    def __init__(self, node: "DriveNode") -> None:
        super().__init__(node)
        self._deadline: dict[int, float] = {}        # node id -> latest next heartbeat
        self._periods: dict[int, float] = {}         # CAN id -> heartbeat time [s]
        node.add_write_callback(Index.HEARTBEAT_CONSUMER, self._write)

    def _refresh(self) -> None:
        """The monitored heartbeat CAN ids and their times, from the entries."""
        v = self.node.values
        self._periods = {}
        for i in range(1, HEARTBEAT_CONSUMERS + 1):
            nid, ms = _consumer_entry(int(v[(Index.HEARTBEAT_CONSUMER, i)]))
            if nid and ms:
                self._periods[FunctionCode.HEARTBEAT + nid] = ms / 1000.0

    def reset_communication(self, stored: Stored) -> None:
        self._deadline = {}
        self._refresh()

    def _write(self, e: Entry, value: int) -> Sequence[Frame]:
        value = int(value)
        if value >> 24:
            raise abort(SdoAbort.INVALID_VALUE, "0x1016 entry: bits 24-31 are reserved (0)")
        nid, ms = _consumer_entry(value)
        if nid > 127:
            raise abort(SdoAbort.INVALID_VALUE, f"0x1016 entry: node id {nid} > 127")
        if nid and ms:
            for i in range(1, HEARTBEAT_CONSUMERS + 1):
                other = _consumer_entry(int(self.node.values[(e.index, i)]))
                if i != e.subindex and other[0] == nid and other[1]:
                    raise abort(SdoAbort.INCOMPATIBLE, f"node {nid} is monitored by "
                                                       f"0x1016:{i} already")
        old = _consumer_entry(int(self.node.values[(e.index, e.subindex)]))[0]
        self.node.values[(e.index, e.subindex)] = value
        for n in (old, nid):
            self._deadline.pop(FunctionCode.HEARTBEAT + n, None)
        self._refresh()
        return []

    def monitors(self, can_id: int) -> bool:
        """A heartbeat frame of a node an entry monitors."""
        return can_id in self._periods

    def on_heartbeat(self, can_id: int, data: bytes, now: float) -> list[Frame]:
        if len(data) == 1:
            self._deadline[can_id] = now + self._periods[can_id]
        return []

    def tick(self, now: float) -> list[Frame]:
        out: list[Frame] = []
        if not self._deadline:
            return out
        for cid, deadline in sorted(self._deadline.items()):
            if now > deadline:
                del self._deadline[cid]
                out.extend(self.node.control.connection_lost(EmcyCode.HEARTBEAT,
                                                             always_report=True))
        return out

    def next_deadline(self, now: float) -> float | None:
        return min(self._deadline.values()) if self._deadline else None
