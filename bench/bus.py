"""Bus benchmark of the emulated CANopen drive (run by hand, never in CI).

Measures, on ``udp_multicast`` with the drives in their own ``drive-emulator`` process
(as in production), against a raw python-can baseline measured in the same run:

* raw python-can frame round trip (an echo process that only uses python-can);
* SDO expedited round trip (canopen client, 0x1000 upload): median, p99;
* commit of the staged controller set: the 6 LPP coefficients as 6 segmented REAL64
  downloads + commit (and per coefficient, scaled to the 12-coefficient set of the
  issue), and the packed set 0x2106 in one segmented transfer + commit;
* recorder upload throughput (0x2201, segmented and block upload) [bytes/s];
* lockstep cycles per second with one and with four drives (SYNC out, all TPDO1 in).

Targets: lockstep >= 1000 cycles/s for one drive; commit < 50 ms.

    .venv/bin/python bench/bus.py [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import canopen

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from protocol.bus import BusConfig  # noqa: E402
from tuner.master.bus import open_bus  # noqa: E402

EDS = str(ROOT / "protocol" / "servotwin.eds")
EXE = Path(sys.executable).with_name("drive-emulator")

ECHO = r"""
import sys, can
bus = can.Bus(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[2]), fd=False)
print("ready", flush=True)
try:
    while True:
        m = bus.recv(1.0)
        if m is None:
            continue
        if m.arbitration_id == 0x7F0:
            bus.send(can.Message(arbitration_id=0x7F1, data=m.data, is_extended_id=False))
        elif m.arbitration_id == 0x7F2:
            break
finally:
    bus.shutdown()
