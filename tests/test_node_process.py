"""Process level: the `drive-emulator` command in its own process on `udp_multicast`,
driven from this process with the `canopen` library; persistence under SIGKILL."""
from __future__ import annotations

import json
import os
import random
import signal
import struct
import subprocess
import time
from pathlib import Path

import canopen
import numpy as np
import pytest

from drive_emulator.node.store import decode_store
from drive_emulator.testing import wait_until
from protocol import paramset
from protocol.errors import ConfigError
from protocol.launcher import EmulatorProcess, emulator_command
from support import lens_params, open_bus, unique_group

pytestmark = pytest.mark.bus

EDS = str(Path(__file__).resolve().parents[1] / "protocol" / "servotwin.eds")


def start_emulator(*args: str) -> EmulatorProcess:
    """A started `drive-emulator` process (the fixture below reaps it)."""
    return EmulatorProcess(args, ready_timeout=30.0).start()


@pytest.fixture
def emulators(no_leaks):
    import psutil

    started: list[EmulatorProcess] = []
    yield started
    for e in started:
        e.kill()
    alive = [c for c in psutil.Process().children(recursive=True)
             if "drive-emulator" in " ".join(c.cmdline()) or
             "drive_emulator.cli" in " ".join(c.cmdline())]
    assert not alive, f"test leaked drive-emulator processes {alive}"


def _master(group: str, port: int, *ids: int) -> tuple[canopen.Network, list]:
    net = canopen.Network(open_bus(interface="udp_multicast", channel=group, port=port))
    net.connect()
    nodes = []
    for i in ids:
        n = canopen.RemoteNode(i, EDS)
        n.sdo.RESPONSE_TIMEOUT = 3.0
        net.add_node(n)
        nodes.append(n)
    return net, nodes


def _commit(node: canopen.RemoteNode, params: dict[str, float], set_id: int) -> None:
    names = node.sdo[0x2101].raw.split(",")
    node.sdo[0x2106].raw = paramset.pack([params[n] for n in names])
    node.sdo[0x2102].raw = set_id


def test_two_drives_in_a_process_echo_frames_ignored(emulators, tmp_path):
    group, port = unique_group()
    emu = start_emulator("--node", "5", "--node", "6:lens", "--channel", group, "--port",
                         str(port), "--store", str(tmp_path / "s.json"))
    emulators.append(emu)
    assert [n["id"] for n in emu.ready["nodes"]] == [5, 6]
    net, (n5, n6) = _master(group, port, 5, 6)
    try:
        assert n5.sdo[0x1018][4].raw == 5 and n6.sdo[0x1018][4].raw == 6
        assert n5.sdo[0x1000].raw == 0x00020192
        _commit(n5, lens_params(), 11)
        # node 6 listens to node 5's TPDO1 (RPDO4, CiA 301 re-mapping procedure)
        n6.sdo[0x1403][1].raw = 0x80000000 | 0x185
        n6.sdo[0x1603][0].raw = 0
        n6.sdo[0x1603][1].raw = (0x6081 << 16) | 32
        n6.sdo[0x1603][2].raw = (0x6083 << 16) | 32
        n6.sdo[0x1603][0].raw = 2
        n6.sdo[0x1403][1].raw = 0x185
        seen: list[bytes] = []
        net.subscribe(0x185, lambda cid, data, ts: seen.append(bytes(data)))
        net.nmt.state = "OPERATIONAL"
        n_sync = 40
        for k in range(n_sync):
            before = len(seen)
            net.sync.transmit()
            assert wait_until(lambda: len(seen) > before, 3.0, 0.0005)
        # the SDO answer is a barrier: node 5 sends it after every TPDO of those SYNCs
        # (one process, one socket, in order), so a duplicate would be in `seen` by now
        assert n5.sdo[0x2400][4].raw == n_sync          # each SYNC once, no echo
        assert len(seen) == n_sync
        assert n5.sdo[0x2400][1].raw == n_sync          # one cycle per SYNC (lockstep)
        assert n6.sdo[0x2400][5].raw == n_sync          # node 5's TPDO heard once each
        assert n5.sdo[0x2400][6].raw == 3 * n_sync      # TPDO1-3, each SYNC
        assert n5.sdo[0x2103][1].raw == 11
    finally:
        net.disconnect()
    assert emu.stop(signal.SIGINT, grace=10.0) == 0                  # Ctrl-C stops it cleanly


