"""``drive-emulator``: emulated CiA 402 drives on a CAN bus.

::

    drive-emulator --node 5 --plant lens                      # udp_multicast default
    drive-emulator --node 5:lens --node 6:arm:exact --mode realtime --cycle 1ms
    drive-emulator --node 5 --interface virtual --channel test
    drive-emulator --config drives.json                       # nodes listed in a file
    drive-emulator --node 5:lens --noise-std 0.005 --encoder-resolution 0.01   # real sensor
    drive-emulator --node 5:axis.json --params set.json       # your own plant and set
    drive-emulator --node 5:axis.json --perturb gain=1.2,freq=0.9,damping=0.5,delay=+1
    drive-emulator --node 5:axis.json --true-plant axis-measured.json

A plant is a catalog name (``lens``, ``arm:exact``, ``paddle:P2``, ...) or a
``servotwin.plant/1`` JSON file (transfer function or state space, order <= 12, with Ts,
delay and units): the model the drive declares in 0x2002. The simulated (true) plant is
the declared one unless ``--true-plant FILE`` (another model) or ``--perturb`` (factors
on the declared one, :mod:`drive_emulator.plants.perturb`) says otherwise: a model error
the drive does not declare. ``--params`` takes a ``servotwin.params/1`` set (or the
``tuner design ... --json`` output that carries one under ``params``); its structure is
the drive's unless ``--structure`` names the same one.
    drive-emulator --node 5 --node 6 --enforce-bitrate --bitrate 500000   # a real bus's limit
    drive-emulator --node 5:lens --loss 0.05      # 5 % of the frames lost each way
    drive-emulator --node 6:arm-onemass --limit-switches=-0.5,0.8 --index-pulse 0.1,0.3

The axis switches (``--limit-switches NEG,POS``, ``--index-pulse POS[,PERIOD]``, or the
keys ``limit_switches: [neg, pos]`` and ``index_pulse: pos`` / ``[pos, period]`` of a
config file, per node or for all) are positions of the plant's output [its unit]: what
homing (mode 6) looks for, shown in 0x60FD. A negative first value needs the ``=`` form
(``--limit-switches=-0.5,0.8``), else argparse takes it for an option.

Precedence: command-line flags over the config file over the built-in defaults. The
config file is JSON::

    {"interface": "udp_multicast", "channel": "239.74.163.12", "port": 43114,
     "mode": "lockstep", "cycle": "1ms",
     "nodes": [{"id": 5, "plant": "lens", "store": "n5.json", "params": "lens-set.json"},
               {"id": 8, "plant": "axis.json", "perturb": "gain=1.2,delay=+1",
                "params": {"schema": "servotwin.params/1", "structure": "pid",
                           "values": {"Kp": ..., ...}}}]}

Relative file names of plant, true_plant and params in a config file are relative to
the config file's folder.

The process prints one JSON line ``{"event": "ready", ...}`` on stdout when the nodes
are on the bus, serves until SIGINT/SIGTERM, closes the bus and exits 0. Each node in
it has its ``store`` status (``none``, ``loaded``, or ``corrupt: <why>; defaults used``
-- then also a line on stderr, EMCY 0x6310 on the bus, and the file kept aside as
``<store>.corrupt``), its ``store_file`` and the ``bus_load`` [%] its configuration puts
on a bus of ``--bitrate`` (default 1 Mbit/s; 0x2400:8-11). ``--enforce-bitrate`` spaces
the frames of the process so that the emulated bus never carries more than that.
``--loss RATE`` loses that share of the frames the process sends and receives (seeded by
``--loss-seed``): a bad bus to rehearse commissioning on; the ready line names it.
Exit codes: 0 clean stop, 2 bad configuration (a bus that cannot be opened too), 1
runtime failure; ``--debug`` shows the traceback instead of the one-line error.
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
from protocol.bus import INTERFACES, BusConfig, FrameLoss
from protocol.busload import DEFAULT_BITRATE
from drive_emulator.node.store import FileStore, MemoryStore
from drive_emulator.plants.discrete import (PLANT_NAMES, check_emulatable, plant_from_json,
                                            plant_model)
from drive_emulator.plants.perturb import Perturbation
from drive_emulator.sim.drive import DriveConfig
from drive_emulator.sim.switches import AxisSwitches, parse_pair
from protocol.errors import ConfigError, ServotwinError, UnknownNameError, exit_status
from protocol.od import DEFAULT_UDP_GROUP, DEFAULT_UDP_PORT, Statistic
from protocol.catalog import get_model
from protocol.paramset import ParamSet
from protocol.plant import PlantModel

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
    if not math.isfinite(v) or v <= 0:        # the message names the text as given
        raise ConfigError(f"cycle (={text!r}) must be > 0")
    return v


@dataclass(frozen=True)
class NodeSpec:
    """One drive of the process.

    ``plant`` is the catalog name (or the label of ``model``); ``model`` the declared
    model read from a plant file; ``true_plant`` / ``perturb`` make the simulated plant
    differ from the declared one.
    """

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
    model: PlantModel | None = None         # declared model from a plant file
    true_plant: PlantModel | None = None    # simulated instead of the declared one
    perturb: Perturbation | None = None     # factors on the simulated plant
    switches: AxisSwitches = AxisSwitches()  # limit switches and index pulse of the axis


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything the process needs, built once at the edge (argv + file)."""

    bus: BusConfig
    nodes: tuple[NodeSpec, ...]
    realtime: bool = False
    cycle: float | None = None     # None: 1 ms, or one servo sample when Ts is longer
    bitrate: int = DEFAULT_BITRATE  # of the emulated bus [bit/s] (load model, spacing)
    enforce_bitrate: bool = False
    loss: float = 0.0               # share of frames lost each way (rehearsal)
    loss_seed: int = 0


