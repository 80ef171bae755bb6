"""``tuner backup`` / ``tuner restore``: a drive's whole configuration as a CiA 306 DCF.

::

    tuner backup  --node 5 -o drive5.dcf [--json]
    tuner restore drive5.dcf --node 5 [--store] [--json]

The DCF (:mod:`protocol.dcf`) holds the communication parameters, the PDO
communication and mapping parameters, the heartbeat, the CiA 402 profile objects, the
recorder and excitation settings, the plant parameters and the active controller set,
as ``ParameterValue`` entries of the drive's EDS; canopen's ``import_od`` reads it.
``restore`` writes it back in a valid order (:mod:`tuner.master.configuration`),
re-commits the set, reads every value back and reports the differences (exit 1 when
there are any). Node-relative COB-IDs follow ``--node``, so a DCF restores onto another
node id. Exit 0 done, 1 a failure on the bus or a difference, 2 bad input.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError, ProtocolError, ServotwinTimeoutError
from tuner.commands._common import drive_client, emit, failure_exit, utc_now
from tuner.commands.commission import add_bus_arguments


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    b = subparsers.add_parser("backup", help="read a drive's whole configuration into a "
                                             "CiA 306 DCF")
    b.add_argument("--node", type=int, required=True, help="node id (1-127)")
    b.add_argument("-o", "--output", type=Path, required=True, help="DCF file to write")
    add_bus_arguments(b)
    b.add_argument("--json", action="store_true", help="print the result as JSON")
    b.set_defaults(func=run_backup)
    r = subparsers.add_parser("restore", help="write a DCF back to a drive, re-commit its "
                                              "set, read back and compare")
    r.add_argument("file", type=Path, help="DCF written by tuner backup")
    r.add_argument("--node", type=int, required=True, help="node id (1-127)")
    r.add_argument("--store", action="store_true", help="save (0x1010) when restored")
    add_bus_arguments(r)
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    r.set_defaults(func=run_restore)


def run_backup(args: argparse.Namespace) -> int:
    from protocol.dcf import generate_dcf
    from tuner.master.configuration import active_set_of, backup

    t0 = time.monotonic()
    try:
        with drive_client(args) as client:
            values = backup(client)
    except (ProtocolError, ServotwinTimeoutError) as err:
        return failure_exit(err)
    wall = time.monotonic() - t0
    text = generate_dcf(values, args.node, file_name=args.output.name, created=utc_now())
    try:
        args.output.write_text(text)
    except OSError as err:
        raise ConfigError(f"-o {str(args.output)!r} cannot be written: "
                          f"{err.strerror or err}") from err
    ps = active_set_of(values)
    r = {"schema": "servotwin.backup-result/1", "node_id": args.node,
         "file": str(args.output), "objects": len(values), "wall_s": wall,
         "set": None if ps is None else {"structure": ps.structure.label,
                                         "set_id": ps.provenance["set_id"],
                                         "crc32": ps.crc_text}}
    emit(r, args.json, lambda r: (
        f"drive {r['node_id']}: {r['objects']} objects written to {r['file']} "
        f"({r['wall_s'] * 1e3:.0f} ms)" + (
            f"; {r['set']['structure']} set id {r['set']['set_id']} CRC {r['set']['crc32']}"
            if r["set"] else "; no controller set")))
    return 0


def _human_restore(r: dict[str, Any]) -> str:
    lines = [f"drive {r['node_id']}: {r['objects']} objects, {r['writes']} writes"
             f"{', set re-committed' if r['set_committed'] else ''}"
             f"{', stored' if r['stored'] else ''}, {len(r['differences'])} differences "
             f"({r['wall_s'] * 1e3:.0f} ms)"]
    lines += [f"  {d['object']} {d['name']}: backup {d['expected']!r}, drive {d['actual']!r}"
              for d in r["differences"]]
    return "\n".join(lines)


def run_restore(args: argparse.Namespace) -> int:
    from tuner.master.configuration import read_dcf
    from tuner.master.configuration import restore

    try:
        text = args.file.read_text()
    except OSError as err:
        raise ConfigError(f"DCF {str(args.file)!r} cannot be read: {err.strerror or err}") \
            from err
    try:
        target = read_dcf(text, args.node)
    except ConfigError as err:
        raise type(err)(f"DCF {str(args.file)!r}: {err}") from err
    if not target:
        raise ConfigError(f"DCF {str(args.file)!r} has no ParameterValue entries: not a "
                          "backup")
    try:
        with drive_client(args) as client:
            report = restore(client, target, store=args.store)
    except (ProtocolError, ServotwinTimeoutError) as err:
        return failure_exit(err)
    r = report.to_dict()
    emit(r, args.json, _human_restore)
    return 0 if report.ok else 1
