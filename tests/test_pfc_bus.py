"""PFC/SAC over the bus: a paddle drive whose plant is P1 or P3 while the tuner
designs on the declared nominal P2 receives the SAC set with the LMI-designed PFC by
commit, runs the square wave of Sec. 5.4 in CSP under lockstep SYNC, and its recorder
data show the suppression of the vibratory input u_p against a low-gain PFC (Eq. 45,
b = 2) committed to a second drive on the same bus.
"""
from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from drive_emulator.control.sac import SACParams, simulate_sac_discrete
from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner
from drive_emulator.node.store import MemoryStore
from drive_emulator.sim.drive import DriveConfig
from protocol.bus import BusConfig
from protocol.catalog import PADDLE_VARIANTS, PaddleParams
from protocol.od import ModeOfOperation, RecorderTrigger
from tuner.design.pfc import PFCDesigner, paper_desired_model, paper_initial_pfc
from tuner.design.sac_design import antiresonance, sac_parameter_set, vibratory_rms
from tuner.master.bus import close_network, open_network
from tuner.master.client import DriveClient

pytestmark = pytest.mark.bus

_chan = itertools.count()
INC = 1e5                 # increments per rad
K_CYCLE = 25              # 50 ms communication cycle at Ts = 2 ms
HALF_PERIOD_S = 25.0      # square wave of period 50 s (Sec. 5.4)
N_HALF = 4                # 100 s, the window the design notes' ratios are measured over
DECIMATION = 5            # record u_p at 100 Hz (anti-resonances 1.2-2.5 Hz)
MIN_RATIO = {"P1": 5.0, "P3": 3.0}


def paddle_node(nid: int, variant: str) -> DriveNode:
    """A paddle drive simulating ``variant`` but declaring the nominal P2."""
    p = PADDLE_VARIANTS[variant]
    cfg = DriveConfig(plant="paddle", variant="P2", structure="sac", minor_pd=True,
                      overrides={"J2": p.J2, "K": p.K, "D2": p.D2}, cycle_ratio=K_CYCLE)
    return DriveNode(NodeConfig(nid, increments_per_unit=INC), servo_drive_factory(cfg),
                     MemoryStore())


@pytest.fixture
def paddle_bus():
    made = []

    def make(variant: str):
        channel = f"pfc-bus-{next(_chan)}"
        bus = can.Bus(interface="virtual", channel=channel)
        nodes = [paddle_node(7, variant), paddle_node(8, variant)]
        runner = NodeRunner(bus, nodes).start_thread()
        net = open_network(BusConfig("virtual", channel))
        made.append((net, runner, bus))
        return net
    yield make
    for net, runner, bus in made:
        close_network(net)
        runner.stop()
        bus.shutdown()


@pytest.mark.parametrize("variant", ["P1", "P3"])
def test_designed_pfc_committed_over_the_bus_suppresses_vibratory_input(paddle_bus,
                                                                         variant):
    net = paddle_bus(variant)
    low, designed = DriveClient(net, 7), DriveClient(net, 8)

    # design on what the drive declares (the nominal P2 with its minor PD loop)
    model = designed.declared_model()
    gp_num, gp_den = model.tf(0)
    res = PFCDesigner("descriptor").design(gp_num, gp_den, *paper_desired_model(),
                                           *paper_initial_pfc())
    assert res.status == "converged" and res.certificate.holds
    sets = {7: sac_parameter_set(*paper_initial_pfc(2.0)),
            8: sac_parameter_set(res.num, res.den)}

    # one lease of the bus clock: drive 8 counts the cycles, drive 7 runs every SYNC too
    sync = net.clock.lease(designed, cycle=K_CYCLE * 2e-3)
    low.nmt_start()
    length = int(N_HALF * HALF_PERIOD_S / (2e-3 * DECIMATION))
    for cl, set_id in ((low, 101), (designed, 102)):
        names = cl.loop_config().param_names
        active = cl.apply_set(set_id, [sets[cl.node_id][n] for n in names])
        assert active.set_id == set_id
        cl.recorder_configure(["u_p", "theta_1"], length, DECIMATION, RecorderTrigger.NOW)
        cl.write(0x607A, 0, int(INC))
        cl.recorder_arm()
        cl.enable(ModeOfOperation.CYCLIC_SYNC_POSITION)
    for half in range(N_HALF):
        if half:
            for cl in (low, designed):
                cl.write(0x607A, 0, int(INC * (-1) ** half))
        sync.advance(int(HALF_PERIOD_S / (K_CYCLE * 2e-3)))
    rec = {cl.node_id: cl.recorder_upload() for cl in (low, designed)}
    sync.close()

    p = PADDLE_VARIANTS[variant]
    w_a = antiresonance(p.J2, p.K)
    Ts_rec = 2e-3 * DECIMATION
    vib = {nid: vibratory_rms(r.column("u_p"), Ts_rec, w_a) for nid, r in rec.items()}
    assert all(np.all(np.isfinite(r.column("u_p"))) for r in rec.values())
    ratio = vib[7] / vib[8]
    assert ratio >= MIN_RATIO[variant], (variant, vib)

    # the drive ran the same law as the pure 2 ms simulation of the SAC module
    plant = PaddleParams(**{**p.__dict__})
    sim = {nid: simulate_sac_discrete(SACParams.from_dict(s), plant,
                                      t_end=N_HALF * HALF_PERIOD_S)
           for nid, s in sets.items()}
    sim_ratio = (vibratory_rms(sim[7].u_p[::DECIMATION], Ts_rec, w_a)
                 / vibratory_rms(sim[8].u_p[::DECIMATION], Ts_rec, w_a))
    print(f"{variant}: vibratory u_p rms low-gain {vib[7]:.4g}, designed {vib[8]:.4g}, "
          f"ratio {ratio:.2f} on the drive, {sim_ratio:.2f} in the pure simulation")
    assert ratio == pytest.approx(sim_ratio, rel=0.05)
    # theta_1 follows the square wave at the SAC's steady-state offset, not diverging
    th = rec[8].column("theta_1")
    assert 0.5 < th[int(0.95 * length / N_HALF)] < 1.2