def _is_catalog(name: str) -> bool:
    return name in PLANT_NAMES


def load_plant_file(path: str | Path, what: str = "plant file") -> PlantModel:
    """A ``servotwin.plant/1`` file the emulator can run (the file edge).

    Raises
    ------
    ConfigError
        Unreadable, not JSON, or a model the drive cannot run; the message names the
        file and the field.
    """
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"{what} {str(path)!r} cannot be read: {err.strerror or err}") \
            from err
    try:
        return check_emulatable(plant_from_json(text))
    except ConfigError as err:
        raise type(err)(f"{what} {str(path)!r}: {err}") from err


def _plant_arg(text: str, base: Path | None) -> tuple[str, PlantModel | None]:
    """A catalog name stays a name; anything else is a plant file (``base``: the folder
    relative names are taken from)."""
    if _is_catalog(text):
        return text, None
    path = Path(text)
    if not path.is_absolute() and base is not None:
        path = base / path
    if path.suffix.lower() != ".json" and not path.exists():
        raise UnknownNameError(f"unknown plant {text!r}; allowed: {list(PLANT_NAMES)} or a "
                               "servotwin.plant/1 file (.json)")
    model = load_plant_file(path)
    return str(text), model


def _node_arg(text: str, default_plant: str, default_variant: str | None,
              base: Path | None = None) -> NodeSpec:
    parts = text.split(":")
    try:
        nid = int(parts[0], 0)
    except ValueError as err:
        raise ConfigError(f"--node (={text!r}) must be ID[:PLANT[:VARIANT]] or "
                          "ID:PLANT_FILE.json") from err
    plant = parts[1] if len(parts) > 1 and parts[1] else default_plant
    variant = parts[2] if len(parts) > 2 and parts[2] else (
        default_variant if len(parts) < 2 else None)
    name, model = _plant_arg(plant, None if len(parts) > 1 and parts[1] else base)
    if model is not None and variant:
        raise ConfigError(f"--node (={text!r}): a variant applies to catalog plants, not "
                          f"to the plant file {plant!r}")
    return NodeSpec(nid, name, variant, model=model)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="drive-emulator", description=__doc__.split("\n")[0])
    p.add_argument("--node", action="append", default=None,
                   metavar="ID[:PLANT[:VARIANT]]",
                   help="node id (1-127), optionally with its plant (catalog name or a "
                        "servotwin.plant/1 file); repeat for more drives")
    p.add_argument("--plant", default=None,
                   help="plant for nodes without one: catalog name or plant file (lens)")
    p.add_argument("--variant", default=None, help="catalog variant for --plant")
    p.add_argument("--true-plant", default=None, metavar="FILE",
                   help="simulate this servotwin.plant/1 model instead of the declared one")
    p.add_argument("--perturb", default=None, metavar="SPEC",
                   help="simulate the declared plant perturbed: gain=G,freq=F,damping=D,"
                        "delay=+N (any subset)")
    p.add_argument("--structure", default=None,
                   help="controller structure (lpp, pid, sac; default: that of --params, "
                        "else lpp)")
    p.add_argument("--interface", choices=INTERFACES, default=None)
    p.add_argument("--channel", default=None,
                   help=f"multicast group / virtual channel / netdev ({DEFAULT_UDP_GROUP})")
    p.add_argument("--port", type=int, default=None, help=f"UDP port ({DEFAULT_UDP_PORT})")
    p.add_argument("--bitrate", type=int, default=None,
                   help=f"bus bitrate [bit/s] for the load model 0x2400 and "
                        f"--enforce-bitrate (default {DEFAULT_BITRATE})")
    p.add_argument("--enforce-bitrate", action="store_true", default=None,
                   help="space the frames so that the emulated bus never exceeds the "
                        "bitrate (arbitration order by CAN id)")
    p.add_argument("--loss", type=float, default=None, metavar="RATE",
                   help="lose this share of the frames sent and received, 0-0.5 "
                        "(rehearse a bad bus; default 0)")
    p.add_argument("--loss-seed", type=int, default=None,
                   help="seed of the lost frames (default 0: the same run loses the same)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--cycle", default=None,
                   help="communication cycle (default 1ms, or Ts when the plant's is longer)")
    p.add_argument("--minor-pd", action="store_true", default=None,
                   help="run the paddle's minor PD loop inside the drive")
    p.add_argument("--store", default=None,
                   help="store file for 0x1010 (with several nodes: '{node}' in the name, "
                        "else .nodeID is added)")
    p.add_argument("--params", default=None,
                   help="servotwin.params/1 file: the initial controller set")
    p.add_argument("--increments-per-unit", type=float, default=None)
    p.add_argument("--noise-std", type=float, default=None,
                   help="gaussian feedback noise [output unit] (default 0)")
    p.add_argument("--encoder-resolution", type=float, default=None,
                   help="feedback quantisation step [output unit] (default none)")
    p.add_argument("--torque-limit", type=float, default=None,
                   help="|torque command| limit [plant input unit] (default none)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default 0)")
    p.add_argument("--limit-switches", default=None, metavar="NEG,POS",
                   help="positions of the negative and positive limit switch [output "
                        "unit] (either may be empty: ',0.5'; a negative first one: "
                        "--limit-switches=-0.5,0.8)")
    p.add_argument("--index-pulse", default=None, metavar="POS[,PERIOD]",
                   help="position of the encoder index pulse [output unit], and its "
                        "period (one per revolution) if it repeats")
    p.add_argument("--config", default=None, help="JSON config file (see module doc)")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    return p


