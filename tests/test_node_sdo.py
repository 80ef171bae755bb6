"""The pure SDO server: frame transcripts (no bus), every abort path named in CiA 301."""
from __future__ import annotations

import binascii
import struct

import pytest

from drive_emulator.node.sdo import SdoServer, abort_frame
from protocol.od import SdoAbort
from protocol.errors import SdoAbortError


class DictAccess:
    """A minimal object holder: (0x2000,0) U32 rw, (0x2001,0) DOMAIN rw, (0x2002,0) ro."""

    def __init__(self) -> None:
        self.data = {(0x2000, 0): b"\x01\x00\x00\x00", (0x2001, 0): bytes(range(40)),
                     (0x2002, 0): b"\x07\x00"}

    def _check(self, i: int, s: int) -> None:
        if i not in {k[0] for k in self.data}:
            raise SdoAbortError(SdoAbort.NO_OBJECT)
        if (i, s) not in self.data:
            raise SdoAbortError(SdoAbort.NO_SUBINDEX)

    def sdo_read(self, i: int, s: int) -> bytes:
        self._check(i, s)
        return self.data[(i, s)]

    def sdo_fixed_size(self, i: int, s: int) -> int | None:
        return 4 if (i, s) == (0x2000, 0) else 2 if (i, s) == (0x2002, 0) else None

    def sdo_check_write(self, i: int, s: int, size: int | None) -> None:
        self._check(i, s)
        if (i, s) == (0x2002, 0):
            raise SdoAbortError(SdoAbort.READ_ONLY)
        if (i, s) == (0x2000, 0) and size is not None and size != 4:
            raise SdoAbortError(SdoAbort.LENGTH_TOO_HIGH if size > 4 else SdoAbort.LENGTH_TOO_LOW)

    def sdo_write(self, i: int, s: int, data: bytes) -> None:
        self.sdo_check_write(i, s, len(data))
        self.data[(i, s)] = bytes(data)


def req(cmd: int, index: int = 0, sub: int = 0, payload: bytes = b"") -> bytes:
    return struct.pack("<BHB", cmd, index, sub) + payload.ljust(4, b"\0")


def aborted(frames: list[bytes], code: int) -> bool:
    return len(frames) == 1 and frames[0][0] == 0x80 and \
        struct.unpack_from("<I", frames[0], 4)[0] == code


@pytest.fixture
def srv() -> tuple[SdoServer, DictAccess]:
    acc = DictAccess()
    codes: list[int] = []
    s = SdoServer(acc, timeout=0.5, on_abort=codes.append)
    s.codes = codes  # type: ignore[attr-defined]
    return s, acc


def test_expedited_upload_and_download(srv):
    s, acc = srv
    (r,) = s.handle(req(0x40, 0x2000), 0.0)
    assert r == bytes([0x43, 0x00, 0x20, 0x00, 1, 0, 0, 0])
    (r,) = s.handle(req(0x23, 0x2000, 0, b"\x05\x06\x07\x08"), 0.0)
    assert r[0] == 0x60 and acc.data[(0x2000, 0)] == b"\x05\x06\x07\x08"
    # 2-byte object: n = 2 unused bytes
    (r,) = s.handle(req(0x40, 0x2002), 0.0)
    assert r[0] == 0x4B and r[4:6] == b"\x07\x00"


def test_expedited_download_wrong_size_and_read_only(srv):
    s, acc = srv
    assert aborted(s.handle(req(0x2B, 0x2000, 0, b"\x01\x02"), 0.0), SdoAbort.LENGTH_TOO_LOW)
    assert aborted(s.handle(req(0x23, 0x2002, 0, b"\x01\x02\x03\x04"), 0.0),
                   SdoAbort.READ_ONLY)
    assert aborted(s.handle(req(0x40, 0x3000), 0.0), SdoAbort.NO_OBJECT)
    assert aborted(s.handle(req(0x40, 0x2000, 9), 0.0), SdoAbort.NO_SUBINDEX)
    assert acc.data[(0x2000, 0)] == b"\x01\x00\x00\x00"


def test_segmented_upload(srv):
    s, acc = srv
    (r,) = s.handle(req(0x40, 0x2001), 0.0)
    assert r[0] == 0x41 and struct.unpack_from("<I", r, 4)[0] == 40
    got, toggle = b"", 0
    while True:
        (r,) = s.handle(bytes([0x60 | toggle]) + b"\0" * 7, 0.0)
        assert r[0] & 0x10 == toggle
        n = (r[0] >> 1) & 7
        got += r[1:8 - n]
        toggle ^= 0x10
        if r[0] & 1:
            break
    assert got == bytes(range(40))
    assert not s.busy


