"""A pure CiA 301 SDO server: request bytes in, response bytes out, time explicit.

Why our own and not ``canopen.LocalNode``'s ``SdoServer``: that one answers block upload
with a plain upload, has no timeout, accepts a segmented download to a read-only or
unknown object until the last segment, does not check the announced size against the
type, sends 0x08000000 for any other problem, and sends through a network object (no
frame-in/frames-out seam). This one:

* expedited and segmented upload and download, block upload and block download (with
  CRC-16 when the client asks for it; protocol switch threshold honoured; lost
  segments re-requested through the block acknowledge);
* every malformed or impossible request gets an abort with the CiA 301 code: toggle
  0x05030000, timeout 0x05040000 (via :meth:`SdoServer.poll`), command specifier
  0x05040001, block size 0x05040002, sequence number 0x05040003, length 0x06070010 /
  0x06070012 / 0x06070013, and whatever the object access raises (0x06020000,
  0x06090011, 0x06010001/2, 0x06090030-32, 0x0800002x, ...).

The object access is a small protocol (:class:`ObjectAccess`) implemented by the node.
"""
from __future__ import annotations

import binascii
import enum
import struct
from typing import Callable, Protocol

from protocol.errors import SdoAbortError, ServotwinError
from protocol.od import SdoAbort

_HDR = struct.Struct("<BHB")
_ABORT = struct.Struct("<BHBI")
_U32 = struct.Struct("<I")


class ObjectAccess(Protocol):
    """What the SDO server needs from the object dictionary holder."""

    def sdo_read(self, index: int, subindex: int) -> bytes:
        """Bytes of the entry; raises SdoAbortError."""

    def sdo_check_write(self, index: int, subindex: int, size: int | None) -> None:
        """Would a download of ``size`` bytes be accepted at all (exists, writable,
        length)? Raises SdoAbortError. Called at the initiate of a segmented download."""

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        """Write (range checks, side effects) or raise SdoAbortError; all or nothing."""

    def sdo_fixed_size(self, index: int, subindex: int) -> int | None:
        """Size in bytes of a fixed-size entry, None for strings/domains/unknown."""


class _St(enum.Enum):
    IDLE = 0
    UPLOAD = 1
    DOWNLOAD = 2
    BLOCK_UP_INIT = 3
    BLOCK_UP_ACK = 4
    BLOCK_UP_END = 5
    BLOCK_DOWN = 6
    BLOCK_DOWN_END = 7


BLOCK_SIZE = 127   # segments per block the server asks for in a block download


def abort_frame(index: int, subindex: int, code: int) -> bytes:
    """An SDO abort transfer frame (8 bytes)."""
    return _ABORT.pack(0x80, index & 0xFFFF, subindex & 0xFF, code & 0xFFFFFFFF)


