"""CiA 301 communication objects: NMT slave and heartbeat, SYNC consumer, EMCY producer.

* :class:`Nmt` -- the NMT state machine (boot-up, PRE-OPERATIONAL, OPERATIONAL, STOPPED,
  reset node, reset communication) and the heartbeat producer (0x1017).
* :class:`Sync` -- the SYNC consumer (0x1005, counter 0x1019): each SYNC applies the
  synchronous RPDOs, runs one cycle in lockstep mode, then sends the synchronous TPDOs.
* :class:`Emergency` -- EMCY frames, the error register 0x1001 and the history 0x1003.
"""
from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any, Sequence

from drive_emulator.node.features.base import Feature, Stored, abort
from drive_emulator.node.frame import Frame
from protocol.od import (
    CAN_ID_MASK, ERROR_HISTORY, EmcyCode, Entry, ErrorRegister, FunctionCode, Index,
    NmtCommand, NmtState, SdoAbort, Statistic,
)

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
        if len(data) < 2 or data[1] not in (0, self.node.node_id):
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
        node.add_write_callback(Index.SYNC_COB_ID, self._write_cob_id)

    @property
    def can_id(self) -> int:
        return self.node.values[(Index.SYNC_COB_ID, 0)] & CAN_ID_MASK

    def _write_cob_id(self, e: Entry, value: int) -> Sequence[Frame]:
        if value & ~CAN_ID_MASK:
            raise abort(SdoAbort.INVALID_VALUE, "this node consumes SYNC only (bit 30 "
                                                "generate, 29-bit ids not supported)")
        self.node.values[(e.index, e.subindex)] = value
        return []

    def on_sync(self, data: bytes, now: float) -> list[Frame]:
        node = self.node
        out: list[Frame] = []
        node.statistics.count(Statistic.SYNC)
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
        return Frame(v[(Index.EMCY_COB_ID, 0)] & CAN_ID_MASK, data)

    def _write_history(self, e: Entry, value: Any) -> Sequence[Frame]:
        if value != 0:
            raise abort(SdoAbort.INVALID_VALUE, "only 0 clears the error history")
        for i in range(0, ERROR_HISTORY + 1):
            self.node.values[(Index.ERROR_FIELD, i)] = 0
        return []