def test_segmented_download_and_toggle_error(srv):
    s, acc = srv
    blob = bytes(range(100, 120))
    (r,) = s.handle(req(0x21, 0x2001, 0, struct.pack("<I", len(blob))), 0.0)
    assert r[0] == 0x60
    toggle, pos = 0, 0
    while pos < len(blob):
        chunk = blob[pos:pos + 7]
        pos += 7
        last = pos >= len(blob)
        cmd = toggle | ((7 - len(chunk)) << 1) | (1 if last else 0)
        (r,) = s.handle(bytes([cmd]) + chunk.ljust(7, b"\0"), 0.0)
        assert r[0] == 0x20 | toggle
        toggle ^= 0x10
    assert acc.data[(0x2001, 0)] == blob
    # toggle not alternated
    s.handle(req(0x21, 0x2001, 0, struct.pack("<I", 14)), 0.0)
    s.handle(bytes([0x00]) + b"a" * 7, 0.0)
    assert aborted(s.handle(bytes([0x00]) + b"b" * 7, 0.0), SdoAbort.TOGGLE_BIT)
    assert acc.data[(0x2001, 0)] == blob


def test_segmented_download_more_than_announced(srv):
    s, acc = srv
    s.handle(req(0x21, 0x2001, 0, struct.pack("<I", 5)), 0.0)
    assert aborted(s.handle(bytes([0x01]) + b"x" * 7, 0.0), SdoAbort.LENGTH_TOO_HIGH)
    s.handle(req(0x21, 0x2001, 0, struct.pack("<I", 9)), 0.0)
    assert aborted(s.handle(bytes([0x01 | (2 << 1)]) + b"x" * 7, 0.0), SdoAbort.LENGTH_TOO_LOW)
    # a segmented download to a read-only object is refused at the initiate
    assert aborted(s.handle(req(0x21, 0x2002, 0, struct.pack("<I", 9)), 0.0),
                   SdoAbort.READ_ONLY)


def test_timeout_and_stray_segments(srv):
    s, acc = srv
    s.handle(req(0x40, 0x2001), 0.0)
    assert s.poll(0.4) == []
    (r,) = s.poll(0.6)
    assert r == abort_frame(0x2001, 0, SdoAbort.TIMEOUT)
    assert not s.busy
    assert aborted(s.handle(bytes([0x60]) + b"\0" * 7, 1.0), SdoAbort.COMMAND_SPECIFIER)
    assert aborted(s.handle(bytes([0x00]) + b"\0" * 7, 1.0), SdoAbort.COMMAND_SPECIFIER)
    assert aborted(s.handle(bytes([0xE0]) + b"\0" * 7, 1.0), SdoAbort.COMMAND_SPECIFIER)
    assert aborted(s.handle(bytes([0x40, 0x00]), 1.0), SdoAbort.COMMAND_SPECIFIER)
    assert s.handle(abort_frame(0x2001, 0, 0x08000000), 1.0) == []
    assert s.codes == [SdoAbort.TIMEOUT] + [SdoAbort.COMMAND_SPECIFIER] * 4


def _block_upload(s: SdoServer, index: int, blksize: int, crc: bool = True,
                  drop_at: int | None = None) -> bytes:
    cmd = 0xA0 | (0x04 if crc else 0)
    (r,) = s.handle(struct.pack("<BHBBB", cmd, index, 0, blksize, 0) + b"\0\0", 0.0)
    assert r[0] & 0xE0 == 0xC0 and r[0] & 0x02
    size = struct.unpack_from("<I", r, 4)[0]
    frames = s.handle(bytes([0xA3]) + b"\0" * 7, 0.0)
    data = b""
    dropped = False
    while True:
        ackseq = 0
        for f in frames:
            seq = f[0] & 0x7F
            if drop_at is not None and not dropped and seq == drop_at:
                dropped = True
                break
            assert seq == ackseq + 1
            ackseq = seq
            data += f[1:8]
        frames = s.handle(bytes([0xA2, ackseq, blksize]) + b"\0" * 5, 0.0)
        if frames and frames[0][0] & 0xE3 == 0xC1:
            n = (frames[0][0] >> 2) & 7
            data = data[:len(data) - n]
            if crc:
                assert struct.unpack_from("<H", frames[0], 1)[0] == binascii.crc_hqx(data, 0)
            assert s.handle(bytes([0xA1]) + b"\0" * 7, 0.0) == []
            assert len(data) == size
            return data


@pytest.mark.parametrize("blksize", [1, 3, 127])
def test_block_upload(srv, blksize):
    s, acc = srv
    assert _block_upload(s, 0x2001, blksize) == bytes(range(40))
    assert not s.busy


def test_empty_value_uploads_segmented_and_by_block(srv):
    s, acc = srv
    acc.data[(0x2001, 0)] = b""
    (r,) = s.handle(req(0x40, 0x2001), 0.0)
    assert r[0] == 0x41 and struct.unpack_from("<I", r, 4)[0] == 0
    (r,) = s.handle(bytes([0x60]) + b"\0" * 7, 0.0)
    assert r[0] == 0x0F and not s.busy                 # n = 7, last
    assert _block_upload(s, 0x2001, 5) == b""