class SdoServer:
    """One SDO server channel.

    Parameters
    ----------
    access : ObjectAccess
        The object dictionary holder.
    timeout : float
        A transfer in progress with no request for this long is aborted (0x05040000) by
        :meth:`poll` [s].
    on_abort : callable, optional
        Called with each abort code sent (statistics).
    """

    def __init__(self, access: ObjectAccess, timeout: float = 1.0,
                 on_abort: Callable[[int], None] | None = None) -> None:
        self.access = access
        self.timeout = float(timeout)
        self.on_abort = on_abort
        self._last = 0.0
        self._reset()

    # ------------------------------------------------------------------ state
    def _reset(self) -> None:
        self._state = _St.IDLE
        self._index = 0
        self._sub = 0
        self._toggle = 0
        self._buf = bytearray()
        self._size: int | None = None
        # block upload
        self._blksize = 0
        self._pos = 0          # first byte of the current block
        self._sent = 0         # segments sent in the current block
        self._crc = False
        # block download
        self._expect = 1       # next sequence number expected in the current block
        self._ackseq = 0       # last in-order sequence number of the current block

    @property
    def busy(self) -> bool:
        return self._state is not _St.IDLE

    def _abort(self, code: int, index: int | None = None, sub: int | None = None) -> list[bytes]:
        idx = self._index if index is None else index
        sb = self._sub if sub is None else sub
        self._reset()
        if self.on_abort is not None:
            self.on_abort(int(code))
        return [abort_frame(idx, sb, code)]

    # ---------------------------------------------------------------- entries
    def poll(self, now: float) -> list[bytes]:
        """Abort a stalled transfer (0x05040000)."""
        if self._state is not _St.IDLE and now - self._last > self.timeout:
            return self._abort(SdoAbort.TIMEOUT)
        return []

    def handle(self, data: bytes, now: float) -> list[bytes]:
        """Process one request frame (the data field), return the response frames."""
        data = bytes(data)
        if not data:
            return []
        if len(data) < 8:
            # CiA 301: SDO frames have 8 data bytes; a short one cannot be interpreted
            idx, sub = (_HDR.unpack_from(data.ljust(4, b"\0"))[1:] if len(data) >= 4
                        else (0, 0))
            if data[0] >> 5 == 4:  # a short abort from the client: nothing to answer
                self._reset()
                return []
            return self._abort(SdoAbort.COMMAND_SPECIFIER, idx, sub)
        self._last = now
        cmd = data[0]
        ccs = cmd >> 5
        try:
            if self._state is _St.BLOCK_DOWN:  # a segment has no command specifier
                return self._block_segment(data)
            if ccs == 4:                       # abort from the client
                self._reset()
                return []
            if ccs == 1:
                return self._init_download(data)
            if ccs == 2:
                return self._init_upload(data)
            if ccs == 0:
                return self._segment_download(data)
            if ccs == 3:
                return self._segment_upload(data)
            if ccs == 5:
                return self._block_upload(data)
            if ccs == 6:
                return self._block_download(data)
            idx, sub = _HDR.unpack_from(data)[1:]
            return self._abort(SdoAbort.COMMAND_SPECIFIER, idx, sub)
        except SdoAbortError as err:
            return self._abort(err.code)
        except ServotwinError:
            # a typed error the object access did not translate: the general abort code
            return self._abort(SdoAbort.GENERAL)

    # --------------------------------------------------------------- download
    def _init_download(self, data: bytes) -> list[bytes]:
        cmd, index, sub = _HDR.unpack_from(data)
        self._reset()
        self._index, self._sub = index, sub
        expedited, size_ind = bool(cmd & 0x02), bool(cmd & 0x01)
        if expedited:
            n = 4 - ((cmd >> 2) & 0x3) if size_ind else None
            payload = data[4:8] if n is None else data[4:4 + n]
            if n is None:
                # size not indicated: take as many bytes as the type has (CiA 301)
                try:
                    self.access.sdo_check_write(index, sub, None)
                except SdoAbortError as err:
                    return self._abort(err.code)
                payload = self._trim_unsized(index, sub, payload)
            self.access.sdo_write(index, sub, payload)
            self._reset()
            return [_HDR.pack(0x60, index, sub) + b"\0\0\0\0"]
        size = _U32.unpack_from(data, 4)[0] if size_ind else None
        self.access.sdo_check_write(index, sub, size)
        self._state = _St.DOWNLOAD
        self._size = size
        self._index, self._sub = index, sub
        return [_HDR.pack(0x60, index, sub) + b"\0\0\0\0"]

    def _trim_unsized(self, index: int, sub: int, payload: bytes) -> bytes:
        n = self.access.sdo_fixed_size(index, sub)
        return payload[:n] if n is not None and n <= 4 else payload

    def _segment_download(self, data: bytes) -> list[bytes]:
        cmd = data[0]
        if self._state is not _St.DOWNLOAD:
            return self._abort(SdoAbort.COMMAND_SPECIFIER)
        toggle = cmd & 0x10
        if toggle != self._toggle:
            return self._abort(SdoAbort.TOGGLE_BIT)
        n = (cmd >> 1) & 0x7
        self._buf.extend(data[1:8 - n])
        if self._size is not None and len(self._buf) > self._size:
            return self._abort(SdoAbort.LENGTH_TOO_HIGH)
        if len(self._buf) > 1 << 20:
            return self._abort(SdoAbort.OUT_OF_MEMORY)
        resp = bytes([0x20 | toggle]) + b"\0" * 7
        self._toggle ^= 0x10
        if cmd & 0x01:                         # last segment
            if self._size is not None and len(self._buf) != self._size:
                return self._abort(SdoAbort.LENGTH_TOO_LOW if len(self._buf) < self._size
                                   else SdoAbort.LENGTH_TOO_HIGH)
            index, sub, buf = self._index, self._sub, bytes(self._buf)
            self.access.sdo_write(index, sub, buf)
            self._reset()
        return [resp]

    # ----------------------------------------------------------------- upload
    def _init_upload(self, data: bytes) -> list[bytes]:
        _, index, sub = _HDR.unpack_from(data)
        self._reset()
        self._index, self._sub = index, sub
        value = self.access.sdo_read(index, sub)
        return self._upload_response(index, sub, value)

    def _upload_response(self, index: int, sub: int, value: bytes) -> list[bytes]:
        # an empty value (an empty string) goes as a segmented upload of size 0; the
        # object access raises 0x08000024 itself where "no data" is an error
        if 0 < len(value) <= 4:
            cmd = 0x43 | ((4 - len(value)) << 2)
            self._reset()
            return [_HDR.pack(cmd, index, sub) + value.ljust(4, b"\0")]
        self._state = _St.UPLOAD
        self._buf = bytearray(value)
        self._index, self._sub = index, sub
        return [_HDR.pack(0x41, index, sub) + _U32.pack(len(value))]

    def _segment_upload(self, data: bytes) -> list[bytes]:
        cmd = data[0]
        if self._state is not _St.UPLOAD:
            return self._abort(SdoAbort.COMMAND_SPECIFIER)
        toggle = cmd & 0x10
        if toggle != self._toggle:
            return self._abort(SdoAbort.TOGGLE_BIT)
        chunk = bytes(self._buf[:7])
        del self._buf[:7]
        last = not self._buf
        resp = bytes([toggle | ((7 - len(chunk)) << 1) | (1 if last else 0)]) \
            + chunk.ljust(7, b"\0")
        self._toggle ^= 0x10
        if last:
            self._reset()
        return [resp]

    # ------------------------------------------------------------ block upload
    def _block_upload(self, data: bytes) -> list[bytes]:
        cmd = data[0]
        cs = cmd & 0x03
        if cs == 0 and not cmd & 0x18:                       # initiate
            _, index, sub = _HDR.unpack_from(data)
            self._reset()
            self._index, self._sub = index, sub
            blksize, pst = data[4], data[5]
            if not 1 <= blksize <= 127:
                return self._abort(SdoAbort.INVALID_BLOCK_SIZE)
            value = self.access.sdo_read(index, sub)
            if pst and len(value) <= pst:                    # protocol switch
                return self._upload_response(index, sub, value)
            self._crc = bool(cmd & 0x04)
            self._buf = bytearray(value)
            self._blksize = blksize
            self._pos = 0
            self._state = _St.BLOCK_UP_INIT
            sc = 0x04 if self._crc else 0
            return [_HDR.pack(0xC0 | sc | 0x02, index, sub) + _U32.pack(len(value))]
        if cs == 3:                                          # start upload
            if self._state is not _St.BLOCK_UP_INIT:
                return self._abort(SdoAbort.COMMAND_SPECIFIER)
            return self._send_block()
        if cs == 2:                                          # block acknowledge
            if self._state is not _St.BLOCK_UP_ACK:
                return self._abort(SdoAbort.COMMAND_SPECIFIER)
            ackseq, blksize = data[1], data[2]
            if ackseq > self._sent:
                return self._abort(SdoAbort.INVALID_SEQUENCE)
            if not 1 <= blksize <= 127:
                return self._abort(SdoAbort.INVALID_BLOCK_SIZE)
            self._pos = min(len(self._buf), self._pos + 7 * ackseq)
            self._blksize = blksize
            if self._pos >= len(self._buf):                 # everything confirmed
                rest = len(self._buf) % 7
                n = 7 - rest if rest else (0 if self._buf else 7)   # empty: one void segment
                crc = binascii.crc_hqx(bytes(self._buf), 0) if self._crc else 0
                self._state = _St.BLOCK_UP_END
                return [bytes([0xC1 | (n << 2)]) + struct.pack("<H", crc) + b"\0" * 5]
            return self._send_block()
        if cs == 1:                                          # end response
            if self._state is not _St.BLOCK_UP_END:
                return self._abort(SdoAbort.COMMAND_SPECIFIER)
            self._reset()
            return []
        return self._abort(SdoAbort.COMMAND_SPECIFIER)

    # ---------------------------------------------------------- block download
    def _block_download(self, data: bytes) -> list[bytes]:
        cmd = data[0]
        cs = cmd & 0x01
        if cs == 0:                                          # initiate
            _, index, sub = _HDR.unpack_from(data)
            self._reset()
            self._index, self._sub = index, sub
            size = _U32.unpack_from(data, 4)[0] if cmd & 0x02 else None
            self.access.sdo_check_write(index, sub, size)
            self._size = size
            self._crc = bool(cmd & 0x04)
            self._state = _St.BLOCK_DOWN
            self._expect, self._ackseq = 1, 0
            sc = 0x04 if self._crc else 0
            return [_HDR.pack(0xA0 | sc, index, sub) + bytes([BLOCK_SIZE, 0, 0, 0])]
        if self._state is not _St.BLOCK_DOWN_END:            # end without a transfer
            return self._abort(SdoAbort.COMMAND_SPECIFIER)
        n = (cmd >> 2) & 0x7
        if n and len(self._buf) >= n:
            del self._buf[len(self._buf) - n:]
        buf = bytes(self._buf)
        if self._size is not None and len(buf) != self._size:
            return self._abort(SdoAbort.LENGTH_TOO_LOW if len(buf) < self._size
                               else SdoAbort.LENGTH_TOO_HIGH)
        if self._crc and struct.unpack_from("<H", data, 1)[0] != binascii.crc_hqx(buf, 0):
            return self._abort(SdoAbort.CRC_ERROR)
        index, sub = self._index, self._sub
        self.access.sdo_write(index, sub, buf)
        self._reset()
        return [bytes([0xA1]) + b"\0" * 7]

    def _block_segment(self, data: bytes) -> list[bytes]:
        seq, last = data[0] & 0x7F, bool(data[0] & 0x80)
        if seq == 0:
            if data[0] == 0x80:                              # the client aborted
                self._reset()
                return []
            return self._abort(SdoAbort.INVALID_SEQUENCE)
        if seq > BLOCK_SIZE:
            return self._abort(SdoAbort.INVALID_SEQUENCE)
        in_order = seq == self._expect
        if in_order:
            self._buf.extend(data[1:8])
            self._ackseq = seq
            self._expect += 1
            if len(self._buf) > 1 << 20:
                return self._abort(SdoAbort.OUT_OF_MEMORY)
        if seq < BLOCK_SIZE and not last:
            return []                                        # block not over yet
        ack = bytes([0xA2, self._ackseq, BLOCK_SIZE]) + b"\0" * 5
        if last and in_order:
            self._state = _St.BLOCK_DOWN_END
        self._expect, self._ackseq = 1, 0                    # the next block restarts at 1
        return [ack]

    def _send_block(self) -> list[bytes]:
        if not self._buf:                                    # an empty value
            self._sent = 1
            self._state = _St.BLOCK_UP_ACK
            return [bytes([0x81]) + b"\0" * 7]
        frames = []
        pos = self._pos
        seq = 0
        while seq < self._blksize and pos < len(self._buf):
            seq += 1
            chunk = bytes(self._buf[pos:pos + 7])
            pos += 7
            last = pos >= len(self._buf)
            frames.append(bytes([seq | (0x80 if last else 0)]) + chunk.ljust(7, b"\0"))
        self._sent = seq
        self._state = _St.BLOCK_UP_ACK
        return frames
