"""End to end, in processes, on ``udp_multicast`` (own group and port): one
``drive-emulator`` process with a lens and an arm drive in lockstep; the tuner
commissions the lens by identification + LPP/PZC and the arm from its declared model
with PID/PZC, through the ``tuner`` CLI; both are verified and stored, with the
improvement the design predicts; ``tuner scan`` lists both."""
from __future__ import annotations

import json
import os

import pytest

from protocol.catalog import get_model
from protocol.launcher import EmulatorProcess
from protocol.paramset import ParamSet
from tuner.cli import main
from tuner.commissioning.design import design_lpp_pzc, design_pid_pzc

pytestmark = pytest.mark.bus

GROUP = f"239.74.{100 + os.getpid() % 100}.{1 + os.getpid() % 250}"
PORT = 41000 + os.getpid() % 4000


@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    lens = design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params
    arm = design_pid_pzc(get_model("arm"), -200.0, pzc=False).params
    cfg = {"interface": "udp_multicast", "channel": GROUP, "port": PORT,
           "mode": "lockstep", "cycle": "10ms",
           "nodes": [{"id": 5, "plant": "lens", "structure": "lpp", "store": "lens.json",
                      "params": ParamSet.from_mapping("lpp", lens).to_dict()},
                     {"id": 6, "plant": "arm", "structure": "pid", "store": "arm.json",
                      "params": ParamSet.from_mapping("pid", arm).to_dict()}]}
    tmp = tmp_path_factory.mktemp("e2e")
    with EmulatorProcess(config=cfg, workdir=tmp) as emu:
        yield emu, tmp
    assert not emu.running                       # stopped, nothing left behind


def _bus_args() -> list[str]:
    return ["--interface", "udp_multicast", "--channel", GROUP, "--port", str(PORT)]


def test_scan_lists_both(emulator, capsys):
    assert main(["scan", "--json", "--listen", "0.3"] + _bus_args()) == 0
    r = json.loads(capsys.readouterr().out)
    assert [(n["node_id"], n["plant"], n["structure"]) for n in r["nodes"]] == \
        [(5, "lens", "lpp"), (6, "arm", "pid")]


def test_lens_identify_lpp_pzc(emulator, capsys, tmp_path):
    emu, wd = emulator
    rc = main(["commission", "--node", "5", "--model", "identify", "--json",
               "--report", str(tmp_path / "rep")] + _bus_args())
    d = json.loads(capsys.readouterr().out)
    assert rc == 0, d["reason"]
    assert d["status"] == "accepted" and d["stored"]
    f = d["identification"]["resonances_hz"][0]
    assert abs(f - 60.0) / 60.0 < 0.02
    before, after = d["before"]["metrics"], d["after"]["metrics"]
    assert 7.0 < before["overshoot_pct"] < 9.5           # about 8 % (no feedforward)
    assert after["overshoot_pct"] < 0.5
    assert d["predicted_after"]["overshoot_pct"] < 0.5
    assert d["after"]["prediction_error"] < 0.01
    stored = json.loads((wd / "lens.json").read_text())
    assert stored["body"]["controller"]["crc32"] == int(d["active"]["crc32"], 16)
    for name in ("node5_frf.png", "node5_poles.png", "node5_response.png", "summary.md"):
        assert (tmp_path / "rep" / name).stat().st_size > 0


def test_arm_declared_pid_pzc(emulator, capsys):
    rc = main(["commission", "--node", "6", "--model", "declared", "--json", "--pole", "-200",
               "--no-loop-margins",
               "--min-vibration-ratio", "5", "--max-overshoot", "10"] + _bus_args())
    d = json.loads(capsys.readouterr().out)
    assert rc == 0, d["reason"]
    rv_b = d["before"]["metrics"]["residual_vibration"]
    rv_a = d["after"]["metrics"]["residual_vibration"]
    assert rv_b / rv_a >= 5.0
    assert d["predicted_before"]["residual_vibration"] / \
        d["predicted_after"]["residual_vibration"] > 5.0


def test_recommission_tuned_lens_with_frame_loss(emulator):
    """The lens, already tuned and stored, is commissioned again (no restart) through a
    bus that drops 5 % of the tuner's frames."""
    from protocol.bus import BusConfig
    from tuner.master.bus import LossyBus, close_network, open_network
    from tuner.commissioning.options import CommissionOptions
    from tuner.master.commission import commission

    net = open_network(BusConfig("udp_multicast", GROUP, PORT),
                       lambda b: LossyBus(b, 0.05, seed=11))
    try:
        res = commission(net, 5, CommissionOptions(tau=0.006, sdo_timeout=0.1,
                                                   sync_timeout=0.1, retries=8))
        dropped = net.bus.dropped_sent + net.bus.dropped_received
    finally:
        close_network(net)
    assert res.status == "accepted", res.reason
    assert res.before.metrics.overshoot_pct < 0.5          # it was tuned already
    assert res.active.set_id == res.previous.set_id + 1
    assert dropped > 20


def test_reboot_mid_commissioning_in_processes(emulator):
    """NMT reset node while the tuner verifies: it stops with a clear message and the
    drive is back with its stored set."""
    from protocol.bus import BusConfig
    from tuner.master.bus import close_network, open_network
    from tuner.master.client import DriveClient
    from tuner.commissioning.options import CommissionOptions
    from tuner.master.commission import commission

    net = open_network(BusConfig("udp_multicast", GROUP, PORT))
    try:
        stored = DriveClient(net, 5).active_set()

        def progress(step: str, msg: str) -> None:
            if step == "verify" and msg == "start":
                net.send_message(0x000, bytes([0x81, 5]))

        res = commission(net, 5, CommissionOptions(tau=0.0065), progress)
    finally:
        close_network(net)
    assert res.status == "failed"
    assert "rebooted" in res.reason
    assert res.active.crc32 == stored.crc32