def test_block_upload_retransmits_after_a_lost_segment(srv):
    s, acc = srv
    acc.data[(0x2001, 0)] = bytes(range(200))
    assert _block_upload(s, 0x2001, 10, drop_at=4) == bytes(range(200))


def test_block_upload_bad_block_size_and_sequence(srv):
    s, acc = srv
    assert aborted(s.handle(struct.pack("<BHBBB", 0xA4, 0x2001, 0, 0, 0) + b"\0\0", 0.0),
                   SdoAbort.INVALID_BLOCK_SIZE)
    s.handle(struct.pack("<BHBBB", 0xA4, 0x2001, 0, 4, 0) + b"\0\0", 0.0)
    s.handle(bytes([0xA3]) + b"\0" * 7, 0.0)
    assert aborted(s.handle(bytes([0xA2, 9, 4]) + b"\0" * 5, 0.0), SdoAbort.INVALID_SEQUENCE)
    # protocol switch threshold: small objects come back as a normal upload
    (r,) = s.handle(struct.pack("<BHBBB", 0xA4, 0x2000, 0, 4, 8) + b"\0\0", 0.0)
    assert r[0] == 0x43
    # a block download end without a transfer
    assert aborted(s.handle(bytes([0xC1]) + b"\0" * 7, 0.0), SdoAbort.COMMAND_SPECIFIER)


def _block_download(s: SdoServer, index: int, blob: bytes, crc: bool = True,
                    drop: int | None = None, bad_crc: bool = False) -> list[bytes]:
    cmd = 0xC2 | (0x04 if crc else 0)
    (r,) = s.handle(struct.pack("<BHBI", cmd, index, 0, len(blob)), 0.0)
    if r[0] == 0x80:
        return [r]
    assert r[0] & 0xE3 == 0xA0 and bool(r[0] & 0x04) == crc
    blksize = r[4]
    segs = [blob[i:i + 7] for i in range(0, len(blob), 7)]
    pos = 0
    dropped = False
    while pos < len(segs):
        block = segs[pos:pos + blksize]
        ack = None
        for j, chunk in enumerate(block, 1):
            last = pos + j == len(segs)
            if drop is not None and not dropped and pos + j == drop:
                dropped = True
                continue
            out = s.handle(bytes([j | (0x80 if last else 0)]) + chunk.ljust(7, b"\0"), 0.0)
            if out:
                ack = out
        if ack is None:          # the block's last frame was lost: nothing to answer yet
            raise AssertionError("server did not acknowledge the block")
        (a,) = ack
        if a[0] == 0x80:
            return [a]
        assert a[0] == 0xA2
        pos += a[1]
        blksize = a[2]
    n = (7 - len(blob) % 7) % 7
    c = binascii.crc_hqx(blob, 0) ^ (1 if bad_crc else 0)
    return s.handle(bytes([0xC1 | (n << 2)]) + struct.pack("<H", c) + b"\0" * 5, 0.0)


@pytest.mark.parametrize("size", [1, 7, 8, 300, 2000])
def test_block_download(srv, size):
    s, acc = srv
    blob = bytes((i * 7 + 3) % 256 for i in range(size))
    (r,) = _block_download(s, 0x2001, blob)
    assert r == bytes([0xA1]) + b"\0" * 7
    assert acc.data[(0x2001, 0)] == blob and not s.busy


def test_block_download_lost_segment_crc_and_refusals(srv):
    s, acc = srv
    blob = bytes(range(250)) * 4
    (r,) = _block_download(s, 0x2001, blob, drop=30)       # re-sent after the ack
    assert r[0] == 0xA1 and acc.data[(0x2001, 0)] == blob
    old = acc.data[(0x2001, 0)]
    assert aborted(_block_download(s, 0x2001, b"x" * 50, bad_crc=True), SdoAbort.CRC_ERROR)
    assert acc.data[(0x2001, 0)] == old
    assert aborted(_block_download(s, 0x2002, b"x" * 50), SdoAbort.READ_ONLY)
    assert aborted(_block_download(s, 0x2000, b"x" * 50), SdoAbort.LENGTH_TOO_HIGH)
    s.handle(struct.pack("<BHBI", 0xC6, 0x2001, 0, 14), 0.0)
    assert s.handle(bytes([0x05]) + b"\0" * 7, 0.0) == []           # out of order: wait
    (a,) = s.handle(bytes([0xFF]) + b"\0" * 7, 0.0)                # end of block, 0 good
    assert a[:3] == bytes([0xA2, 0, 127])
    assert aborted(s.handle(bytes([0x00]) + b"\1" * 7, 0.0), SdoAbort.INVALID_SEQUENCE)
