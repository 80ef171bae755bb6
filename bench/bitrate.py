"""Bitrate benchmark: lockstep drives on udp_multicast with and without
``--enforce-bitrate`` (run by hand, never in CI).

A raw python-can master sends SYNC and waits for every TPDO of every drive (3 per drive
in the default configuration) before the next SYNC, as a lockstep master does. Measured
per drive count (4 and 6 by default), in the same run:

* frames/s and cycles/s without a bitrate (the baseline: as fast as the processes go);
* the same with ``--enforce-bitrate`` at ``--bitrate`` (1 Mbit/s);
* the bus bits/s those frames take (worst-case stuffing) against the bitrate, and the
  load the drives' configuration declares (0x2400:8, :9 read by SDO).

    .venv/bin/python bench/bitrate.py [--drives 4 6] [--seconds 5] [--bitrate 1000000]
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from drive_emulator.node.runner import open_bus  # noqa: E402
from protocol.bus import BusConfig  # noqa: E402
from protocol.busload import worst_case_bits  # noqa: E402
from protocol.launcher import EmulatorProcess  # noqa: E402


def _group(k: int) -> tuple[str, int]:
    return f"239.74.201.{10 + k}", 47000 + (os.getpid() % 1000) * 4 + k


def _sdo_u32(bus: can.BusABC, node: int, index: int, sub: int) -> int:
    bus.send(can.Message(arbitration_id=0x600 + node, is_extended_id=False,
                         data=struct.pack("<BHB", 0x40, index, sub) + bytes(4)))
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        m = bus.recv(0.1)
        if m is not None and m.arbitration_id == 0x580 + node and m.data[0] & 0xE0 == 0x40:
            return struct.unpack_from("<I", bytes(m.data), 4)[0]
    raise RuntimeError(f"no SDO answer from node {node}")


def run(n_drives: int, enforce: bool, seconds: float, bitrate: int, k: int) -> dict:
    group, port = _group(k)
    ids = list(range(5, 5 + n_drives))
    cfg = BusConfig("udp_multicast", group, port)
    args = [a for i in ids for a in ("--node", str(i))] + [
        "--interface", "udp_multicast", "--channel", group, "--port", str(port),
        "--bitrate", str(bitrate)] + (["--enforce-bitrate"] if enforce else [])
    emu = EmulatorProcess(args, bus_config=cfg, ready_timeout=60.0).start()
    bus = open_bus(cfg)
    try:
        ready = emu.ready
        declared = [_sdo_u32(bus, i, 0x2400, 8) for i in ids]
        sync_bits = _sdo_u32(bus, ids[0], 0x2400, 9)
        bus.send(can.Message(arbitration_id=0, data=b"\x01\x00", is_extended_id=False))
        want = {0x180 + 0x100 * p + i for p in range(3) for i in ids}
        frames = bits = cycles = 0
        t_end = time.perf_counter() + seconds
        t0 = time.perf_counter()
        while time.perf_counter() < t_end:
            bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
            frames += 1
            bits += worst_case_bits(0)
            got: set[int] = set()
            deadline = time.perf_counter() + 2.0
            while got != want and time.perf_counter() < deadline:
                m = bus.recv(0.5)
                if m is None or m.arbitration_id not in want:
                    continue
                got.add(m.arbitration_id)
                frames += 1
                bits += worst_case_bits(len(m.data))
            if got != want:
                raise RuntimeError(f"TPDOs lost: {sorted(want - got)}")
            cycles += 1
        dt = time.perf_counter() - t0
        return {"drives": n_drives, "enforce_bitrate": enforce, "cycles_per_s": cycles / dt,
                "frames_per_s": frames / dt, "bus_bits_per_s": bits / dt,
                "bus_load_measured_pct": 100 * bits / dt / bitrate,
                "declared_load_at_cycle_pct": 100 * (sum(declared) + sync_bits) / bitrate,
                "ready_bus_load_pct": [nd["bus_load"] for nd in ready["nodes"]]}
    finally:
        bus.shutdown()
        emu.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, nargs="+", default=[4, 6])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--bitrate", type=int, default=1_000_000)
    a = ap.parse_args(argv)
    k = 0
    for n in a.drives:
        free = run(n, False, a.seconds, a.bitrate, k)
        gated = run(n, True, a.seconds, a.bitrate, k + 1)
        k += 2
        for r in (free, gated):
            print(json.dumps({k2: round(v, 1) if isinstance(v, float) else v
                              for k2, v in r.items()}))
        print(f"{n} drives: frames/s enforced / free = "
              f"{gated['frames_per_s'] / free['frames_per_s']:.3f}; enforced bus load "
              f"{gated['bus_load_measured_pct']:.1f} % of {a.bitrate} bit/s "
              f"(free: {free['bus_load_measured_pct']:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