def test_restarted_drive_comes_back_with_what_was_saved(emulators, tmp_path):
    group, port = unique_group()
    store = tmp_path / "drive.json"
    args = ("--node", "7", "--channel", group, "--port", str(port), "--store", str(store))
    emu = start_emulator(*args)
    emulators.append(emu)
    net, (n,) = _master(group, port, 7)
    try:
        p = lens_params()
        _commit(n, p, 5)
        n.sdo[0x6065].raw = 777
        n.store()
        assert emu.stop(signal.SIGTERM, grace=10.0) == 0
        emu2 = start_emulator(*args)
        emulators.append(emu2)
        assert n.sdo[0x6065].raw == 777
        assert n.sdo[0x2103][1].raw == 5
        names = n.sdo[0x2101].raw.split(",")
        assert n.sdo[0x2103][2].raw == paramset.crc32([p[k] for k in names])
    finally:
        net.disconnect()


def _set_for(set_id: int) -> dict[str, float]:
    p = lens_params()
    p["Kpz"] *= 1.0 + 0.002 * set_id       # a distinct, stable set per id
    return p


def test_sigkill_during_save_leaves_old_or_new(emulators, tmp_path):
    group, port = unique_group()
    store = tmp_path / "kill.json"
    args = ("--node", "9", "--channel", group, "--port", str(port), "--store", str(store))
    rng = random.Random(4)
    saved: set[int] = set()
    net, (n,) = _master(group, port, 9)
    try:
        for it in range(1, 5):
            emu = start_emulator(*args)
            emulators.append(emu)
            back = n.sdo[0x2103][1].raw
            if store.exists():
                body = decode_store(store.read_bytes())      # never a torn file
                sid = body["controller"]["set_id"]
                assert sid in saved and sid == back
                names = body["controller"]["names"]
                assert body["controller"]["values"] == [_set_for(sid)[k] for k in names]
                assert body["controller"]["crc32"] == paramset.crc32(
                    body["controller"]["values"])
            _commit(n, _set_for(it), it)
            if it == 1:
                n.store()
                saved.add(1)
                emu.stop(signal.SIGKILL)
                continue
            saved.add(it)            # the kill may land before, during or after the save
            req = struct.pack("<BHBI", 0x23, 0x1010, 1, 0x65766173)
            net.send_message(0x609, req)
            time.sleep(rng.uniform(0.0, 0.004))
            os.kill(emu.proc.pid, signal.SIGKILL)
            emu.kill()
        leftovers = [p.name for p in tmp_path.iterdir() if p.name != store.name]
        assert all(name.endswith(".tmp") for name in leftovers)   # only killed saves
        emu = start_emulator(*args)                        # the restart cleans up
        emulators.append(emu)
        sid = decode_store(store.read_bytes())["controller"]["set_id"]
        assert n.sdo[0x2103][1].raw == sid and sid in saved
        assert [p.name for p in tmp_path.iterdir()] == [store.name]
    finally:
        net.disconnect()


def test_realtime_mode_runs_without_sync(emulators):
    group, port = unique_group()
    emu = start_emulator("--node", "8", "--mode", "realtime", "--cycle", "2ms", "--channel",
                         group, "--port", str(port))
    emulators.append(emu)
    assert emu.ready["mode"] == "realtime" and emu.ready["nodes"][0]["cycle_ratio"] == 20
    net, (n,) = _master(group, port, 8)
    try:
        t0 = time.monotonic()
        c0 = n.sdo[0x2400][1].raw
        assert wait_until(lambda: n.sdo[0x2400][1].raw > c0 + 50, 10.0)  # the pacer runs
        c1 = n.sdo[0x2400][1].raw
        t1 = time.monotonic()
        assert n.sdo[0x2400][4].raw == 0                 # without any SYNC
        assert n.sdo[0x2010][6].raw == 1
        # a late cycle counts one overrun and the schedule restarts: never a burst, so
        # no more cycles than periods of 2 ms went by, and no more overruns than cycles
        assert c1 - c0 <= (t1 - t0) / 2e-3 + 2
        assert n.sdo[0x2400][2].raw <= n.sdo[0x2400][1].raw
    finally:
        net.disconnect()
    assert emu.stop(signal.SIGTERM, grace=10.0) == 0


