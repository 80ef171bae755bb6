"""``drive-emulator``: emulated CiA 402 drives on a CAN bus.

::

    drive-emulator --node 5 --plant lens                      # udp_multicast default
    drive-emulator --node 5:lens --node 6:arm:exact --mode realtime --cycle 1ms
    drive-emulator --node 5 --interface virtual --channel test
    drive-emulator --config drives.json                       # nodes listed in a file
    drive-emulator --node 5:lens --noise-std 0.005 --encoder-resolution 0.01   # real sensor

Precedence: command-line flags over the config file over the built-in defaults. The
config file is JSON::

    {"interface": "udp_multicast", "channel": "239.74.163.12", "port": 43114,
     "mode": "lockstep", "cycle": "1ms",
     "nodes": [{"id": 5, "plant": "lens", "store": "n5.json",
                "params": {"Kpz": ..., ...}}]}

The process prints one JSON line ``{"event": "ready", ...}`` on stdout when the nodes
are on the bus, serves until SIGINT/SIGTERM, closes the bus and exits 0.
Exit codes: 0 clean stop, 2 bad configuration, 1 runtime failure.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import signal
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner, open_bus
from protocol.bus import INTERFACES, BusConfig
from drive_emulator.node.store import FileStore, MemoryStore
from drive_emulator.plants.discrete import plant_model
from drive_emulator.sim.drive import DriveConfig
from protocol.errors import ConfigError, ServotwinError
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT

_UNIT_SCALE = {"um": 100.0, "mm": 1.0e5, "m": 1.0e8, "rad": 1.0e5}


def parse_duration(text: str | float) -> float:
    """'1ms', '250us', '0.002s', '0.001' -> seconds."""
    if isinstance(text, (int, float)):
        v = float(text)
    else:
        m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*(s|ms|us)?\s*", str(text))
        if not m:
            raise ConfigError(f"cycle (={text!r}) must look like 1ms, 250us or 0.001s")
        v = float(m.group(1)) * {"s": 1.0, "ms": 1e-3, "us": 1e-6, None: 1.0}[m.group(2)]
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(f"cycle (={text!r}) must be > 0")
    return v


@dataclass(frozen=True)
class NodeSpec:
    node_id: int
    plant: str = "lens"
    variant: str | None = None
    structure: str = "lpp"
    store: str | None = None
    params: Mapping[str, float] | None = None
    increments_per_unit: float | None = None
    minor_pd: bool = False
    noise_std: float = 0.0                  # feedback noise [output unit]
    encoder_resolution: float | None = None  # feedback quantisation step [output unit]
    torque_limit: float | None = None       # |command| limit [plant input unit]
    seed: int = 0                           # noise generator seed


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything the process needs, built once at the edge (argv + file)."""

    bus: BusConfig
    nodes: tuple[NodeSpec, ...]
    realtime: bool = False
    cycle: float | None = None     # None: 1 ms, or one servo sample when Ts is longer


