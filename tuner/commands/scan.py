"""``tuner scan``: list every drive on the bus (identity, plant, structure, active set)
and the bus load their configurations put on it together."""
from __future__ import annotations

import argparse
from dataclasses import asdict
from typing import Any

from tuner.commands._common import emit
from tuner.commands.commission import add_bus_arguments, bus_from_args


def register(subparsers: Any, group: str) -> None:
    if group != "top":
        return
    p = subparsers.add_parser("scan", help="list the CANopen drives on the bus")
    add_bus_arguments(p)
    p.add_argument("--listen", type=float, default=0.5,
                   help="seconds to collect answers (default 0.5)")
    p.add_argument("--json", action="store_true", help="JSON output")
    p.set_defaults(func=run)


def human(r: dict[str, Any]) -> str:
    if not r["nodes"]:
        return f"no node answered on {r['bus']}"
    lines = [f"{len(r['nodes'])} node(s) on {r['bus']}:"]
    for n in r["nodes"]:
        ident = n["identity"]
        if ident is None:
            lines.append(f"  node {n['node_id']:3d}: no identity ({n['error']})")
            continue
        kind = "CiA 402 servo drive" if n["servo_drive"] else \
            f"device type 0x{ident['device_type']:08X}"
        extra = ""
        if n["servo_drive"] and not n["error"]:
            extra = (f", plant {n['plant']}, structure {n['structure']}, active set id "
                     f"{n['set_id']} CRC 0x{n['crc32']:08X} ({n['n_params']} parameters)")
        lines.append(f"  node {n['node_id']:3d}: {ident['device_name']} ({kind}), vendor "
                     f"0x{ident['vendor_id']:08X}, product 0x{ident['product_code']:08X}, "
                     f"serial {ident['serial']}{extra}")
    load = r.get("bus_load")
    if load:
        verdict = "fits" if load["fits"] else "does NOT fit"
        lines.append(f"bus load of {load['drives']} drive(s): {load['bits_per_s']} bit/s of "
                     f"{load['bitrate']} ({load['load_pct']:.1f} %, worst-case stuffing, "
                     f"SYNC once): {verdict}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from tuner.master.bus import close_network, open_network
    from tuner.master.scan import bus_load, scan

    cfg = bus_from_args(args)
    net = open_network(cfg)
    try:
        entries = scan(net, listen_s=args.listen)
    finally:
        close_network(net)
    load = bus_load(entries)
    emit({"bus": f"{cfg.interface} {cfg.channel}" + (f":{cfg.port}" if
                                                     cfg.interface == "udp_multicast" else ""),
          "nodes": [asdict(e) for e in entries],
          "bus_load": asdict(load) if load is not None else None}, args.json, human)
    return 0