def _load_json(path: str | Path, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"{what} {str(path)!r} cannot be read: {err.strerror or err}") \
            from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"{what} {str(path)!r} is not valid JSON: {err}") from err


def _params_arg(value: Any, base: Path | None, where: str) -> ParamSet | None:
    """A params file name, or an inline servotwin.params/1 object (config file)."""
    if value is None:
        return None
    if isinstance(value, str):
        path = Path(value)
        if not path.is_absolute() and base is not None:
            path = base / path
        doc = _load_json(path, "params file")
        where = f"params file {value!r}"
    else:
        doc = value
    try:
        return ParamSet.from_document(doc)
    except ConfigError as err:
        raise type(err)(f"{where}: {err}") from err


def _true_plant_arg(value: Any, base: Path | None) -> PlantModel | None:
    if value is None:
        return None
    if not isinstance(value, str):
        raise ConfigError(f"true_plant (={value!r}) must be a servotwin.plant/1 file name")
    path = Path(value)
    if not path.is_absolute() and base is not None:
        path = base / path
    return load_plant_file(path, "true plant file")


def _perturb_arg(value: Any) -> Perturbation | None:
    if value is None:
        return None
    p = Perturbation.from_value(value)
    return None if p.is_identity else p


def _default_structure(s: NodeSpec) -> str:
    """The structure a plant is commissioned with when nothing names one: ``pid`` for an
    integrating plant (the 2DOF PID of the arm), else ``lpp`` (the lens structure)."""
    try:
        model = s.model if s.model is not None else get_model(s.plant, s.variant)
    except ServotwinError:
        return "lpp"
    den = [float(x) for x in model.tf(0)[1]]
    return "pid" if den and abs(den[-1]) <= 1e-12 * max(abs(x) for x in den) else "lpp"


