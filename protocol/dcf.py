"""A drive's configuration as a CiA 306 DCF (device configuration file), pure.

A DCF is the drive's EDS (:func:`protocol.od.generate_eds`) with a ``ParameterValue``
in the section of every object it configures and a ``[DeviceComissioning]`` section
(node id, name, bit rate). ``tuner backup`` writes one, ``tuner restore`` reads it back
with canopen's ``import_od`` (:func:`tuner.master.configuration.read_dcf`: this package
imports no bus library).

What a DCF holds (:func:`backup_entries`):

* identity, to refuse a DCF of another device: device type 0x1000, vendor, product,
  revision 0x1018:1-3, plant name 0x2000:1, parameter names 0x2000:3, controller
  structure 0x2010:8 (read only: compared, never written);
* every entry 0x1010 'save' persists: SYNC, heartbeat, the PDO communication and mapping
  parameters, the CiA 402 profile objects, the recorder and excitation settings, the
  plant's physical parameters 0x2001 (the ones in use, 0x2001:0);
* the active controller set: 0x2103:1-3 (id, CRC-32, count) and 0x2104:1-n.

Node-relative COB-IDs (the pre-defined connection set) are written ``$NODEID+0x...``,
so that a DCF restores onto another node id; every other value is absolute.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

from protocol.errors import ConfigError
from protocol.od import (
    CAN_ID_MASK, OD, ActiveSetSub, DataType, Entry, Index, LoopSub, ObjectDictionary,
    ObjectType, PlantSub, generate_eds,
)

Key = tuple[int, int]

#: read-only entries a DCF carries to identify the device it was taken from
IDENTITY: tuple[Key, ...] = (
    (Index.DEVICE_TYPE, 0), (Index.IDENTITY, 1), (Index.IDENTITY, 2), (Index.IDENTITY, 3),
    (Index.PLANT, PlantSub.NAME), (Index.PLANT, PlantSub.PARAMETER_NAMES),
    (Index.LOOP, LoopSub.STRUCTURE_NAME))
#: the active controller set (restored through 0x2106 + 0x2102, not written directly)
ACTIVE_SET_KEYS: tuple[Key, ...] = tuple((Index.ACTIVE_SET_ID, s) for s in ActiveSetSub)


def backup_entries(od: ObjectDictionary = OD, plant_count: int = 16,
                   set_count: int = 0) -> list[Entry]:
    """The entries a DCF holds, in dictionary order.

    Parameters
    ----------
    plant_count : int
        Physical parameters in use (0x2001:0).
    set_count : int
        Values of the active set (0x2103:3).
    """
    keys = set(IDENTITY) | set(ACTIVE_SET_KEYS)
    keys |= {(Index.ACTIVE_SET, i) for i in range(1, set_count + 1)}
    keys.add((Index.PLANT_PARAMETERS, 0))
    out = []
    for e in od.entries():
        k = (e.index, e.subindex)
        if e.index == Index.PLANT_PARAMETERS:
            if 0 < e.subindex <= plant_count:
                keys.add(k)
        elif e.persist:
            keys.add(k)
        if k in keys:
            out.append(e)
    return sorted(out, key=lambda e: (e.index, e.subindex))


def writable_config(entries: Iterable[Entry]) -> list[Entry]:
    """The entries of a DCF a restore writes (the configuration, not identity or set)."""
    skip = set(IDENTITY) | set(ACTIVE_SET_KEYS)
    return [e for e in entries if (e.index, e.subindex) not in skip
            and e.index != Index.ACTIVE_SET and e.access.writable]


def _value_text(e: Entry, value: Any, node_id: int) -> str:
    dt = e.data_type
    if dt is DataType.VISIBLE_STRING:
        return str(value)
    if dt in (DataType.DOMAIN, DataType.OCTET_STRING):
        return bytes(value).hex()
    if dt in (DataType.REAL32, DataType.REAL64):
        return repr(float(value))
    v = int(value)
    if e.node_offset and (v & CAN_ID_MASK) == ((int(e.default) + node_id) & CAN_ID_MASK):
        return f"$NODEID+0x{v - node_id:X}"
    return f"0x{v:X}" if v >= 0 else str(v)


def generate_dcf(values: Mapping[Key, Any], node_id: int, node_name: str = "",
                 bitrate: int | None = None, od: ObjectDictionary = OD,
                 file_name: str = "drive.dcf", created: str = "") -> str:
    """The DCF text: the EDS with ``ParameterValue`` for each entry of ``values``.

    Parameters
    ----------
    values : mapping (index, subindex) -> value
        What the drive read back (:func:`backup_entries`).
    node_id : int
        The node the values were read from (``$NODEID`` of relative COB-IDs).
    bitrate : int, optional
        [bit/s] for ``[DeviceComissioning] Baudrate`` (kbit/s); 0 when not known (a
        virtual or UDP bus has none).
    created : str
        Written as ``CreationDate``/``CreationTime`` comment (the caller's clock).

    Raises
    ------
    ConfigError
        A key the dictionary does not have.
    """
    for k in values:
        if od.entry(*k) is None:
            raise ConfigError(f"0x{k[0]:04X}:{k[1]} is not in the object dictionary")
    lines = generate_eds(od, file_name).split("\n")
    lines[0] = "; servotwin drive DCF (CiA 306), written by tuner backup" + \
        (f" at {created}" if created else "")
    out: list[str] = []
    section: Key | None = None

    def flush() -> None:
        if section is not None and section in values:
            e = od.entry(*section)
            assert e is not None
            out.append(f"ParameterValue={_value_text(e, values[section], node_id)}")

    for line in lines:
        if line.startswith("[") and line.endswith("]"):
            if out and out[-1] == "":
                out.pop()
                flush()
                out.append("")
            else:
                flush()
            section = _section_key(line[1:-1], od)
        out.append(line)
    flush()
    out += ["", "[DeviceComissioning]", f"NodeID={node_id}",
            f"NodeName={node_name or f'servotwin drive {node_id}'}",
            f"Baudrate={int(bitrate // 1000) if bitrate else 0}", "NetNumber=0",
            "NetworkName=servotwin", "CANopenManager=0", "LSS_SerialNumber=0", ""]
    return "\n".join(out)


def _section_key(name: str, od: ObjectDictionary) -> Key | None:
    """(index, subindex) of an EDS section (``1017``, ``1800sub1``), None for the others
    and for the header of an ARRAY / RECORD."""
    head, _, sub = name.partition("sub")
    try:
        index = int(head, 16)
        subindex = int(sub, 16) if sub else 0
    except ValueError:
        return None
    o = od.object(index)
    if o is None or (not sub and o.object_type is not ObjectType.VAR):
        return None
    return index, subindex
