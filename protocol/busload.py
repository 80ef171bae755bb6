"""CAN bus load arithmetic (pure): the bit length of a frame and the load a drive's
configuration puts on a bus.

Frame length, classical CAN (ISO 11898-1), in bits on the wire:

* the stuffed part -- SOF, arbitration field, control field, data, CRC sequence:
  ``g + 8 s`` bits for ``s`` data bytes, ``g = 34`` with an 11-bit identifier
  (SOF 1, identifier 11, RTR 1, IDE 1, r0 1, DLC 4, CRC 15) and ``g = 54`` with a 29-bit
  one (SOF 1, base identifier 11, SRR 1, IDE 1, extension 18, RTR 1, r1 1, r0 1, DLC 4,
  CRC 15);
* a stuff bit after every five equal bits of the stuffed part, at most
  ``floor((g + 8 s - 1) / 4)`` of them;
* 13 bits never stuffed: CRC delimiter 1, ACK slot 1, ACK delimiter 1, end of frame 7 and
  the intermission 3 that separates two frames.

So the worst case is ``g + 8 s + 13 + floor((g + 8 s - 1) / 4)`` bits (135 for an 8-byte
standard frame: 7407 such frames per second fill a 1 Mbit/s bus); :func:`frame_bits`
counts the stuff bits of a given frame exactly (its CRC-15 computed).

:func:`drive_streams` lists the periodic frames a drive's object dictionary configures
(SYNC, its TPDOs, the synchronous RPDOs it expects, its heartbeat) with their rates;
:func:`bits_per_second` and :func:`load` add them up. Sporadic traffic (SDO, EMCY, NMT)
is not part of the configured load.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

from protocol.errors import ConfigError
from protocol.od import (
    CAN_ID_MASK, PDO_COUNT, CobId, FunctionCode, Index, PdoComm,
)

#: Default bitrate of the emulated bus [bit/s] (udp_multicast and virtual).
DEFAULT_BITRATE = 1_000_000
#: Bits never stuffed: CRC delimiter, ACK slot, ACK delimiter, EOF (7), intermission (3).
UNSTUFFED_BITS = 13
#: Stuffed bits of a frame without data: 11-bit and 29-bit identifier.
HEADER_BITS = {False: 34, True: 54}
_CRC15_POLY = 0x4599            # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
_MAX_DLC = 8


def _check_dlc(dlc: int) -> int:
    if isinstance(dlc, bool) or not isinstance(dlc, int) or not 0 <= dlc <= _MAX_DLC:
        raise ConfigError(f"data length (={dlc!r}) must be an integer in [0, {_MAX_DLC}]")
    return dlc


def worst_case_bits(dlc: int, extended: bool = False) -> int:
    """Bits on the wire of a frame of ``dlc`` data bytes with the most stuff bits.

    Raises
    ------
    ConfigError
        ``dlc`` outside [0, 8].
    """
    stuffed = HEADER_BITS[bool(extended)] + 8 * _check_dlc(dlc)
    return stuffed + UNSTUFFED_BITS + (stuffed - 1) // 4


def crc15(bits: Sequence[int]) -> int:
    """The CAN CRC-15 of a bit sequence (SOF through the data field)."""
    crc = 0
    for b in bits:
        nxt = (b & 1) ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= _CRC15_POLY
    return crc


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def frame_bitstream(can_id: int, data: bytes = b"", extended: bool = False,
                    remote: bool = False, dlc: int | None = None) -> list[int]:
    """The stuffed part of a frame before stuffing: SOF .. CRC sequence (0 dominant).

    ``dlc``: the data length code of a remote frame (its data field is empty); by
    default ``len(data)``.
    """
    data = bytes(data)
    n = _check_dlc(len(data) if dlc is None else dlc)
    if remote and data:
        raise ConfigError("a remote frame carries no data")
    if not remote and n != len(data):
        raise ConfigError(f"dlc (={n}) must equal the data length ({len(data)})")
    if extended:
        if not 0 <= can_id < 1 << 29:
            raise ConfigError(f"can_id (=0x{can_id:X}) must be a 29-bit identifier")
        head = [0] + _bits(can_id >> 18, 11) + [1, 1] + _bits(can_id & 0x3FFFF, 18) \
            + [1 if remote else 0, 0, 0]
    else:
        if not 0 <= can_id <= CAN_ID_MASK:
            raise ConfigError(f"can_id (=0x{can_id:X}) must be an 11-bit identifier")
        head = [0] + _bits(can_id, 11) + [1 if remote else 0, 0, 0]
    bits = head + _bits(n, 4)
    for byte in data:
        bits += _bits(byte, 8)
    return bits + _bits(crc15(bits), 15)


def stuff_bits(bits: Iterable[int]) -> int:
    """How many stuff bits a transmitter inserts into ``bits`` (one after every five
    equal bits; the stuff bit starts the next run)."""
    n = 0
    last = -1
    run = 0
    for b in bits:
        if b == last:
            run += 1
        else:
            last, run = b, 1
        if run == 5:
            n += 1
            last, run = 1 - b, 1
    return n


def frame_bits(can_id: int, data: bytes = b"", extended: bool = False,
               remote: bool = False, dlc: int | None = None) -> int:
    """Bits on the wire of this frame (its own stuff bits), intermission included."""
    stream = frame_bitstream(can_id, data, extended, remote, dlc)
    return len(stream) + stuff_bits(stream) + UNSTUFFED_BITS


# ------------------------------------------------------------ configured load
@dataclass(frozen=True)
class Stream:
    """A periodic frame on the bus.

    Parameters
    ----------
    name : str
        ``SYNC``, ``TPDO1``, ``RPDO2``, ``heartbeat``.
    can_id : int
    dlc : int
        Data bytes.
    rate : float
        Frames per second.
    """

    name: str
    can_id: int
    dlc: int
    rate: float

    @property
    def bits(self) -> int:
        """Worst-case bits of one frame."""
        return worst_case_bits(self.dlc)

    @property
    def bits_per_second(self) -> float:
        return self.rate * self.bits


def _mapped_bytes(values: Mapping[tuple[int, int], Any], map_index: int) -> int:
    n = int(values[(map_index, 0)])
    return sum(int(values[(map_index, i)]) & 0xFF for i in range(1, n + 1)) // 8


def drive_streams(values: Mapping[tuple[int, int], Any], node_id: int,
                  cycle: float) -> tuple[Stream, ...]:
    """The periodic frames a drive's object dictionary values configure.

    Parameters
    ----------
    values : mapping (index, subindex) -> value
        The drive's dictionary (0x1005, 0x1006, 0x1017, 0x1019, 0x14xx-0x1Bxx).
    node_id : int
    cycle : float
        The drive's communication cycle [s]: the SYNC period when 0x1006 is 0.

    Rates: SYNC every 0x1006 us (else every cycle); a synchronous TPDO of type n every
    n-th SYNC, of type 0 (on change) at most every SYNC; an event-driven TPDO at its
    event timer, or on change at most once per cycle and per inhibit time; a synchronous
    RPDO (type 0-240) once per SYNC; the heartbeat every 0x1017 ms. An event-driven RPDO
    (254/255) goes at the master's own rate and is not part of the drive's configuration.
    """
    if not math.isfinite(cycle) or cycle <= 0:
        raise ConfigError(f"cycle (={cycle!r}) must be > 0 s")
    period_us = int(values[(Index.COMMUNICATION_CYCLE, 0)])
    sync_period = period_us * 1e-6 if period_us else cycle
    f_sync = 1.0 / sync_period
    out = [Stream("SYNC", int(values[(Index.SYNC_COB_ID, 0)]) & CAN_ID_MASK,
                  1 if values[(Index.SYNC_OVERFLOW, 0)] else 0, f_sync)]
    for n in range(1, PDO_COUNT + 1):
        com = Index.TPDO_COMMUNICATION + n - 1
        cob = int(values[(com, PdoComm.COB_ID)])
        dlc = _mapped_bytes(values, Index.TPDO_MAPPING + n - 1)
        if cob & CobId.INVALID or not values[(Index.TPDO_MAPPING + n - 1, 0)]:
            continue
        tt = int(values[(com, PdoComm.TRANSMISSION_TYPE)])
        if tt == 0:
            rate = f_sync
        elif tt <= 240:
            rate = f_sync / tt
        else:
            timer_ms = int(values[(com, PdoComm.EVENT_TIMER)])
            inhibit = int(values[(com, PdoComm.INHIBIT_TIME)]) * 1e-4
            on_change = 1.0 / max(cycle, inhibit)
            rate = max(on_change, 1000.0 / timer_ms if timer_ms else 0.0)
        out.append(Stream(f"TPDO{n}", cob & CAN_ID_MASK, dlc, rate))
    for n in range(1, PDO_COUNT + 1):
        com = Index.RPDO_COMMUNICATION + n - 1
        cob = int(values[(com, PdoComm.COB_ID)])
        if cob & CobId.INVALID or not values[(Index.RPDO_MAPPING + n - 1, 0)] \
                or int(values[(com, PdoComm.TRANSMISSION_TYPE)]) > 240:
            continue
        out.append(Stream(f"RPDO{n}", cob & CAN_ID_MASK,
                          _mapped_bytes(values, Index.RPDO_MAPPING + n - 1), f_sync))
    hb = int(values[(Index.HEARTBEAT_TIME, 0)])
    if hb:
        out.append(Stream("heartbeat", FunctionCode.HEARTBEAT + node_id, 1, 1000.0 / hb))
    return tuple(out)


def bits_per_second(streams: Iterable[Stream]) -> float:
    """The bus time the streams take, in bits per second."""
    return sum(s.bits_per_second for s in streams)


def load(streams: Iterable[Stream], bitrate: int = DEFAULT_BITRATE) -> float:
    """Fraction of a bus of ``bitrate`` [bit/s] the streams take (1.0 = full).

    Raises
    ------
    ConfigError
        ``bitrate`` not a positive integer.
    """
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
        raise ConfigError(f"bitrate (={bitrate!r}) must be a positive integer [bit/s]")
    return bits_per_second(streams) / bitrate
