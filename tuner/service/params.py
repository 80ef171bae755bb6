"""Reading a drive's active parameter set and declared model by SDO (``params`` queryable).

:func:`read_params` does the SDO uploads through any object with
``upload(index, subindex) -> bytes`` (a ``canopen`` SDO client, the master's DriveClient
``sdo``); :func:`params_record` is the pure part that turns the raw bytes into the JSON
record ``servotwin.drive-params/1``. Its ``active_set.params`` is the active set as a
:class:`protocol.paramset.ParamSet` document (``servotwin.params/1``, the same a
``tuner read`` writes), ``null`` when the drive has none; CRCs are in the one text form
of :func:`protocol.paramset.crc_text`.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Protocol

from protocol import codecs, paramset
from protocol.errors import ProtocolError, ServotwinError
from protocol.od import SdoAbort
from protocol.paramset import ParamSet, Structure

if TYPE_CHECKING:  # pragma: no cover
    from tuner.service.decode import TpdoLayout

PARAMS_SCHEMA = "servotwin.drive-params/1"
_U8, _U16, _U32 = struct.Struct("<B"), struct.Struct("<H"), struct.Struct("<I")
_R64 = struct.Struct("<d")


class SdoUpload(Protocol):
    def upload(self, index: int, subindex: int) -> bytes: ...


@dataclass(frozen=True)
class ActiveSet:
    """The active controller set of a drive (0x2101, 0x2103, 0x2104)."""

    set_id: int
    crc32: int
    names: tuple[str, ...]
    values: tuple[float, ...]

    @property
    def crc_ok(self) -> bool:
        """The CRC-32 the drive reports matches the values read back."""
        return paramset.crc32(self.values) == self.crc32


def _u(fmt: struct.Struct, raw: bytes, what: str) -> int:
    if len(raw) < fmt.size:
        raise ProtocolError(f"{what}: {len(raw)} bytes, needs {fmt.size}")
    return fmt.unpack(raw[:fmt.size])[0]


def read_active_set(sdo: SdoUpload) -> ActiveSet:
    """Upload the active set (names, id, CRC, values)."""
    names = codecs.split_names(sdo.upload(0x2101, 0).decode("latin-1"))
    set_id = _u(_U32, sdo.upload(0x2103, 1), "0x2103:1")
    crc = _u(_U32, sdo.upload(0x2103, 2), "0x2103:2")
    n = _u(_U8, sdo.upload(0x2103, 3), "0x2103:3")
    values = tuple(_R64.unpack(sdo.upload(0x2104, i)[:8])[0] for i in range(1, n + 1))
    return ActiveSet(set_id, crc, names[:n], values)


def read_tpdo_layout(sdo: SdoUpload, node: int) -> "TpdoLayout":
    """The drive's TPDO configuration (0x1800-0x1803 :1 COB-ID, :2 transmission type;
    0x1A00-0x1A03 mapping), so that a re-mapped drive is decoded as it is.

    Raises
    ------
    ConfigError
        When a mapping names an object the EDS does not have.
    """
    from tuner.service.decode import TpdoLayout

    tpdos = {}
    for n in range(1, 5):
        cob = _u(_U32, sdo.upload(0x1800 + n - 1, 1), f"0x{0x1800 + n - 1:04X}:1")
        trans = _u(_U8, sdo.upload(0x1800 + n - 1, 2), f"0x{0x1800 + n - 1:04X}:2")
        count = _u(_U8, sdo.upload(0x1A00 + n - 1, 0), f"0x{0x1A00 + n - 1:04X}:0")
        words = [_u(_U32, sdo.upload(0x1A00 + n - 1, i), f"0x{0x1A00 + n - 1:04X}:{i}")
                 for i in range(1, count + 1)] if not cob & 0x80000000 else []
        tpdos[n] = (cob, words, trans)
    return TpdoLayout.from_entries(node, tpdos)


def _text(sdo: SdoUpload, index: int, sub: int) -> str:
    """A VISIBLE_STRING; an empty one is refused with 0x08000024 (no data) by the drive."""
    try:
        return sdo.upload(index, sub).decode("latin-1")
    except Exception as err:  # noqa: BLE001 - only "no data" is an empty string
        if getattr(err, "code", None) == SdoAbort.NO_DATA:
            return ""
        raise


def read_params(sdo: SdoUpload, drive: str) -> dict[str, Any]:
    """Everything the ``params`` queryable replies, read from the drive.

    Raises
    ------
    ProtocolError, ServotwinTimeoutError
        When an SDO transfer is aborted or times out.
    """
    try:
        active = read_active_set(sdo)
        model_blob = sdo.upload(0x2002, 0)
        plant = _text(sdo, 0x2000, 1)
        variant = _text(sdo, 0x2000, 2)
        Ts = _R64.unpack(sdo.upload(0x2010, 1)[:8])[0]
        structure = _u(_U8, sdo.upload(0x2010, 3), "0x2010:3")
        ratio = _u(_U16, sdo.upload(0x2010, 4), "0x2010:4")
        inc = _R64.unpack(sdo.upload(0x2010, 7)[:8])[0]
        hb = _u(_U16, sdo.upload(0x1017, 0), "0x1017")
    except ServotwinError:          # the DriveClient's typed aborts and timeouts
        raise
    except Exception as err:  # noqa: BLE001 - another SDO client's exceptions
        raise ProtocolError(f"{drive}: SDO transfer failed reading params: "
                            f"{type(err).__name__}: {err}") from err
    return params_record(drive, active, model_blob, plant=plant, variant=variant, Ts=Ts,
                         structure=structure, cycle_ratio=ratio, increments_per_unit=inc,
                         heartbeat_ms=hb)


def params_record(drive: str, active: ActiveSet, model_blob: bytes, **loop: Any
                  ) -> dict[str, Any]:
    """The ``servotwin.drive-params/1`` record (pure)."""
    try:
        model: Any = json.loads(bytes(model_blob)) if model_blob else None
    except (json.JSONDecodeError, UnicodeDecodeError):
        model = None
    try:
        structure: Structure | None = Structure.from_code(loop.get("structure"))
    except ProtocolError:
        structure = None
    loop["structure_name"] = structure.label if structure is not None else None
    doc = None
    if structure is not None and active.values:
        doc = ParamSet(structure, active.values,
                       {"drive": drive, "set_id": active.set_id}).to_dict()
    return {"schema": PARAMS_SCHEMA, "drive": drive,
            "active_set": {"id": active.set_id, "crc32": paramset.crc_text(active.crc32),
                           "crc_ok": active.crc_ok, "params": doc},
            "declared_model": model, "loop": dict(loop)}


def as_mapping(record: Mapping[str, Any]) -> bytes:
    return json.dumps(record, separators=(",", ":")).encode()