def test_config_file_and_precedence(tmp_path):
    from drive_emulator.cli import build_parser, config_from_args

    cfg_file = tmp_path / "drives.json"
    cfg_file.write_text(json.dumps({"interface": "virtual", "channel": "bench", "mode":
                                    "realtime", "cycle": "2ms",
                                    "nodes": [{"id": 3, "plant": "arm-onemass"},
                                              {"id": 4}], "store": str(tmp_path / "s.json")}))
    cfg = config_from_args(build_parser().parse_args(["--config", str(cfg_file),
                                                      "--mode", "lockstep"]))
    assert cfg.bus.interface == "virtual" and cfg.bus.channel == "bench"
    assert not cfg.realtime and cfg.cycle == 0.002                 # flag beats the file
    assert [(s.node_id, s.plant) for s in cfg.nodes] == [(3, "arm-onemass"), (4, "lens")]
    assert cfg.nodes[0].store.endswith("s.node3.json")
    from protocol.errors import ConfigError

    cfg_file.write_text(json.dumps({"nodez": []}))
    with pytest.raises(ConfigError, match="nodez"):
        config_from_args(build_parser().parse_args(["--config", str(cfg_file)]))


def test_bad_arguments_exit_2():
    r = subprocess.run(emulator_command() + ["--node", "300"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "node_id" in r.stderr
    r = subprocess.run(emulator_command() + ["--node", "5", "--cycle", "0.15ms"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "whole multiple" in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    r = subprocess.run(emulator_command() + ["--node", "5", "--cycle", "0.15ms", "--debug"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "Traceback" in r.stderr and "ConfigError" in r.stderr
    r = subprocess.run(emulator_command() + ["--node", "5", "--loss", "0.6"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "loss rate (=0.6) must be in [0, 0.5]" in r.stderr


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_loss_option_rehearses_a_bad_bus(emulators):
    """``drive-emulator --loss 0.05``: 5 % of the drive's frames lost each way, and a
    commissioning still ends accepted (SDO retries, the clock's counter checks)."""
    from protocol.bus import BusConfig
    from tuner.commissioning.options import CommissionOptions
    from tuner.master.bus import close_network, open_network
    from tuner.master.commission import commission

    group, port = unique_group()
    emu = start_emulator("--node", "5:lens", "--interface", "udp_multicast", "--channel",
                         group, "--port", str(port), "--cycle", "10ms", "--loss", "0.05",
                         "--loss-seed", "3")
    emulators.append(emu)
    assert emu.ready["loss"] == 0.05
    net = open_network(BusConfig("udp_multicast", group, port))
    try:
        res = commission(net, 5, CommissionOptions(model="declared", store=False,
                                                   sdo_timeout=0.1, sync_timeout=0.05))
    finally:
        close_network(net)
    assert res.status == "accepted", res.reason
    st = res.stats
    assert st["sdo_transfer_retries"] + st["lost_syncs"] + st["lost_reports"] > 0, st


def test_measurement_options_reach_the_drive(tmp_path):
    """--noise-std / --encoder-resolution / --torque-limit / --seed (flags over the file,
    per node in the file) configure the simulated sensor and actuator."""
    from drive_emulator.cli import build_node, build_parser, config_from_args

    cfg_file = tmp_path / "drives.json"
    cfg_file.write_text(json.dumps({"nodes": [
        {"id": 5, "plant": "lens", "noise_std": 0.01, "seed": 3},
        {"id": 6, "plant": "lens", "torque_limit": 0.5}]}))
    args = build_parser().parse_args(["--config", str(cfg_file), "--encoder-resolution",
                                      "0.02", "--interface", "virtual", "--channel", "x"])
    cfg = config_from_args(args)
    a, b = cfg.nodes
    assert (a.noise_std, a.seed, a.encoder_resolution, a.torque_limit) == (0.01, 3, 0.02,
                                                                           None)
    assert (b.noise_std, b.encoder_resolution, b.torque_limit) == (0.0, 0.02, 0.5)
    drive = build_node(a, None, False).drive.core
    sig = drive.advance(2000)       # disabled, at rest: the feedback is the sensor
    y = sig["position"]
    assert np.std(y) > 0.005                           # noisy feedback
    q = y / 0.02
    assert np.allclose(q, np.round(q), atol=1e-9)      # on the encoder grid
    args = build_parser().parse_args(["--node", "5", "--noise-std", "-1"])
    with pytest.raises(ConfigError):
        build_node(config_from_args(args).nodes[0], None, False)
