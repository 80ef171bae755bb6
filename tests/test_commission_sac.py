"""``pfc-sac`` commissioning on the ``virtual`` bus, drive in-process: a paddle drive
simulating P1 while declaring the nominal P2, with a low-gain SAC set (Eq. 45, b = 2) as
its active set, is taken to the descriptor-designed PFC/SAC set, verified by the Sec. 5.4
square wave in CSP (vibratory input u_p and steady-state error of theta_1) and stored;
refusals (identify, a non-finite expert set, a refused initial PFC) leave the old set
active."""
from __future__ import annotations

import itertools
import json

import can
import numpy as np
import pytest

from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner
from drive_emulator.node.store import MemoryStore
from drive_emulator.sim.drive import DriveConfig
from protocol.bus import BusConfig
from protocol.catalog import PADDLE_VARIANTS
from protocol.errors import ConfigError
from tuner.design.pfc import paper_initial_pfc
from tuner.design.sac_design import sac_parameter_set
from tuner.master.bus import close_network, open_network
from tuner.master.client import DriveClient
from tuner.commissioning.options import CommissionOptions
from tuner.master.commission import commission

pytestmark = pytest.mark.bus

_chan = itertools.count()
INC = 1e5                     # increments per rad
K_CYCLE = 25                  # 50 ms communication cycle at Ts = 2 ms
LOW_GAIN = sac_parameter_set(*paper_initial_pfc(2.0))
NID = 7


def paddle_node(store: MemoryStore) -> DriveNode:
    """Simulates P1, declares P2 (with the minor PD loop), low-gain SAC set active."""
    p = PADDLE_VARIANTS["P1"]
    cfg = DriveConfig(plant="paddle", variant="P2", structure="sac", minor_pd=True,
                      overrides={"J2": p.J2, "K": p.K, "D2": p.D2}, cycle_ratio=K_CYCLE,
                      params=LOW_GAIN)
    return DriveNode(NodeConfig(NID, increments_per_unit=INC), servo_drive_factory(cfg),
                     store)


@pytest.fixture
def paddle():
    made = []

    def make():
        channel = f"sac-commission-{next(_chan)}"
        bus = can.Bus(interface="virtual", channel=channel)
        store = MemoryStore()
        runner = NodeRunner(bus, [paddle_node(store)]).start_thread()
        net = open_network(BusConfig("virtual", channel))
        made.append((net, runner, bus))
        return net, store
    yield make
    for net, runner, bus in made:
        close_network(net)
        runner.stop()
        bus.shutdown()


def test_pfc_sac_commissioning_accepted_stored_and_vibration_suppressed(paddle):
    net, store = paddle()
    old = DriveClient(net, NID).active_set()
    assert not old.empty
    res = commission(net, NID, CommissionOptions(method="pfc-sac", model="declared"))
    assert res.accepted, res.reason
    assert res.stored and store.load() is not None
    assert res.active.crc32 == res.committed.crc32 != old.crc32
    d = res.design
    assert d.info["pfc_status"] == "converged" and d.info["aspr_holds"]
    assert d.info["fit_percent"] > 98.0
    # uncompensated, y_p would settle at Gp(0)/Ga(0) of the command (design notes: 0.838)
    assert d.info["offset_ratio"] == pytest.approx(0.838, abs=0.005)
    assert res.predicted_square["steady_state_ratio"] == pytest.approx(1.0, rel=1e-9)
    before, after = res.square_before.metrics, res.square_after.metrics
    ratio = before.vibratory_rms / after.vibratory_rms
    # the declared P2's anti-resonance from its zeros is 11.74 rad/s (design notes); the drive's
    # P1 vibrates lower (anti-resonance 7.56 rad/s): the band is the baseline u_p peak
    verify = {s.name: s.detail for s in res.steps}["verify"]
    assert verify["w_antiresonance"] == pytest.approx(11.74, abs=0.01)
    assert 0.85 * 7.56 < after.w_band < 1.15 * 7.56
    assert before.w_band == after.w_band
    assert ratio >= 5.0, (before, after)
    assert after.max_steady_state_error <= 0.05, after
    # the compensation matters: the old set (no compensation) sits well off the command
    assert before.max_steady_state_error > after.max_steady_state_error
    assert {c.name for c in res.checks} == {"steady_state_error", "vibration_ratio"}
    assert all(c.passed for c in res.checks)
    d_json = json.loads(json.dumps(res.to_dict()))
    assert d_json["square_after"]["max_steady_state_error"] <= 0.05
    print(f"pfc-sac: vibratory u_p rms {before.vibratory_rms:.4g} -> "
          f"{after.vibratory_rms:.4g} (ratio {ratio:.2f}); steady-state error "
          f"{before.max_steady_state_error * 100:.2f} % -> "
          f"{after.max_steady_state_error * 100:.2f} %; wall {res.stats['wall_s']:.2f} s, "
          f"simulated {res.stats['simulated_s']:.1f} s")


def test_pfc_sac_refuses_identify_naming_the_method(paddle):
    with pytest.raises(ConfigError, match="pfc-sac"):
        CommissionOptions(method="pfc-sac", model="identify")
    net, _ = paddle()
    old = DriveClient(net, NID).active_set()
    res = commission(net, NID, CommissionOptions(model="identify"))   # method from 0x2101
    assert res.status == "failed"
    assert "pfc-sac" in res.reason and "identify" in res.reason
    assert res.active.crc32 == old.crc32