"""


def _group(k: int) -> tuple[str, int]:
    return f"239.74.200.{10 + k}", 46000 + (os.getpid() % 1000) * 4 + k


def _wait_line(proc: subprocess.Popen, timeout: float = 30.0) -> str:
    box: list[str] = []
    t = threading.Thread(target=lambda: box.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(timeout)
    if not box or not box[0]:
        proc.kill()
        raise RuntimeError(f"process did not start: {proc.stderr.read()}")
    return box[0]


def raw_round_trip(n: int) -> float:
    group, port = _group(0)
    proc = subprocess.Popen([sys.executable, "-c", ECHO, group, str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_line(proc)
    bus = can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)
    try:
        def one(i: int) -> None:
            bus.send(can.Message(arbitration_id=0x7F0, data=i.to_bytes(4, "little"),
                                 is_extended_id=False))
            while True:
                m = bus.recv(2.0)
                if m is None:
                    raise RuntimeError("echo lost")
                if m.arbitration_id == 0x7F1:
                    return
        for i in range(50):
            one(i)
        t0 = time.perf_counter()
        for i in range(n):
            one(i)
        rate = n / (time.perf_counter() - t0)
        bus.send(can.Message(arbitration_id=0x7F2, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()
        proc.wait(5)
    return rate


class Emu:
    def __init__(self, k: int, ids: list[int]) -> None:
        self.group, self.port = _group(k)
        cmd = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "drive_emulator.cli"]
        for i in ids:
            cmd += ["--node", str(i)]
        cmd += ["--channel", self.group, "--port", str(self.port)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        json.loads(_wait_line(self.proc))
        bus = open_bus(BusConfig("udp_multicast", self.group, self.port))
        self.net = canopen.Network(bus)
        self.net.connect()
        self.nodes = []
        for i in ids:
            n = canopen.RemoteNode(i, EDS)
            n.sdo.RESPONSE_TIMEOUT = 3.0
            self.net.add_node(n)
            self.nodes.append(n)

    def close(self) -> None:
        self.net.disconnect()
        self.proc.terminate()
        self.proc.wait(10)


def lens_params() -> dict[str, float]:
    from protocol.catalog import get_model
    from tuner.design.lpp import design_lens

    d = design_lens(get_model("lens"), 0.006)
    return {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz, "dz": 0.0, "ez": 0.0}


def lockstep_rate(emu: Emu, n: int) -> float:
    ids = [0x180 + node.id for node in emu.nodes]
    got: set[int] = set()
    cv = threading.Condition()

    def on_tpdo(cid: int, data: bytearray, ts: float) -> None:
        with cv:
            got.add(cid)
            cv.notify()

    for cid in ids:
        emu.net.subscribe(cid, on_tpdo)
    emu.net.nmt.state = "OPERATIONAL"
    time.sleep(0.1)

    def cycle() -> None:
        with cv:
            got.clear()
        emu.net.sync.transmit()
        with cv:
            if not cv.wait_for(lambda: len(got) == len(ids), 2.0):
                raise RuntimeError("TPDO lost")

    for _ in range(50):
        cycle()
    t0 = time.perf_counter()
    for _ in range(n):
        cycle()
    rate = n / (time.perf_counter() - t0)
    emu.net.nmt.state = "PRE-OPERATIONAL"
    for cid in ids:
        emu.net.unsubscribe(cid, on_tpdo)
    return rate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    a = ap.parse_args(argv)
    n = 300 if a.quick else 2000
    res: dict[str, float] = {}
    res["raw_round_trips_per_s"] = raw_round_trip(n)

    one = Emu(1, [5])
    try:
        node = one.nodes[0]
        lat = []
        for _ in range(50):
            node.sdo.upload(0x1000, 0)
        for _ in range(n // 4):
            t0 = time.perf_counter()
            node.sdo.upload(0x1000, 0)
            lat.append(time.perf_counter() - t0)
        lat.sort()
        res["sdo_expedited_median_ms"] = 1e3 * statistics.median(lat)
        res["sdo_expedited_p99_ms"] = 1e3 * lat[int(0.99 * (len(lat) - 1))]
        p = lens_params()
        names = node.sdo[0x2101].raw.split(",")
        times, times_packed = [], []
        from protocol.paramset import pack as pack_params
        for k in range(20):
            t0 = time.perf_counter()
            for i, nm in enumerate(names, 1):
                node.sdo[0x2100][i].raw = p[nm]
            node.sdo[0x2102].raw = k + 1
            times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            node.sdo[0x2106].raw = pack_params([p[nm] for nm in names])
            node.sdo[0x2102].raw = 100 + k
            times_packed.append(time.perf_counter() - t0)
        per_coef = statistics.median(times) / (len(names) + 1)
        res["commit_6_entries_ms"] = 1e3 * statistics.median(times)
        res["commit_12_coefficients_est_ms"] = 1e3 * per_coef * 13
        res["commit_packed_ms"] = 1e3 * statistics.median(times_packed)
        # recorder: 2 signals x 20000 samples (~320 kB)
        node.sdo[0x2200][1].raw = "position,command"
        node.sdo[0x2200][2].raw = 20000
        node.sdo[0x2200][4].raw = 0
        node.sdo[0x2200][5].raw = 1
        for _ in range(22):                      # 22 x 100 cycles x 10 samples, paced
            for _ in range(100):
                one.net.sync.transmit()
                time.sleep(0.0003)
            node.sdo[0x2400][1].raw              # a round trip: the drive has caught up
        if node.sdo[0x2200][6].raw != 3:
            raise RuntimeError("recorder did not finish")
        for label, block in (("recorder_segmented_Bps", False), ("recorder_block_Bps", True)):
            t0 = time.perf_counter()
            with node.sdo.open(0x2201, 0, "rb", block_transfer=block) as f:
                blob = f.read()
            res[label] = len(blob) / (time.perf_counter() - t0)
        res["recorder_bytes"] = len(blob)
        res["lockstep_1_drive_cycles_per_s"] = lockstep_rate(one, n)
    finally:
        one.close()
    four = Emu(2, [11, 12, 13, 14])
    try:
        res["lockstep_4_drives_cycles_per_s"] = lockstep_rate(four, n)
    finally:
        four.close()

    raw = res["raw_round_trips_per_s"]
    print(f"raw python-can round trip (baseline)  {raw:10.0f} /s")
    print(f"SDO expedited round trip  median {res['sdo_expedited_median_ms']:.3f} ms, "
          f"p99 {res['sdo_expedited_p99_ms']:.3f} ms  "
          f"(x{res['sdo_expedited_median_ms'] * raw / 1e3:.2f} of a raw round trip)")
    print(f"commit, 6 REAL64 entries + commit     {res['commit_6_entries_ms']:8.2f} ms; "
          f"12 coefficients (scaled) {res['commit_12_coefficients_est_ms']:.2f} ms "
          f"(target < 50 ms)")
    print(f"commit, packed 0x2106 + commit        {res['commit_packed_ms']:8.2f} ms")
    print(f"recorder upload ({res['recorder_bytes']:.0f} B): segmented "
          f"{res['recorder_segmented_Bps']:.0f} B/s, block {res['recorder_block_Bps']:.0f} B/s "
          f"(raw frame rate x 7 B = {7 * raw:.0f} B/s)")
    for k in (1, 4):
        r = res[f"lockstep_{k}_drive{'s' if k > 1 else ''}_cycles_per_s"]
        print(f"lockstep, {k} drive(s)                  {r:8.0f} cycles/s "
              f"(ratio to raw round trip {r / raw:.2f}; target >= 1000 for one drive)")
    print(json.dumps({k: round(v, 4) for k, v in res.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
