"""``tuner write`` / ``tuner read``: a controller set (``servotwin.params/1``) to a drive
and back.

::

    tuner write --node 5 set.json [--store] [--set-id N] [--json]
    tuner read  --node 5 [-o set.json] [--json]

``write`` checks the set's structure against the drive's (0x2010:8), writes it staged
(0x2106, one transfer), reads it back byte for byte, commits it (0x2102) and checks the
active set's id and CRC-32 (0x2103); ``--store`` then saves (0x1010). A set the drive
refuses (out of range, unstable on its declared model) is one line with the drive's
abort code, exit 2; the previous set stays active. ``read`` writes the active set as a
``servotwin.params/1`` document (stdout, or ``-o FILE``). Exit 0 done, 1 a failure on
the bus, 2 bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError, ProtocolError, SdoAbortError, ServotwinTimeoutError
from protocol.paramset import ParamSet, Structure, crc_text
from tuner.commands._common import drive_client, emit, failure_exit, utc_now
from tuner.commands.commission import add_bus_arguments


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    w = subparsers.add_parser("write", help="write a servotwin.params/1 set to a drive "
                                            "(staged, read back, committed, checked)")
    w.add_argument("file", type=Path, help="servotwin.params/1 file (or a tuner design "
                                           "--json result holding one under 'params')")
    w.add_argument("--node", type=int, required=True, help="node id (1-127)")
    w.add_argument("--store", action="store_true", help="save (0x1010) after the commit")
    w.add_argument("--set-id", type=int, default=None,
                   help="id of the new set (default: the active id + 1)")
    add_bus_arguments(w)
    w.add_argument("--json", action="store_true", help="print the result as JSON")
    w.set_defaults(func=run_write)
    r = subparsers.add_parser("read", help="read a drive's active controller set as "
                                           "servotwin.params/1")
    r.add_argument("--node", type=int, required=True, help="node id (1-127)")
    r.add_argument("-o", "--output", type=Path, default=None,
                   help="write the set here (default: stdout)")
    add_bus_arguments(r)
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    r.set_defaults(func=run_read)


def load_set(path: Path) -> ParamSet:
    """The set in ``path`` (ConfigError naming the file and the field)."""
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"set file {str(path)!r} cannot be read: {err.strerror or err}") \
            from err
    try:
        return ParamSet.from_document(json.loads(text))
    except json.JSONDecodeError as err:
        raise ConfigError(f"set file {str(path)!r} is not valid JSON: {err}") from err
    except ConfigError as err:
        raise type(err)(f"set file {str(path)!r}: {err}") from err


def write_set(client: Any, ps: ParamSet, set_id: int | None = None, store: bool = False
              ) -> dict[str, Any]:
    """Write, read back, commit and check ``ps``; the result record.

    Raises
    ------
    ConfigError
        The drive runs another structure (nothing written).
    SdoAbortError
        The drive refused the set; the previous set is active.
    ProtocolError
        The read-back or the committed id / CRC differ.
    """
    t0 = time.monotonic()
    loop = client.loop_config()
    if loop.structure != ps.structure.label:
        raise ConfigError(f"the set is a {ps.structure.label!r} set; drive {client.node_id} "
                          f"runs {loop.structure!r} (0x2010:8): nothing written")
    if tuple(loop.param_names) != ps.names:
        raise ProtocolError(f"drive {client.node_id} names its {loop.structure} parameters "
                            f"{list(loop.param_names)} (0x2101), expected {list(ps.names)}")
    prev = client.active_set()
    sid = prev.set_id + 1 if set_id is None else set_id
    if not 1 <= sid <= 0xFFFFFFFF:
        raise ConfigError(f"--set-id (={sid}) must be in [1, 4294967295]")
    client.write_staged(ps.values)
    try:
        active = client.commit(sid, ps.values)
    except SdoAbortError as err:
        now = client.active_set()
        err.args = (f"{err}; the previous set (id {now.set_id} CRC "
                    f"{crc_text(now.crc32)}) stays active",)
        raise
    if store:
        client.store()
    return {"schema": "servotwin.write-result/1", "node_id": client.node_id,
            "set_id": active.set_id, "crc32": ps.crc_text, "structure": ps.structure.label,
            "previous": {"set_id": prev.set_id,
                         "crc32": crc_text(prev.crc32) if prev.values else None},
            "stored": store, "wall_s": time.monotonic() - t0, "params": ps.to_dict()}


def read_set(client: Any) -> ParamSet:
    """The drive's active set, with provenance (drive, set id, plant, time read).

    Raises
    ------
    ProtocolError
        No active set, or values that do not match the drive's CRC-32.
    """
    loop = client.loop_config()
    active = client.active_set()
    if active.empty:
        raise ProtocolError(f"drive {client.node_id} has no active controller set "
                            "(0x2103:3 = 0): commit one first (tuner write)")
    ps = ParamSet(Structure.from_name(loop.structure), active.values,
                  {"method": "read", "drive": client.node_id, "set_id": active.set_id,
                   "plant": client.plant_name(), "created": utc_now()})
    if ps.crc32() != active.crc32:
        raise ProtocolError(f"drive {client.node_id}: the values read back have CRC "
                            f"{ps.crc_text}, 0x2103:2 says {crc_text(active.crc32)}")
    return ps


def _human_write(r: dict[str, Any]) -> str:
    prev = r["previous"]
    return (f"drive {r['node_id']}: {r['structure']} set id {r['set_id']} CRC {r['crc32']} "
            f"active{' and stored' if r['stored'] else ''} (was id {prev['set_id']} CRC "
            f"{prev['crc32']}), {r['wall_s'] * 1e3:.0f} ms")


def run_write(args: argparse.Namespace) -> int:
    ps = load_set(args.file)
    try:
        with drive_client(args) as client:
            r = write_set(client, ps, args.set_id, args.store)
    except (ProtocolError, ServotwinTimeoutError) as err:
        return failure_exit(err)
    emit(r, args.json, _human_write)
    return 0


def run_read(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    try:
        with drive_client(args) as client:
            ps = read_set(client)
    except (ProtocolError, ServotwinTimeoutError) as err:
        return failure_exit(err)
    wall = time.monotonic() - t0
    if args.output is None:
        sys.stdout.write(ps.to_json(indent=None if args.json else 1) + "\n")
        return 0
    try:
        args.output.write_text(ps.to_json() + "\n")
    except OSError as err:
        raise ConfigError(f"-o {str(args.output)!r} cannot be written: "
                          f"{err.strerror or err}") from err
    r = {"node_id": args.node, "file": str(args.output), "wall_s": wall,
         "params": ps.to_dict()}
    emit(r, args.json, lambda r: (
        f"drive {r['node_id']}: {r['params']['structure']} set id "
        f"{r['params']['provenance']['set_id']} CRC {r['params']['crc32']} written to "
        f"{r['file']}"))
    return 0
