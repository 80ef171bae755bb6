"""Jobs on different drives of one bus share the one bus clock: two and three lens drives
commissioned at once give exactly the results they give one after the other, and the
bus has one SYNC producer only."""
from __future__ import annotations

import contextlib
import threading

import pytest

from drive_emulator.cli import NodeSpec, build_node
from protocol.bus import BusConfig
from protocol.catalog import get_model
from tuner.commissioning.design import design_lpp_pzc
from tuner.commissioning.options import CommissionOptions
from tuner.master.bus import close_network, open_network
from tuner.master.commission import commission

from support import open_bus, served, unique_channel

pytestmark = pytest.mark.bus

OPTS = CommissionOptions(model="declared", store=False)
#: the factory set: LPP tau = 6 ms without feedforward (about 8 % overshoot)
FACTORY = design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params


@contextlib.contextmanager
def lens_bus(ids):
    """Lens drives ``ids`` (10 ms cycle) in-process on a fresh virtual channel and the
    tuner's network on it."""
    ch = unique_channel()
    nodes = [build_node(NodeSpec(n, "lens", params=FACTORY), 1e-2, False) for n in ids]
    runner = served(open_bus("virtual", ch), nodes)
    net = open_network(BusConfig("virtual", ch))
    try:
        yield net
    finally:
        close_network(net)
        runner.stop()
        runner.bus.shutdown()
    assert runner.error is None


def fingerprint(res):
    """What a job found, designed, committed and measured (equal means the same job)."""
    return {
        "status": res.status, "reason": res.reason,
        "design": tuple(res.design.values(res.loop.param_names)),
        "committed": res.committed.crc32,
        "before": res.before.metrics, "after": res.after.metrics,
        "before_y": tuple(res.before.y), "after_y": tuple(res.after.y),
        "cycles_run": res.stats["cycles_run"],
    }


def sequential(ids):
    with lens_bus(ids) as net:
        out = {n: commission(net, n, OPTS) for n in ids}
        return out, net.clock.stats.sent


def concurrent(ids):
    with lens_bus(ids) as net:
        return _at_once(net, ids), net.clock.stats.sent


def _at_once(net, ids):
    out: dict[int, object] = {}
    errors: list[BaseException] = []
    start = threading.Barrier(len(ids))

    def job(n):
        try:
            start.wait(10)
            out[n] = commission(net, n, OPTS)
        except BaseException as err:  # noqa: BLE001 - reported by the test
            errors.append(err)

    threads = [threading.Thread(target=job, args=(n,)) for n in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not errors, errors
    assert not any(t.is_alive() for t in threads)
    return out


@pytest.mark.parametrize("ids", [(5, 6), (5, 6, 7)], ids=["two", "three"])
def test_lens_drives_tuned_at_once_match_one_by_one(no_leaks, ids):
    seq, seq_syncs = sequential(ids)
    con, con_syncs = concurrent(ids)
    for n in ids:
        assert con[n].status == "accepted", (n, con[n].reason)
        assert fingerprint(con[n]) == fingerprint(seq[n]), n
    # the jobs shared the cycles: the bus ran fewer SYNCs at once than one after the other
    assert con_syncs < seq_syncs
    print(f"\n{len(ids)} lens jobs: {seq_syncs} SYNCs one by one, {con_syncs} at once")
