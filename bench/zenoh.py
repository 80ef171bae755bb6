"""Benchmark: telemetry through the tuner service against raw Zenoh put/subscribe.

1. Throughput: TPDO1-3 frames of ``--drives`` drives are pushed as fast as python-can's
   ``virtual`` bus takes them into a running :class:`TunerService` (SYNC off, batches of
   50, CBOR); a second Zenoh session (client of the same embedded router) counts the
   samples. Baseline in the same run: raw ``put`` of the same CBOR batches on one
   publisher, counted by the same kind of subscriber.
   The python-can ``virtual`` bus with the same feeder and a receiver that only counts
   frames is measured too (the ceiling of the CAN side in one Python process).
2. Latency TPDO -> Zenoh sample, real-time mode: a ``drive-emulator`` subprocess
   (lens, real-time pacer) on udp_multicast, the service producing SYNC at 1 kHz with
   batches of 1 sample; latency = arrival of the sample at the subscriber - kernel
   receive time of the cycle's last TPDO at the service. Baseline in the same run: raw
   put -> subscriber latency of a payload of the same size through the same router.
3. Context: lockstep cycles/s of the real emulated lens (in-process virtual bus).
4. Load, ``--eight``: 8 real-time lens drives in one ``drive-emulator`` process, each
   with ONE synchronous TPDO (TPDO1 = statusword + position, 6 bytes; TPDO2/3 off), a
   layout that fits a real 1 Mbit/s bus at 1 kHz (the worst-case bits of 8 TPDOs and
   the SYNC are printed); the service produces SYNC at 1 kHz. Printed: SYNC sent,
   samples produced / published / missed (by reason) per the service's statistics, what
   the subscriber received and missed by the gap records, and TPDO -> Zenoh latency
   (p50, p99) of each batch's newest sample. Goal: 0 missed, p99 <= 10 ms, and the gap
   records exact when the machine cannot keep up.

    .venv/bin/python bench/zenoh.py [--seconds 3] [--drives 4] [--json]
    .venv/bin/python bench/zenoh.py --eight [--seconds 10] [--batch 10]
"""
from __future__ import annotations

import sys
from pathlib import Path

# this file is named like the zenoh package: keep bench/ off the import path
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import statistics  # noqa: E402
import struct  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import can  # noqa: E402
import zenoh  # noqa: E402

from drive_emulator.testing import (  # noqa: E402
    free_udp_bus, open_router, start_virtual_drives, wait_until,
)
from protocol.bus import BusConfig  # noqa: E402
from protocol.launcher import EmulatorProcess  # noqa: E402
from tuner.service import ServiceConfig, SyncSettings, TunerService, decode_telemetry  # noqa: E402
from tuner.service.telemetry import Sample, TelemetryBatcher, TelemetryTracker  # noqa: E402


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


class SampleCounter:
    """Zenoh subscriber callback: counts the telemetry samples it receives."""

    def __init__(self) -> None:
        self.n = 0
        self._lock = threading.Lock()

    def __call__(self, sample) -> None:
        b = decode_telemetry(sample)
        if not hasattr(b, "position"):         # a gap record carries no samples
            return
        with self._lock:
            self.n += len(b)