def _structure(flag: Any, ps: ParamSet | None, where: str, default: str = "lpp") -> str:
    if flag is None:
        return ps.structure.label if ps is not None else default
    if ps is not None and ps.structure.label != flag:
        raise ConfigError(f"{where}: structure {flag!r} but the params set is a "
                          f"{ps.structure.label!r} set")
    return str(flag)


_FILE_KEYS = {"interface", "channel", "port", "bitrate", "enforce_bitrate", "loss",
              "loss_seed", "mode", "cycle",
              "nodes", "plant", "variant", "structure", "store", "params",
              "increments_per_unit", "minor_pd", "noise_std", "encoder_resolution",
              "torque_limit", "seed", "true_plant", "perturb", "limit_switches",
              "index_pulse"}
_NODE_KEYS = {"id", "plant", "variant", "structure", "store", "params",
              "increments_per_unit", "minor_pd", "noise_std", "encoder_resolution",
              "torque_limit", "seed", "true_plant", "perturb", "limit_switches",
              "index_pulse"}


def switches_arg(limits: Any, index: Any) -> AxisSwitches:
    """The axis switches from ``--limit-switches NEG,POS`` / ``--index-pulse POS[,PERIOD]``
    (or a config file's ``[neg, pos]`` / ``pos`` or ``[pos, period]``; null entries
    absent)."""
    neg = pos = ix = period = None
    if limits is not None:
        if isinstance(limits, str):
            neg, pos = parse_pair(limits, "limit switches")
        elif isinstance(limits, (list, tuple)) and len(limits) == 2:
            neg, pos = limits
        else:
            raise ConfigError(f"limit switches (={limits!r}) must be NEG,POS or [neg, pos]")
    if index is not None:
        if isinstance(index, str):
            ix, period = parse_pair(index if "," in index else index + ",", "index pulse")
        elif isinstance(index, (list, tuple)) and len(index) == 2:
            ix, period = index
        else:
            ix = index
    return AxisSwitches(negative=neg, positive=pos, index=ix, period=period)


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """Build the frozen config: flags > config file > defaults."""
    file: dict[str, Any] = {}
    base: Path | None = None
    if args.config:
        file = _load_json(args.config, "config file")
        if not isinstance(file, dict):
            raise ConfigError("the config file must hold a JSON object")
        unknown = set(file) - _FILE_KEYS
        if unknown:
            raise ConfigError(f"unknown config key(s) {sorted(unknown)}; allowed: "
                              f"{sorted(_FILE_KEYS)}")
        base = Path(args.config).resolve().parent

    def pick(flag: Any, key: str, default: Any) -> Any:
        return flag if flag is not None else file.get(key, default)

    def from_file(flag: Any) -> Path | None:       # relative names: the file's folder
        return None if flag is not None else base

    interface = pick(args.interface, "interface", "udp_multicast")
    default_channel = DEFAULT_UDP_GROUP if interface == "udp_multicast" else \
        "vcan0" if interface == "socketcan" else "servotwin"
    bus = BusConfig(interface=interface, channel=pick(args.channel, "channel", default_channel),
                    port=int(pick(args.port, "port", DEFAULT_UDP_PORT)),
                    bitrate=pick(args.bitrate, "bitrate", None))
    plant = pick(args.plant, "plant", "lens")
    plant_base = from_file(args.plant)
    variant = pick(args.variant, "variant", None)
    structure_flag = pick(args.structure, "structure", None)
    params = _params_arg(pick(args.params, "params", None), from_file(args.params),
                         "params")
    true_plant = _true_plant_arg(pick(args.true_plant, "true_plant", None),
                                 from_file(args.true_plant))
    perturb = _perturb_arg(pick(args.perturb, "perturb", None))
    minor_pd = bool(pick(args.minor_pd, "minor_pd", False))
    # measurement and actuator options: flag > file (top level or per node) > default
    meas = {"noise_std": pick(args.noise_std, "noise_std", 0.0),
            "encoder_resolution": pick(args.encoder_resolution, "encoder_resolution", None),
            "torque_limit": pick(args.torque_limit, "torque_limit", None),
            "seed": pick(args.seed, "seed", 0)}
    flags = {"noise_std": args.noise_std, "encoder_resolution": args.encoder_resolution,
             "torque_limit": args.torque_limit, "seed": args.seed}

    def spec(s: NodeSpec, nd: Mapping[str, Any], where: str) -> NodeSpec:
        ps = _params_arg(nd["params"], base, f"{where}.params") if "params" in nd \
            else params
        tp = _true_plant_arg(nd["true_plant"], base) if "true_plant" in nd else true_plant
        pt = _perturb_arg(nd["perturb"]) if "perturb" in nd else perturb
        if tp is not None and pt is not None:
            raise ConfigError(f"{where}: give true_plant or perturb, not both (perturb "
                              "applies to the declared model)")
        st = _structure(nd.get("structure", structure_flag), ps, where,
                        _default_structure(s))
        node_meas = {k: v if flags[k] is not None else nd.get(k, v) for k, v in meas.items()}
        sw = switches_arg(
            args.limit_switches if args.limit_switches is not None
            else nd.get("limit_switches", file.get("limit_switches")),
            args.index_pulse if args.index_pulse is not None
            else nd.get("index_pulse", file.get("index_pulse")))
        return replace(s, structure=st, store=nd.get("store"),
                       params=ps.as_mapping() if ps is not None else None,
                       increments_per_unit=nd.get("increments_per_unit",
                                                  args.increments_per_unit),
                       minor_pd=bool(nd.get("minor_pd", minor_pd)), true_plant=tp,
                       perturb=pt, switches=sw, **node_meas)

    specs: list[NodeSpec] = []
    if args.node:
        for text in args.node:
            specs.append(spec(_node_arg(text, plant, variant, plant_base), {}, "--node"))
    else:
        for i, nd in enumerate(file.get("nodes", [])):
            where = f"nodes[{i}]"
            if not isinstance(nd, dict) or "id" not in nd:
                raise ConfigError(f"{where} must be an object with an 'id'")
            bad = sorted(set(nd) - _NODE_KEYS)
            if bad:
                raise ConfigError(f"{where}: unknown key(s) {bad}; allowed: "
                                  f"{sorted(_NODE_KEYS)}")
            if "plant" in nd:
                name, model = _plant_arg(str(nd["plant"]), base)
            else:
                name, model = _plant_arg(plant, plant_base)
            var = nd.get("variant", variant if "plant" not in nd else None)
            if model is not None and var:
                raise ConfigError(f"{where}: a variant applies to catalog plants, not to "
                                  f"the plant file {name!r}")
            specs.append(spec(NodeSpec(int(nd["id"]), name, var, model=model), nd, where))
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
    bitrate = pick(args.bitrate, "bitrate", None)
    bitrate = DEFAULT_BITRATE if bitrate is None else bitrate
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
        raise ConfigError(f"bitrate (={bitrate!r}) must be a positive integer [bit/s]")
    loss = pick(args.loss, "loss", 0.0)
    loss_seed = pick(args.loss_seed, "loss_seed", 0)
    FrameLoss(loss, 0)                               # ConfigError: the range
    if isinstance(loss_seed, bool) or not isinstance(loss_seed, int):
        raise ConfigError(f"loss seed (={loss_seed!r}) must be an integer")
    return EmulatorConfig(bus=bus, nodes=tuple(specs), realtime=mode == "realtime",
                          cycle=None if cycle is None else parse_duration(cycle),
                          bitrate=bitrate, loss=float(loss), loss_seed=loss_seed,
                          enforce_bitrate=bool(pick(args.enforce_bitrate, "enforce_bitrate",
                                                    False)))


