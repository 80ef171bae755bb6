"""The verify move and the excitation respect the drive's torque limit: the pure fit
(tuner.commissioning.move.within_torque) against a simulation of our own, and over CAN
a lens drive whose 0x6072 is set low."""
from __future__ import annotations

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError
from tuner.commissioning.design import controller, design_lpp_pzc
from tuner.commissioning.move import MoveSpec, peak_command, within_torque
from tuner.commissioning.options import default_move
from tuner.design import analysis as an
from tuner.design.discrete import zoh


def _peak_of_our_own(model, d, move: MoveSpec) -> float:
    plant = zoh(model)
    r = move.reference(model.Ts)
    res = an.simulate_loop(plant, controller(d.structure, d.params, plant.Ts), r)
    return float(np.max(np.abs(res.u)))


def test_a_move_inside_the_limit_is_unchanged_and_a_tight_limit_slows_it():
    m = get_model("lens")
    d = design_lpp_pzc(m, tau=0.006)
    move = default_move("lpp-pzc", m.Ts)
    pk = peak_command(m, d.structure, d.params, move)
    assert pk == pytest.approx(_peak_of_our_own(m, d, move), rel=1e-12)
    same, pk1, k = within_torque(m, d.structure, [d.params], move, 10 * pk)
    assert same == move and k == 1.0 and pk1 == pytest.approx(pk)
    # the lens is a spring: holding the distance takes distance / DC gain, the floor
    static = move.distance * float(m.den[-1] / m.num[-1])
    assert static < 0.9 * pk
    limit = 0.95 * pk / 0.8
    slow, pk2, k2 = within_torque(m, d.structure, [d.params], move, limit)
    assert k2 < 1.0 and slow.distance == move.distance
    assert static * (1 - 1e-6) <= pk2 <= 0.8 * limit * (1 + 1e-12)
    assert _peak_of_our_own(m, d, slow) == pytest.approx(pk2, rel=1e-9)
    assert slow.duration - slow.move_time == pytest.approx(move.duration - move.move_time)


def test_an_impossible_limit_is_one_clear_error():
    m = get_model("lens")
    d = design_lpp_pzc(m, tau=0.006)
    move = default_move("lpp-pzc", m.Ts)
    static = move.distance * float(m.den[-1] / m.num[-1])
    with pytest.raises(ConfigError, match="torque limit"):
        within_torque(m, d.structure, [d.params], move, 0.9 * static / 0.8)


@pytest.mark.bus
@pytest.mark.parametrize("max_torque", [480, 360])
def test_commissioning_reads_the_drives_max_torque(max_torque):
    """A lens drive whose 0x6072 is 48 % of rated (1 A): the verify move is slowed until
    its predicted peak stays inside 80 % of it, and the set is accepted; at 36 % even the
    holding command of the move is beyond it: one clear reason, the old set stays."""
    from test_master_inprocess import Bench, lens_node
    from tuner.commissioning.options import CommissionOptions
    from tuner.master.commission import commission

    from tuner.master.client import DriveClient
    b = Bench([lens_node()])
    try:
        DriveClient(b.net, 5).write(0x6072, 0, max_torque)     # as a user's master would
        res = commission(b.net, 5, CommissionOptions(model="declared", store=False))
    finally:
        b.close()
    limit = max_torque * 1000 / 1e6
    if max_torque == 480:
        assert res.status == "accepted", res.reason
        pred = next(s for s in res.steps if s.name == "predict").detail["torque"]
        assert pred["limit"] == pytest.approx(limit)
        assert pred["acceleration_factor"] < 1.0
        assert pred["peak_predicted"] <= 0.8 * limit
    else:
        assert res.status != "accepted"
        assert "torque limit" in res.reason and "0x6072" in res.reason, res.reason
        assert res.active.crc32 == res.previous.crc32