def _node_arg(text: str, default_plant: str, default_variant: str | None) -> NodeSpec:
    parts = text.split(":")
    try:
        nid = int(parts[0], 0)
    except ValueError as err:
        raise ConfigError(f"--node (={text!r}) must be ID[:PLANT[:VARIANT]]") from err
    plant = parts[1] if len(parts) > 1 and parts[1] else default_plant
    variant = parts[2] if len(parts) > 2 and parts[2] else (
        default_variant if len(parts) < 2 else None)
    return NodeSpec(nid, plant, variant)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="drive-emulator", description=__doc__.split("\n")[0])
    p.add_argument("--node", action="append", default=None, metavar="ID[:PLANT[:VARIANT]]",
                   help="node id (1-127), optionally with its plant; repeat for more drives")
    p.add_argument("--plant", default=None, help="plant for nodes without one (lens)")
    p.add_argument("--variant", default=None, help="catalog variant for --plant")
    p.add_argument("--structure", default=None, help="controller structure (lpp, pid)")
    p.add_argument("--interface", choices=INTERFACES, default=None)
    p.add_argument("--channel", default=None,
                   help=f"multicast group / virtual channel / netdev ({DEFAULT_UDP_GROUP})")
    p.add_argument("--port", type=int, default=None, help=f"UDP port ({DEFAULT_UDP_PORT})")
    p.add_argument("--bitrate", type=int, default=None)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--cycle", default=None,
                   help="communication cycle (default 1ms, or Ts when the plant's is longer)")
    p.add_argument("--minor-pd", action="store_true", default=None,
                   help="run the paddle's minor PD loop inside the drive")
    p.add_argument("--store", default=None,
                   help="store file for 0x1010 (with several nodes: '{node}' in the name, "
                        "else .nodeID is added)")
    p.add_argument("--params", default=None, help="JSON file: initial controller set")
    p.add_argument("--increments-per-unit", type=float, default=None)
    p.add_argument("--noise-std", type=float, default=None,
                   help="gaussian feedback noise [output unit] (default 0)")
    p.add_argument("--encoder-resolution", type=float, default=None,
                   help="feedback quantisation step [output unit] (default none)")
    p.add_argument("--torque-limit", type=float, default=None,
                   help="|torque command| limit [plant input unit] (default none)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default 0)")
    p.add_argument("--config", default=None, help="JSON config file (see module doc)")
    return p


def _load_json(path: str, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"{what} {path!r} cannot be read: {err}") from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"{what} {path!r} is not valid JSON: {err}") from err


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """Build the frozen config: flags > config file > defaults."""
    file: dict[str, Any] = {}
    if args.config:
        file = _load_json(args.config, "config file")
        if not isinstance(file, dict):
            raise ConfigError("the config file must hold a JSON object")
        unknown = set(file) - {"interface", "channel", "port", "bitrate", "mode", "cycle",
                               "nodes", "plant", "variant", "structure", "store", "params",
                               "increments_per_unit", "minor_pd", "noise_std",
                               "encoder_resolution", "torque_limit", "seed"}
        if unknown:
            raise ConfigError(f"unknown config key(s) {sorted(unknown)}")

    def pick(flag: Any, key: str, default: Any) -> Any:
        return flag if flag is not None else file.get(key, default)

    interface = pick(args.interface, "interface", "udp_multicast")
    default_channel = DEFAULT_UDP_GROUP if interface == "udp_multicast" else \
        "vcan0" if interface == "socketcan" else "servotwin"
    bus = BusConfig(interface=interface, channel=pick(args.channel, "channel", default_channel),
                    port=int(pick(args.port, "port", DEFAULT_UDP_PORT)),
                    bitrate=pick(args.bitrate, "bitrate", None))
    plant = pick(args.plant, "plant", "lens")
    variant = pick(args.variant, "variant", None)
    structure = pick(args.structure, "structure", "lpp")
    params_file = pick(args.params, "params", None)
    params = _load_json(params_file, "params file") if isinstance(params_file, str) \
        else params_file
    if params is not None and not isinstance(params, dict):
        raise ConfigError("the controller parameters must be a JSON object name -> value")
    minor_pd = bool(pick(args.minor_pd, "minor_pd", False))
    # measurement and actuator options: flag > file (top level or per node) > default
    meas = {"noise_std": pick(args.noise_std, "noise_std", 0.0),
            "encoder_resolution": pick(args.encoder_resolution, "encoder_resolution", None),
            "torque_limit": pick(args.torque_limit, "torque_limit", None),
            "seed": pick(args.seed, "seed", 0)}
    flags = {"noise_std": args.noise_std, "encoder_resolution": args.encoder_resolution,
             "torque_limit": args.torque_limit, "seed": args.seed}
    specs: list[NodeSpec] = []
    if args.node:
        for text in args.node:
            s = _node_arg(text, plant, variant)
            specs.append(NodeSpec(s.node_id, s.plant, s.variant, structure, None, params,
                                  args.increments_per_unit, minor_pd, **meas))
    else:
        for i, nd in enumerate(file.get("nodes", [])):
            if not isinstance(nd, dict) or "id" not in nd:
                raise ConfigError(f"nodes[{i}] must be an object with an 'id'")
            node_meas = {k: v if flags[k] is not None else nd.get(k, v)
                         for k, v in meas.items()}
            specs.append(NodeSpec(int(nd["id"]), nd.get("plant", plant),
                                  nd.get("variant", variant), nd.get("structure", structure),
                                  nd.get("store"), nd.get("params", params),
                                  nd.get("increments_per_unit", args.increments_per_unit),
                                  bool(nd.get("minor_pd", minor_pd)), **node_meas))
    if not specs:
        raise ConfigError("no drive: give --node ID (or nodes in --config)")
    store = pick(args.store, "store", None)
    if store:
        specs = [s if s.store else replace(s, store=_store_path(store, s.node_id, len(specs)))
                 for s in specs]
    mode = pick(args.mode, "mode", "lockstep")
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"mode (={mode!r}) must be lockstep or realtime")
    cycle = pick(args.cycle, "cycle", None)
    return EmulatorConfig(bus=bus, nodes=tuple(specs), realtime=mode == "realtime",
                          cycle=None if cycle is None else parse_duration(cycle))