def test_pfc_sac_bad_designs_fail_with_the_old_set_active(paddle):
    net, store = paddle()
    old = DriveClient(net, NID).active_set()
    bad = dict(LOW_GAIN, sigma_1=float("nan"))
    res = commission(net, NID, CommissionOptions(method="pfc-sac", params=bad))
    assert res.status == "failed" and "sigma_1" in res.reason and "finite" in res.reason
    assert res.active.crc32 == old.crc32 and res.committed is None
    # an initial PFC that does not make Ga ASPR (b < 0: leading coefficient < 0) is
    # refused by the designer (Step 0c), not iterated
    res = commission(net, NID, CommissionOptions(method="pfc-sac",
                                                 pfc_initial=paper_initial_pfc(-2.0)))
    assert res.status == "failed" and "InitialPFCError" in res.reason
    assert "leading coefficient" in res.reason
    assert res.active.crc32 == old.crc32 and not res.stored and store.load() is None


def test_cli_commission_pfc_sac_json_and_report(paddle, tmp_path, capsys):
    from tuner.cli import main

    net, store = paddle()
    ch = net.bus.channel_info.split()[-1]          # 'Virtual bus channel <name>'
    rc = main(["commission", "--node", str(NID), "--method", "pfc-sac", "--json",
               "--no-baseline", "--no-store", "--sac-half-period", "10",
               "--interface", "virtual", "--channel", ch, "--report", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["status"] == "accepted", out["reason"]
    assert out["square_before"] is None and out["square_after"]["max_steady_state_error"] < 0.05
    assert out["predicted_square"]["steady_state_ratio"] == pytest.approx(1.0)
    assert (tmp_path / "node7_square.png").stat().st_size > 0
    md = (tmp_path / "summary.md").read_text()
    assert "square wave after" in md and "fitting rate" in md
    assert store.load() is None
    rc = main(["commission", "--node", str(NID), "--method", "pfc-sac", "--model",
               "identify", "--interface", "virtual", "--channel", ch])
    assert rc == 2 and "pfc-sac" in capsys.readouterr().err


def test_pfc_sac_failed_verification_rolls_back(paddle):
    net, store = paddle()
    old = DriveClient(net, NID).active_set()
    res = commission(net, NID, CommissionOptions(method="pfc-sac", sac_half_period_s=10.0,
                                                 sac_max_steady_state_error=1e-6))
    assert res.status == "rejected", res.reason
    assert "verification failed" in res.reason and "steady-state error" in res.reason
    assert "previous set restored" in res.reason
    assert res.committed.crc32 != old.crc32
    assert res.active.crc32 == old.crc32 and res.active.values == old.values
    assert not res.stored and store.load() is None


def test_pfc_sac_with_a_model_file_and_no_baseline(paddle, tmp_path):
    from protocol.plant import PlantModel

    net, _ = paddle()
    path = tmp_path / "paddle.json"
    path.write_text(DriveClient(net, NID).declared_model().to_json())
    model = PlantModel.from_json(path.read_text())
    res = commission(net, NID, CommissionOptions(method="pfc-sac", model=model,
                                                 baseline=False, store=False,
                                                 sac_half_period_s=10.0))
    assert res.accepted, res.reason
    assert res.model_source == "file" and res.square_before is None
    assert [c.name for c in res.checks] == ["steady_state_error"]
    # no baseline: the band is the declared anti-resonance (from the zeros)
    assert res.square_after.metrics.w_band == pytest.approx(11.74, abs=0.01)
    assert res.square_after.metrics.max_steady_state_error <= 0.05


# ------------------------------------------------------------------ pure parts
def test_sac_step_pure_parts():
    from protocol.errors import DesignError
    from protocol.plant import PlantModel
    from tuner.commissioning.sac import (square_metrics, square_wave, vibration_band,
                                       zero_antiresonance)

    Ts = 0.01
    t = np.arange(6000) * Ts
    u = 0.3 * np.sin(7.3 * t) + 0.05 * np.sin(3.0 * t)
    assert vibration_band(u, Ts, 11.74) == pytest.approx(7.3, abs=0.16)
    cmds = square_wave(1.0, 2)
    assert cmds == (1.0, -1.0)
    th = np.r_[np.full(3000, 0.9), np.full(3000, -1.02)]
    m = square_metrics(Ts, th, u, cmds, 30.0, 7.3)
    assert m.steady_state_errors == pytest.approx((0.1, 0.02))
    assert m.vibratory_rms == pytest.approx(0.3 / np.sqrt(2), rel=0.05)
    with pytest.raises(ConfigError, match="half periods"):
        square_metrics(Ts, th[:5000], u[:5000], cmds, 30.0, 7.3)
    with pytest.raises(ConfigError, match="amplitude"):
        square_wave(float("inf"), 2)
    one = PlantModel(name="no-zeros", Ts=Ts, num=(1.0,), den=(1.0, 1.0))
    with pytest.raises(DesignError, match="complex zero pair"):
        zero_antiresonance(one)
    with pytest.raises(ConfigError, match="sac_half_period_s"):
        CommissionOptions(method="pfc-sac", sac_half_period_s=0.0)
    with pytest.raises(ConfigError, match="sac_band"):
        CommissionOptions(method="pfc-sac", sac_band="guess")
