"""Codecs of the drive's manufacturer objects (pure; bytes in, values out).

* Controller parameter sets (0x2100 / 0x2104 / 0x2106) have their own module,
  :mod:`protocol.paramset` (packing, CRC-32, the ``servotwin.params/1`` document).
* Recorder DOMAIN (0x2201): :class:`RecorderData` with a header (magic, version, sizes,
  sample period, first sample index, signal names), REAL64 columns, and a CRC-32
  trailer over everything before it::

      offset  type      field
      0       4 bytes   magic b"STRC"
      4       U16       layout version (1)
      6       U16       number of signals m
      8       U32       samples per signal n
      12      REAL64    sample period of the record (Ts * decimation) [s]
      20      U64       servo sample index of the first record
      28      m x       signal name: U8 length + ASCII bytes
      ...     m*n x     REAL64, signal by signal (column j = samples of signal j)
      end-4   U32       CRC-32 of all preceding bytes

* Declared plant model (0x2002): the JSON of :class:`protocol.plant.PlantModel`
  (schema ``servotwin.plant/1``), UTF-8.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from protocol.errors import ChecksumError, ConfigError, ProtocolError
from protocol.plant import PlantModel

_REC_HEADER = struct.Struct("<4sHHIdQ")
_U32 = struct.Struct("<I")
RECORDER_MAGIC = b"STRC"
RECORDER_VERSION = 1


# ----------------------------------------------------------------- recorder
@dataclass(frozen=True)
class RecorderData:
    """A capture of the recorder.

    Parameters
    ----------
    signals : tuple of str
        Signal names (column order).
    Ts : float
        Sample period of the record [s] (servo period x decimation).
    first_sample : int
        Servo sample index of the first record.
    data : numpy.ndarray
        Shape (n_samples, n_signals), float64.
    """

    signals: tuple[str, ...]
    Ts: float
    first_sample: int
    data: np.ndarray

    def __post_init__(self) -> None:
        arr = np.asarray(self.data, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != len(self.signals):
            raise ConfigError(f"data shape {arr.shape} must be (n, {len(self.signals)})")
        object.__setattr__(self, "data", arr)
        object.__setattr__(self, "signals", tuple(self.signals))

    def column(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.signals.index(name)]
        except ValueError as err:
            raise ConfigError(f"signal {name!r} not recorded; have {list(self.signals)}") \
                from err

    def as_dict(self) -> Mapping[str, np.ndarray]:
        return {n: self.data[:, j] for j, n in enumerate(self.signals)}

    def encode(self) -> bytes:
        """The DOMAIN bytes of 0x2201."""
        n, m = self.data.shape
        parts = [_REC_HEADER.pack(RECORDER_MAGIC, RECORDER_VERSION, m, n, float(self.Ts),
                                  int(self.first_sample))]
        for name in self.signals:
            b = name.encode("ascii")
            if len(b) > 255:
                raise ConfigError(f"signal name {name!r} longer than 255 bytes")
            parts.append(bytes([len(b)]) + b)
        parts.append(np.ascontiguousarray(self.data.T, dtype="<f8").tobytes())
        body = b"".join(parts)
        return body + _U32.pack(zlib.crc32(body) & 0xFFFFFFFF)

    @classmethod
    def decode(cls, blob: bytes) -> "RecorderData":
        """Parse 0x2201 bytes; checks magic, version, sizes and the CRC-32 trailer.

        Raises
        ------
        ProtocolError
            On any inconsistency, naming it.
        """
        blob = bytes(blob)
        if len(blob) < _REC_HEADER.size + 4:
            raise ProtocolError(f"recorder data too short ({len(blob)} bytes)")
        body, (crc,) = blob[:-4], _U32.unpack(blob[-4:])
        if zlib.crc32(body) & 0xFFFFFFFF != crc:
            raise ChecksumError("recorder data CRC-32 mismatch")
        magic, ver, m, n, Ts, first = _REC_HEADER.unpack_from(body)
        if magic != RECORDER_MAGIC:
            raise ProtocolError(f"recorder data magic {magic!r} != {RECORDER_MAGIC!r}")
        if ver != RECORDER_VERSION:
            raise ProtocolError(f"recorder layout version {ver} (supported: 1)")
        off = _REC_HEADER.size
        names = []
        for _ in range(m):
            if off >= len(body):
                raise ProtocolError("recorder data truncated in the signal names")
            ln = body[off]
            names.append(body[off + 1:off + 1 + ln].decode("ascii"))
            off += 1 + ln
        need = off + 8 * m * n
        if len(body) != need:
            raise ProtocolError(f"recorder data has {len(body)} bytes, layout needs {need}")
        cols = np.frombuffer(body, dtype="<f8", count=m * n, offset=off).reshape(m, n)
        return cls(tuple(names), Ts, first, cols.T.copy())


# --------------------------------------------------------- plant declaration
def encode_plant_model(model: PlantModel) -> bytes:
    """0x2002 DOMAIN: the model's JSON (UTF-8)."""
    return model.to_json().encode("utf-8")


def decode_plant_model(blob: bytes) -> PlantModel:
    """Inverse of :func:`encode_plant_model` (raises ModelError on a bad model)."""
    return PlantModel.from_json(bytes(blob))


def split_names(text: str) -> tuple[str, ...]:
    """Comma separated names (0x2000:3, 0x2101, 0x2200:1) to a tuple."""
    return tuple(s.strip() for s in text.split(",") if s.strip())