def _store_path(template: str, node_id: int, n: int) -> str:
    if "{node}" in template:
        return template.format(node=node_id)
    if n == 1:
        return template
    p = Path(template)
    return str(p.with_name(f"{p.stem}.node{node_id}{p.suffix}"))


def build_node(spec: NodeSpec, cycle: float | None, realtime: bool) -> DriveNode:
    """One :class:`DriveNode` with its ServoDrive factory and store."""
    model = plant_model(spec.plant, spec.variant)
    if cycle is None:
        cycle = max(1e-3, model.Ts)
    k = cycle / model.Ts
    if abs(k - round(k)) > 1e-6 * k or round(k) < 1:
        raise ConfigError(f"cycle (={cycle:g} s) must be a whole multiple of the plant's "
                          f"Ts (={model.Ts:g} s)")
    inc = spec.increments_per_unit or _UNIT_SCALE.get(model.output_units[0], 1000.0)
    cfg = DriveConfig(plant=spec.plant, variant=spec.variant, structure=spec.structure,
                      params=dict(spec.params) if spec.params else None,
                      cycle_ratio=int(round(k)), minor_pd=spec.minor_pd,
                      noise_std=spec.noise_std, encoder_resolution=spec.encoder_resolution,
                      torque_limit=spec.torque_limit, seed=spec.seed)
    store = FileStore(spec.store) if spec.store else MemoryStore()
    return DriveNode(NodeConfig(spec.node_id, increments_per_unit=inc, realtime=realtime),
                     servo_drive_factory(cfg), store)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        nodes = [build_node(s, cfg.cycle, cfg.realtime) for s in cfg.nodes]
    except ServotwinError as err:
        print(f"drive-emulator: error: {err}", file=sys.stderr)
        return 2
    try:
        bus = open_bus(cfg.bus)
    except Exception as err:  # python-can raises several types here
        print(f"drive-emulator: error: cannot open {cfg.bus.interface} "
              f"{cfg.bus.channel!r}: {err}", file=sys.stderr)
        return 2
    runner = NodeRunner(bus, nodes, realtime=cfg.realtime, echoes=cfg.bus.echoes)

    def _stop(signum: int, frame: Any) -> None:
        runner._stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        runner.start()
        print(json.dumps({"event": "ready", "interface": cfg.bus.interface,
                          "channel": cfg.bus.channel, "port": cfg.bus.port,
                          "mode": "realtime" if cfg.realtime else "lockstep",
                          "nodes": [{"id": n.node_id, "plant": s.plant,
                                     "cycle_ratio": n.drive.cycle_ratio,
                                     "store": s.store} for n, s in zip(nodes, cfg.nodes)]}),
              flush=True)
        runner.run()
    except KeyboardInterrupt:
        pass
    except Exception as err:
        print(f"drive-emulator: error: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bus.shutdown()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