def throughput_service(router, drives: int, seconds: float) -> dict:
    ch = f"bench-{time.monotonic_ns()}"
    cfg = ServiceConfig(bus=BusConfig("virtual", ch), sync=SyncSettings("off"),
                        zenoh=router.client_settings(), batch_size=50, queue_size=4096)
    client = router.client()
    count = SampleCounter()
    sub = client.declare_subscriber("servo/@v1/*/telemetry", count)
    feeder = can.Bus(interface="virtual", channel=ch)
    with TunerService(cfg) as svc:
        nodes = range(1, drives + 1)
        for n in nodes:                                   # operational drives
            feeder.send(can.Message(arbitration_id=0x700 + n, data=b"\x05",
                                    is_extended_id=False))
        time.sleep(0.3)
        f1 = [can.Message(arbitration_id=0x180 + n, data=struct.pack("<HiH", 0x637, 0, 0),
                          is_extended_id=False) for n in nodes]
        f2 = [can.Message(arbitration_id=0x280 + n, data=struct.pack("<ii", 0, 0),
                          is_extended_id=False) for n in nodes]
        # TPDO3 default map: mode display (8), position demand (32), torque demand (16)
        f3 = [can.Message(arbitration_id=0x380 + n, data=struct.pack("<bih", 1, 0, 0),
                          is_extended_id=False) for n in nodes]
        sent = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for i in range(drives):
                feeder.send(f1[i])
                feeder.send(f2[i])
                feeder.send(f3[i])
            sent += drives
            if sent % 2000 < drives:           # let the service's thread keep up
                time.sleep(0)
        t_feed = time.perf_counter() - t0
        wait_until(lambda: count.n >= (sent // 50) * 50 - 50 * drives, 30, 0.05)
        t_all = time.perf_counter() - t0
        dropped = svc.dropped_batches
    sub.undeclare()
    client.close()
    feeder.shutdown()
    return {"samples_sent": sent, "samples_received": count.n, "feed_s": t_feed,
            "wall_s": t_all, "samples_per_s": count.n / t_all, "dropped_batches": dropped}


def throughput_can(drives: int, seconds: float) -> dict:
    """The feeder of :func:`throughput_service` into a receiver that only counts frames:
    the python-can virtual bus ceiling the service's figure sits under."""
    ch = f"bench-can-{time.monotonic_ns()}"
    rx = can.Bus(interface="virtual", channel=ch)
    feeder = can.Bus(interface="virtual", channel=ch)
    got = [0]
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            if rx.recv(0.01) is not None:
                got[0] += 1

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    msgs = [can.Message(arbitration_id=0x180 + f + n, data=b"\0" * 8, is_extended_id=False)
            for n in range(1, drives + 1) for f in (0, 0x100, 0x200)]
    sent = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for m in msgs:
            feeder.send(m)
        sent += drives
        if sent % 2000 < drives:
            time.sleep(0)
    wait_until(lambda: got[0] >= 3 * sent, 30, 0.05)
    dt = time.perf_counter() - t0
    stop.set()
    th.join(1)
    rx.shutdown()
    feeder.shutdown()
    return {"samples_sent": sent, "samples_per_s": got[0] / 3 / dt}


def throughput_raw(router, seconds: float) -> dict:
    pub_s = router.client()
    sub_s = router.client()
    count = SampleCounter()
    sub = sub_s.declare_subscriber("bench/raw/telemetry", count)
    pub = pub_s.declare_publisher("bench/raw/telemetry",
                                  encoding=zenoh.Encoding.APPLICATION_CBOR,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.3)
    b = TelemetryBatcher("udp-1", 50, epoch="bench")
    out = []
    for i in range(50):
        out += b.add(Sample(i * 1e-3, 0.0, 0.0, float("nan"), 0x637, cycle=i))
    (payload,) = out
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        pub.put(payload.to_cbor())                 # encode each time, as the service does
        n += 50
    wait_until(lambda: count.n >= n, 30, 0.05)
    t_all = time.perf_counter() - t0
    sub.undeclare()
    pub.undeclare()
    pub_s.close()
    sub_s.close()
    return {"samples_sent": n, "samples_received": count.n, "wall_s": t_all,
            "samples_per_s": count.n / t_all}


def latency_service(router, seconds: float) -> dict:
    group, port = free_udp_bus()
    emu = EmulatorProcess(["--node", "5:lens", "--interface", "udp_multicast", "--channel",
                           group, "--port", str(port), "--mode", "realtime"]).start()
    cfg = ServiceConfig(bus=BusConfig("udp_multicast", group, port),
                        sync=SyncSettings("realtime", cycle=1e-3),
                        zenoh=router.client_settings(), batch_size=1)
    tpdo_t: dict[int, float] = {}
    enq_t: dict[int, float] = {}
    lat: list[float] = []
    split: list[float] = []

    client = router.client()
    try:
        with TunerService(cfg) as svc:
            put = svc._q.put

            def timed_put(rec):
                """Notes when each record leaves the bus loop for the publisher queue."""
                if rec is not None:
                    enq_t[rec.cycle] = time.time()
                put(rec)

            svc._q.put = timed_put
            def tap(cid, data, t):
                if cid in (0x185, 0x285, 0x385):
                    idx = svc.monitor.sync_index
                    tpdo_t[idx] = max(tpdo_t.get(idx, 0.0), t)

            svc.loop.tap(tap)
            gap = TelemetryTracker()

            def on(s):
                now = time.time()
                b = decode_telemetry(s)
                gap.feed(b)
                idx = b.cycle
                if idx in tpdo_t:
                    lat.append(now - tpdo_t[idx])
                    if idx in enq_t:
                        split.append(enq_t[idx] - tpdo_t[idx])

            client.declare_subscriber("servo/@v1/udp-5/telemetry", on)
            wait_until(lambda: len(lat) > 100, 20)
            lat.clear()
            split.clear()
            time.sleep(seconds)
            late = svc.loop.late_cycles
    finally:
        client.close()
        emu.stop(grace=10.0)
    return {"samples": len(lat), "median_us": statistics.median(lat) * 1e6,
            "p99_us": pct(lat, 0.99) * 1e6, "late_sync_cycles": late,
            "lost_samples": gap.lost, "missing_samples": gap.missing,
            "bus_to_queue_median_us": statistics.median(split) * 1e6,
            "bus_to_queue_p99_us": pct(split, 0.99) * 1e6}


def latency_raw(router, n: int) -> dict:
    pub_s, sub_s = router.client(), router.client()
    lat: list[float] = []
    done = threading.Event()

    def on(s):
        (t,) = struct.unpack_from("<d", s.payload.to_bytes())
        lat.append(time.time() - t)
        if len(lat) >= n:
            done.set()

    sub_s.declare_subscriber("bench/raw/latency", on)
    pub = pub_s.declare_publisher("bench/raw/latency")
    time.sleep(0.3)
    pad = b"\0" * 140                              # ~ the size of a 1-sample CBOR batch
    for _ in range(n):
        pub.put(struct.pack("<d", time.time()) + pad)
        time.sleep(1e-3)                           # at the telemetry rate
    done.wait(10)
    pub_s.close()
    sub_s.close()
    return {"samples": len(lat), "median_us": statistics.median(lat) * 1e6,
            "p99_us": pct(lat, 0.99) * 1e6}


def lockstep_cycles(router, cycles: int) -> dict:
    drives = start_virtual_drives("5:lens")
    cfg = ServiceConfig(bus=drives.bus_config, sync=SyncSettings("lockstep", speed=None,
                                                                 max_cycles=cycles),
                        zenoh=router.client_settings())
    try:
        with TunerService(cfg) as svc:
            wait_until(lambda: svc.loop.sync_sent >= 1, 10, 0.01)
            t0 = time.perf_counter()
            wait_until(lambda: svc.loop.sync_sent >= cycles, 120, 0.01)
            dt = time.perf_counter() - t0
    finally:
        drives.close()
    return {"cycles": cycles, "cycles_per_s": cycles / dt}


def one_tpdo_layout(net, node: int) -> None:
    """TPDO1 = statusword (16) + position (32), synchronous; TPDO2 and TPDO3 off (the
    re-mapping sequence of CiA 301: invalidate, count 0, entries, count, valid)."""
    from protocol.od import pdo_mapping
    from tuner.master.client import DriveClient

    c = DriveClient(net, node, sdo_timeout=0.5)
    for t in (1, 2):                                       # TPDO2, TPDO3 invalid
        c.write(0x1800 + t, 1, 0x80000000 | (0x180 + 0x100 * t + node))
    c.write(0x1800, 1, 0x80000000 | (0x180 + node))
    c.write(0x1A00, 0, 0)
    c.write(0x1A00, 1, pdo_mapping(0x6041, 0, 16))
    c.write(0x1A00, 2, pdo_mapping(0x6064, 0, 32))
    c.write(0x1A00, 0, 2)
    c.write(0x1800, 2, 1)                                  # every SYNC
    c.write(0x1800, 1, 0x180 + node)
    c.close()


def eight_drives_realtime(router, seconds: float, batch: int) -> dict:
    """8 real-time drives, one 6-byte synchronous TPDO each, SYNC at 1 kHz."""
    from protocol.busload import worst_case_bits
    from tuner.master.bus import close_network, open_network

    nodes = list(range(1, 9))
    group, port = free_udp_bus()
    args = [a for n in nodes for a in ("--node", f"{n}:lens")]
    emu = EmulatorProcess([*args, "--interface", "udp_multicast", "--channel", group,
                           "--port", str(port), "--mode", "realtime"]).start()
    bus = BusConfig("udp_multicast", group, port)
    try:
        net = open_network(bus)
        try:
            for n in nodes:
                one_tpdo_layout(net, n)
        finally:
            close_network(net)
        bits = len(nodes) * worst_case_bits(6) + worst_case_bits(0)
        cfg = ServiceConfig(bus=bus, sync=SyncSettings("realtime", cycle=1e-3),
                            zenoh=router.client_settings(), batch_size=batch,
                            queue_size=4096)
        tpdo_t: dict[tuple[int, int], float] = {}
        lat: list[float] = []
        trackers = {n: TelemetryTracker() for n in nodes}
        lock = threading.Lock()
        client = router.client()
        try:
            with TunerService(cfg) as svc:
                def tap(cid, data, t):
                    if 0x181 <= cid <= 0x188:
                        tpdo_t[(cid - 0x180, svc.monitor.sync_index)] = t

                svc.loop.tap(tap)

                def on(s):
                    now = time.time()
                    b = decode_telemetry(s)
                    node = int(b.drive.rsplit("-", 1)[1])
                    with lock:
                        trackers[node].feed(b)
                        t = tpdo_t.pop((node, b.end - 1), None) \
                            if hasattr(b, "position") else None
                        if t is not None:
                            lat.append(now - t)

                client.declare_subscriber("servo/@v1/*/telemetry", on)
                names = {f"udp-{n}" for n in nodes}
                if not wait_until(lambda: names <= set(svc.statistics()["drives"]), 60, 0.1):
                    raise RuntimeError(
                        f"drives {sorted(names - set(svc.statistics()['drives']))} give no "
                        f"telemetry within 60 s (heard: {sorted(svc.monitor.drives)}; "
                        f"samples produced {svc.statistics()['samples_produced']})")
                if not wait_until(lambda: len(lat) > 200, 20, 0.05):
                    raise RuntimeError(f"only {len(lat)} telemetry batches matched a TPDO "
                                       "within 20 s: nothing to measure")
                s0, sync0 = svc.statistics(), svc.loop.sync_sent
                with lock:
                    lat.clear()
                    r0 = {n: (t.received, t.missing) for n, t in trackers.items()}
                time.sleep(seconds)
                s1, sync1 = svc.statistics(), svc.loop.sync_sent
                late = svc.loop.late_cycles
                with lock:
                    r1 = {n: (t.received, t.missing) for n, t in trackers.items()}
                    lats = list(lat)
        finally:
            client.close()
    finally:
        emu.stop(grace=10.0)

    def delta(key: str) -> int:
        return sum(s1["drives"][d][key] - s0["drives"].get(d, {}).get(key, 0)
                   for d in s1["drives"])

    return {"drives": len(nodes), "seconds": seconds, "batch_size": batch,
            "bus_bits_per_cycle_worst": bits, "bus_load_at_1khz_pct": bits * 1000 / 1e6 * 100,
            "sync_sent": sync1 - sync0, "late_sync": late,
            "produced": delta("produced"), "published": delta("published"),
            "missed": delta("missed"),
            "received": sum(r1[n][0] - r0[n][0] for n in nodes),
            "missing_by_gap_records": sum(r1[n][1] - r0[n][1] for n in nodes),
            "latency_samples": len(lats),
            "p50_ms": statistics.median(lats) * 1e3 if lats else float("nan"),
            "p99_ms": pct(lats, 0.99) * 1e3 if lats else float("nan")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--drives", type=int, default=4)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--eight", action="store_true",
                    help="only the 8-drive real-time load run (item 4 of the docstring)")
    ap.add_argument("--batch", type=int, default=10,
                    help="--eight: samples per batch (default 10)")
    a = ap.parse_args(argv)
    # the fake drives of the throughput run have no SDO server: discovery fails, quietly
    logging.basicConfig(level=logging.ERROR)
    logging.getLogger("canopen").setLevel(logging.CRITICAL)
    logging.getLogger("tuner.service").setLevel(logging.ERROR)
    router = open_router()
    if a.eight:
        try:
            r = eight_drives_realtime(router, a.seconds, a.batch)
        finally:
            router.session.close()
        print(json.dumps(r, indent=1) if a.json else
              f"8 drives real-time 1 kHz, one 6-byte TPDO each: worst case "
              f"{r['bus_bits_per_cycle_worst']} bit/cycle = {r['bus_load_at_1khz_pct']:.1f} % "
              f"of 1 Mbit/s; in {r['seconds']:g} s: {r['sync_sent']} SYNC "
              f"({r['late_sync']} late), samples produced {r['produced']}, published "
              f"{r['published']}, missed {r['missed']} (expected 8 x SYNC = "
              f"{8 * r['sync_sent']}); subscriber received {r['received']}, missing by gap "
              f"records {r['missing_by_gap_records']}; TPDO -> Zenoh (newest sample of a "
              f"batch of {r['batch_size']}) p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms")
        return 0
    try:
        out = {
            "throughput_service": throughput_service(router, a.drives, a.seconds),
            "throughput_raw": throughput_raw(router, a.seconds),
            "throughput_can_only": throughput_can(a.drives, a.seconds),
            "latency_service_realtime": latency_service(router, a.seconds),
            "latency_raw": latency_raw(router, int(a.seconds * 1000)),
            "lockstep_lens": lockstep_cycles(router, 5000),
        }
    finally:
        router.session.close()
    ts, tr = out["throughput_service"], out["throughput_raw"]
    ls, lr = out["latency_service_realtime"], out["latency_raw"]
    out["ratios"] = {"throughput_service_over_raw": ts["samples_per_s"] / tr["samples_per_s"],
                     "latency_median_service_over_raw": ls["median_us"] / lr["median_us"],
                     "latency_p99_service_over_raw": ls["p99_us"] / lr["p99_us"]}
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"telemetry throughput: service {ts['samples_per_s']:,.0f} samples/s "
          f"({a.drives} drives, batches of 50, {ts['dropped_batches']} batches dropped) vs "
          f"raw put/subscribe {tr['samples_per_s']:,.0f} samples/s -> ratio "
          f"{out['ratios']['throughput_service_over_raw']:.3f}; the python-can virtual "
          f"bus alone carries {out['throughput_can_only']['samples_per_s']:,.0f} samples/s "
          f"(3 frames each) with the same feeder")
    print(f"TPDO -> Zenoh latency, real-time 1 kHz: median {ls['median_us']:.0f} us, "
          f"p99 {ls['p99_us']:.0f} us ({ls['samples']} samples, {ls['lost_samples']} lost)"
          f" vs raw put -> sample median {lr['median_us']:.0f} us, p99 {lr['p99_us']:.0f} us"
          f" -> ratios {out['ratios']['latency_median_service_over_raw']:.2f} / "
          f"{out['ratios']['latency_p99_service_over_raw']:.2f}; of which bus frame to "
          f"publisher queue median {ls['bus_to_queue_median_us']:.0f} us")
    print(f"lockstep with the emulated lens (virtual bus, in-process): "
          f"{out['lockstep_lens']['cycles_per_s']:,.0f} cycles/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
