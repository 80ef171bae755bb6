"""Back up a drive's whole configuration and restore it, over SDO (``tuner backup`` /
``tuner restore``).

:func:`backup` reads the entries of :func:`protocol.dcf.backup_entries` (identity,
every persistent entry, the plant parameters in use, the active controller set).
:func:`restore` writes a backup back in an order the drive accepts
(:func:`restore_plan`, pure):

1. communication objects outside the PDOs (0x1005, 0x1006, 0x1017, 0x1019; 0x1006 is
   zeroed first when 0x1019 changes, CiA 301 allows a counter change only then);
2. the plant's physical parameters 0x2001 (each rebuilds the simulated plant), then the
   other application objects (CiA 402 profile, recorder, excitation);
3. each PDO whose parameters differ, by the CiA 301 procedure: invalidate the COB-ID
   (bit 31), communication parameters, mapping count 0, the mapping entries, the count,
   then the COB-ID as it was backed up;
4. the controller set: the staged set 0x2106 and a commit 0x2102 with the backed-up id
   (CRC-32 checked against 0x2103:2), unless the drive runs that set already.

Only values that differ are written; then everything is read back and compared: the
report lists each difference (none after a good restore).
"""
from __future__ import annotations

import io
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from protocol import paramset
from protocol.dcf import ACTIVE_SET_KEYS, IDENTITY, backup_entries, writable_config
from protocol.errors import ConfigError, ProtocolError, SdoAbortError
from protocol.od import DataType
from protocol.od import (
    OD, PDO_COUNT, ActiveSetSub, CobId, Entry, Index, LoopSub, PdoComm, SdoAbort, State402,
)
from protocol.paramset import ParamSet, Structure

Key = tuple[int, int]
Write = tuple[Key, Any]
Progress = Callable[[str, str], None]


def _key_name(k: Key) -> str:
    e = OD.entry(*k)
    return f"0x{k[0]:04X}:{k[1]} {e.name if e else ''}".rstrip()


@dataclass(frozen=True)
class Difference:
    """One entry whose value on the drive is not the backed-up one."""

    index: int
    subindex: int
    name: str
    expected: Any
    actual: Any

    def to_dict(self) -> dict[str, Any]:
        return {"object": f"0x{self.index:04X}:{self.subindex}", "name": self.name,
                "expected": _jsonable(self.expected), "actual": _jsonable(self.actual)}


def _jsonable(v: Any) -> Any:
    return v.hex() if isinstance(v, (bytes, bytearray)) else v


@dataclass
class RestoreReport:
    """What a restore did and found."""

    node_id: int
    objects: int                        # entries in the backup
    written: list[str] = field(default_factory=list)
    set_committed: bool = False
    stored: bool = False
    differences: list[Difference] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.differences

    def to_dict(self) -> dict[str, Any]:
        return {"schema": "servotwin.restore-result/1", "node_id": self.node_id,
                "objects": self.objects, "writes": len(self.written),
                "written": self.written, "set_committed": self.set_committed,
                "stored": self.stored, "differences": [d.to_dict() for d in self.differences],
                "ok": self.ok, "wall_s": self.wall_s}


# ---------------------------------------------------------------------- reading
def read_values(client: Any, entries: Sequence[Entry]) -> dict[Key, Any]:
    """Read ``entries`` (an empty VISIBLE_STRING, aborted with 0x08000024, reads "")."""
    out: dict[Key, Any] = {}
    for e in entries:
        try:
            out[(e.index, e.subindex)] = client.read(e.index, e.subindex)
        except SdoAbortError as err:
            if err.code != SdoAbort.NO_DATA:
                raise
            out[(e.index, e.subindex)] = ""
    return out


def backup(client: Any) -> dict[Key, Any]:
    """The drive's configuration: every entry of :func:`protocol.dcf.backup_entries`."""
    plant_count = int(client.read(Index.PLANT_PARAMETERS, 0))
    set_count = int(client.read(Index.ACTIVE_SET_ID, ActiveSetSub.COUNT))
    return read_values(client, backup_entries(OD, plant_count, set_count))