def _store_path(template: str, node_id: int, n: int) -> str:
    if "{node}" in template:
        return template.format(node=node_id)
    if n == 1:
        return template
    p = Path(template)
    return str(p.with_name(f"{p.stem}.node{node_id}{p.suffix}"))


def build_node(spec: NodeSpec, cycle: float | None, realtime: bool,
               bitrate: int = DEFAULT_BITRATE) -> DriveNode:
    """One :class:`DriveNode` with its ServoDrive factory and store."""
    declared = spec.model if spec.model is not None else plant_model(spec.plant, spec.variant)
    if cycle is None:
        cycle = max(1e-3, declared.Ts)
    k = cycle / declared.Ts
    if abs(k - round(k)) > 1e-6 * k or round(k) < 1:
        raise ConfigError(f"cycle (={cycle:g} s) must be a whole multiple of the plant's "
                          f"Ts (={declared.Ts:g} s)")
    inc = spec.increments_per_unit or _UNIT_SCALE.get(declared.output_units[0], 1000.0)
    if spec.true_plant is not None:          # another model simulated, none declared in it
        plant: str | PlantModel = spec.true_plant
        nominal: PlantModel | None = declared
        variant = None
    elif spec.model is not None:
        plant, nominal, variant = spec.model, None, None
    else:
        plant, nominal, variant = spec.plant, None, spec.variant
    cfg = DriveConfig(plant=plant, variant=variant, nominal=nominal,
                      perturbation=spec.perturb, structure=spec.structure,
                      params=dict(spec.params) if spec.params else None,
                      cycle_ratio=int(round(k)), minor_pd=spec.minor_pd,
                      noise_std=spec.noise_std, encoder_resolution=spec.encoder_resolution,
                      torque_limit=spec.torque_limit, seed=spec.seed)
    store = FileStore(spec.store) if spec.store else MemoryStore()
    return DriveNode(NodeConfig(spec.node_id, increments_per_unit=inc, realtime=realtime,
                                bitrate=bitrate, switches=spec.switches),
                     servo_drive_factory(cfg), store)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        nodes = [build_node(s, cfg.cycle, cfg.realtime, cfg.bitrate) for s in cfg.nodes]
        bus = open_bus(cfg.bus)
    except ServotwinError as err:
        if args.debug:
            raise
        print(f"drive-emulator: error: {err}", file=sys.stderr)
        return exit_status(err)
    runner = NodeRunner(bus, nodes, realtime=cfg.realtime, echoes=cfg.bus.echoes,
                        bitrate=cfg.bitrate if cfg.enforce_bitrate else None,
                        loss=FrameLoss(cfg.loss, cfg.loss_seed) if cfg.loss else None)

    def _stop(signum: int, frame: Any) -> None:
        runner.request_stop()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        runner.start()
        for n, spec in zip(nodes, cfg.nodes):
            if n.store_status.startswith("corrupt"):
                print(f"drive-emulator: node {n.node_id}: store {spec.store!r} "
                      f"{n.store_status}", file=sys.stderr, flush=True)
        print(json.dumps({"event": "ready", "interface": cfg.bus.interface,
                          "channel": cfg.bus.channel, "port": cfg.bus.port,
                          "mode": "realtime" if cfg.realtime else "lockstep",
                          "bitrate": cfg.bitrate, "enforce_bitrate": cfg.enforce_bitrate,
                          "loss": cfg.loss,
                          "nodes": [{"id": n.node_id, "plant": s.plant,
                                     "structure": s.structure,
                                     "true_plant": None if s.true_plant is None
                                     else s.true_plant.name,
                                     "perturb": None if s.perturb is None
                                     else s.perturb.to_dict(),
                                     "cycle_ratio": n.drive.cycle_ratio,
                                     "store": n.store_status, "store_file": s.store,
                                     "bus_load": n.statistic(Statistic.BUS_LOAD) / 100.0}
                                    for n, s in zip(nodes, cfg.nodes)]}),
              flush=True)
        runner.run()
    except KeyboardInterrupt:
        pass
    except Exception as err:            # a runtime failure, whatever its type
        if args.debug:
            raise
        print(f"drive-emulator: error: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bus.shutdown()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