def active_set_of(values: Mapping[Key, Any]) -> ParamSet | None:
    """The controller set a backup holds (None when the drive had none).

    Raises
    ------
    ConfigError
        The values do not match the backed-up CRC-32 (an edited or damaged file).
    """
    n = int(values.get((Index.ACTIVE_SET_ID, ActiveSetSub.COUNT), 0))
    if n == 0:
        return None
    st = Structure.from_name(values[(Index.LOOP, LoopSub.STRUCTURE_NAME)])
    try:
        vals = tuple(float(values[(Index.ACTIVE_SET, i)]) for i in range(1, n + 1))
    except KeyError as err:
        raise ConfigError(f"the backup has {n} set values (0x2103:3) but lacks "
                          f"0x2104:{err.args[0][1]}") from err
    crc = int(values[(Index.ACTIVE_SET_ID, ActiveSetSub.CRC32)])
    if paramset.crc32(vals) != crc:
        raise ConfigError("the backed-up set's values have CRC "
                          f"{paramset.crc_text(paramset.crc32(vals))}, "
                          f"0x2103:2 says {paramset.crc_text(crc)}: the file was edited")
    return ParamSet(st, vals, {"set_id": int(values[(Index.ACTIVE_SET_ID,
                                                     ActiveSetSub.SET_ID)])})


# ---------------------------------------------------------------------- planning
def check_identity(target: Mapping[Key, Any], current: Mapping[Key, Any]) -> None:
    """The backup was taken from a drive like this one (device, product, plant, structure).

    Raises
    ------
    ConfigError
        Naming the first entry that differs.
    """
    for k in IDENTITY:
        if k in target and k in current and target[k] != current[k]:
            raise ConfigError(f"the backup was taken from a drive with {_key_name(k)} = "
                              f"{target[k]!r}; this drive has {current[k]!r}: nothing "
                              "written")


def _pdo_writes(target: Mapping[Key, Any], current: Mapping[Key, Any]) -> list[Write]:
    out: list[Write] = []
    for comm_base, map_base in ((Index.RPDO_COMMUNICATION, Index.RPDO_MAPPING),
                                (Index.TPDO_COMMUNICATION, Index.TPDO_MAPPING)):
        for n in range(PDO_COUNT):
            ci, mi = comm_base + n, map_base + n
            keys = [k for k in target if k[0] in (ci, mi)]
            if all(target[k] == current.get(k) for k in keys):
                continue
            cob_key = (ci, PdoComm.COB_ID)
            cob_now = written = int(current[cob_key])
            if not cob_now & CobId.INVALID:
                written = cob_now | CobId.INVALID
                out.append((cob_key, written))                              # invalidate
            for k in sorted(keys):
                if k[0] == ci and k != cob_key and target[k] != current.get(k):
                    out.append((k, target[k]))                            # comm params
            count = int(target.get((mi, 0), 0))
            out.append(((mi, 0), 0))                                       # clear
            for i in range(1, 9):
                if (mi, i) in target and target[(mi, i)] != current.get((mi, i)):
                    out.append(((mi, i), target[(mi, i)]))                 # map
            out.append(((mi, 0), count))                                   # count
            cob = int(target.get(cob_key, cob_now))
            if cob | CobId.INVALID != written:
                written = cob | CobId.INVALID
                out.append((cob_key, written))                             # new id, invalid
            if cob != written:
                out.append((cob_key, cob))                                 # validate
    return out


def restore_plan(target: Mapping[Key, Any], current: Mapping[Key, Any]) -> list[Write]:
    """The SDO writes that bring ``current`` to ``target`` in a valid order (pure; the
    controller set is not part of it, see :func:`restore`)."""
    found = (OD.entry(*k) for k in sorted(target))
    entries = writable_config(e for e in found if e is not None)
    differ = [e for e in entries if target[(e.index, e.subindex)]
              != current.get((e.index, e.subindex))]
    comm = [e for e in differ if e.index < Index.RPDO_COMMUNICATION]
    plant = [e for e in differ if e.index == Index.PLANT_PARAMETERS and e.subindex > 0]
    app = [e for e in differ if e.index >= 0x2000 and e.index != Index.PLANT_PARAMETERS]
    out: list[Write] = []
    keys = {(e.index, e.subindex) for e in comm}
    cycle, overflow = (Index.COMMUNICATION_CYCLE, 0), (Index.SYNC_OVERFLOW, 0)
    if overflow in keys and int(current.get(cycle, 0)) != 0:
        out.append((cycle, 0))             # CiA 301: the counter changes with 0x1006 = 0
        keys.add(cycle)
    for k in sorted(keys, key=lambda k: (k == cycle, k)):
        out.append((k, target.get(k, 0)))
    out += [((e.index, e.subindex), target[(e.index, e.subindex)]) for e in plant + app]
    out += _pdo_writes(target, current)
    return out


# ---------------------------------------------------------------------- restore
def restore(client: Any, target: Mapping[Key, Any], store: bool = False,
            progress: Progress | None = None) -> RestoreReport:
    """Write the backup ``target`` to the drive, re-commit its set, read back, compare.

    Raises
    ------
    ConfigError
        The backup is of another kind of drive, or its set does not match its CRC.
    ProtocolError
        The drive is operation enabled, or refused a write (the entry is named).
    """
    say = progress or (lambda step, msg: None)
    t0 = time.monotonic()
    report = RestoreReport(client.node_id, len(target))
    ps = active_set_of(target)
    current = read_values(client, [e for k in IDENTITY if (e := OD.entry(*k)) is not None])
    check_identity(target, current)
    state = client.state402()
    if state in (State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE):
        raise ProtocolError(f"drive {client.node_id} is {state.name.replace('_', ' ')}: "
                            "disable it before a restore (nothing written)")
    current.update(backup(client))
    plan = restore_plan(target, current)
    say("restore", f"{len(plan)} writes")
    for k, value in plan:
        try:
            client.write(k[0], k[1], value)
        except SdoAbortError as err:
            raise ProtocolError(f"restore stopped at {_key_name(k)} = {value!r}: SDO abort "
                                f"0x{err.code:08X} ({err.label}); {len(report.written)} of "
                                f"{len(plan)} writes done, the store is untouched") from err
        report.written.append(_key_name(k))
    if ps is not None:
        now = client.active_set()
        want_id = max(1, int(ps.provenance["set_id"]))
        if (now.crc32, now.set_id) != (ps.crc32(), int(ps.provenance["set_id"])):
            say("restore", f"controller set id {want_id} CRC {ps.crc_text}")
            client.apply_set(want_id, ps.values)
            report.set_committed = True
    if store:
        client.store()
        report.stored = True
    after = backup(client)
    for k in sorted(set(target) | {k for k in after if k in ACTIVE_SET_KEYS}):
        if k in target and target[k] != after.get(k):
            report.differences.append(Difference(k[0], k[1], _key_name(k), target[k],
                                                 after.get(k)))
    report.wall_s = time.monotonic() - t0
    return report


# ---------------------------------------------------------------------- DCF files
def read_dcf(text: str, node_id: int | None = None, od: Any = OD
             ) -> dict[Key, Any]:
    """The ``ParameterValue`` entries of a DCF, parsed by canopen's ``import_od``.

    Parameters
    ----------
    node_id : int, optional
        The node the DCF is restored to (``$NODEID``); default its
        ``[DeviceComissioning] NodeID``.

    Raises
    ------
    ConfigError
        Not a DCF canopen can read, or an object this drive does not have.
    """
    import canopen

    src = io.StringIO(text)
    src.name = "restore.dcf"           # import_od picks the format by the name's suffix
    try:
        cod = canopen.import_od(src, node_id)
    except Exception as err:  # noqa: BLE001 - configparser / canopen raise several types
        raise ConfigError(f"not a readable DCF: {type(err).__name__}: {err}") from err
    out: dict[Key, Any] = {}
    for obj in cod.values():
        members = [obj] if isinstance(obj, canopen.objectdictionary.ODVariable) \
            else list(obj.values())
        for var in members:
            if getattr(var, "value", None) is None:
                continue
            e = od.entry(var.index, var.subindex)
            if e is None:
                raise ConfigError(f"the DCF configures 0x{var.index:04X}:{var.subindex}, "
                                  "which this drive does not have")
            v: Any = var.value
            if e.data_type in (DataType.REAL32, DataType.REAL64):
                v = float(v)
            out[(var.index, var.subindex)] = v
    return out


def dcf_node_id(text: str) -> int | None:
    """``[DeviceComissioning] NodeID`` of a DCF (None when absent)."""
    import configparser

    cp = configparser.RawConfigParser()
    try:
        cp.read_string(text)
        return int(cp.get("DeviceComissioning", "NodeID"), 0)
    except (configparser.Error, ValueError):
        return None
