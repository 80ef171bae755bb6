"""tuner write / read / backup / restore against emulated drives on a virtual bus: the
params contract end to end, refusals with the drive's abort code, and the DCF round trip
backup -> restore defaults -> restore -> backup."""
import json
import time

import canopen
import pytest

from protocol.dcf import backup_entries
from tuner.master.configuration import dcf_node_id, read_dcf
from protocol.od import LOAD_SIGNATURE, OD, CobId
from protocol.paramset import ParamSet
from tuner.cli import main
from tuner.master.configuration import restore_plan

from support import lens_params

pytestmark = pytest.mark.bus


def bus(drives):
    return ["--interface", "virtual", "--channel", drives.bus_config.channel]


def lens_set(tau=0.006, prov=None):
    return ParamSet.from_mapping("lpp", lens_params(tau), prov or {"method": "lpp"})


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_write_then_read_gives_the_same_set(servotwin_virtual_drives, capsys, tmp_path):
    d = servotwin_virtual_drives("5:lens")
    f = tmp_path / "set.json"
    ps = lens_set(0.005, {"method": "lpp", "tau": 0.005})
    f.write_text(ps.to_json())
    rc, out, err = run(capsys, "write", f, "--node", 5, "--store", "--json", *bus(d))
    assert rc == 0, err
    r = json.loads(out)
    assert (r["set_id"], r["crc32"], r["stored"]) == (1, ps.crc_text, True)
    assert r["previous"] == {"set_id": 0, "crc32": None}
    node = d.nodes[0]
    assert node.values[(0x2103, 2)] == ps.crc32()
    assert node.store.load()["controller"]["values"] == list(ps.values)
    back = tmp_path / "back.json"
    rc, out, err = run(capsys, "read", "--node", 5, "-o", back, *bus(d))
    assert rc == 0, err
    got = ParamSet.from_json(back.read_text())
    assert got.values == ps.values and got.structure is ps.structure
    assert got.provenance["set_id"] == 1 and got.provenance["drive"] == 5
    # the file read back writes again (a second id), and stdout carries the same document
    rc, out, err = run(capsys, "write", back, "--node", 5, *bus(d))
    assert rc == 0 and "set id 2" in out
    rc, out, err = run(capsys, "read", "--node", 5, "--json", *bus(d))
    assert ParamSet.from_json(out).crc_text == ps.crc_text


def test_a_design_result_writes_directly(servotwin_virtual_drives, capsys, tmp_path):
    d = servotwin_virtual_drives("5:lens")
    rc, out, err = run(capsys, "design", "pzc", "--plant", "lens", "--tau", "0.006", "--json")
    assert rc == 0
    f = tmp_path / "design.json"
    f.write_text(out)
    rc, out, err = run(capsys, "write", f, "--node", 5, "--json", *bus(d))
    assert rc == 0, err
    assert json.loads(out)["params"]["provenance"]["method"] == "pzc"


def test_structure_mismatch_and_refused_sets_exit_2_and_change_nothing(
        servotwin_virtual_drives, capsys, tmp_path):
    d = servotwin_virtual_drives("5:lens")
    node = d.nodes[0]
    f = tmp_path / "good.json"
    f.write_text(lens_set().to_json())
    assert run(capsys, "write", f, "--node", 5, *bus(d))[0] == 0
    crc = node.values[(0x2103, 2)]
    pid = tmp_path / "pid.json"
    pid.write_text(ParamSet.from_mapping("pid", {"Kp": 1.0, "Ki": 0.0, "Kd": 0.0,
                                                 "alpha": 0.0, "beta": 0.0}).to_json())
    rc, out, err = run(capsys, "write", pid, "--node", 5, *bus(d))
    assert rc == 2 and "'pid' set" in err and "runs 'lpp'" in err and len(err.splitlines()) == 1
    # Table 1, tau = 2.2 ms: closed loop unstable on the declared model -> 0x08000020
    bad = tmp_path / "bad.json"
    bad.write_text(ParamSet.from_mapping("lpp", dict(
        Kpz=104.5798, az=1.2349, bz=-1.8977, cz=0.9021, dz=0.0, ez=0.0)).to_json())
    rc, out, err = run(capsys, "write", bad, "--node", 5, *bus(d))
    assert rc == 2 and "0x08000020" in err and "stays active" in err, err
    assert len(err.splitlines()) == 1
    assert node.values[(0x2103, 2)] == crc and node.values[(0x2103, 1)] == 1
    rc, out, err = run(capsys, "write", tmp_path / "none.json", "--node", 5, *bus(d))
    assert rc == 2 and "cannot be read" in err


def test_read_without_a_set_is_a_failure(servotwin_virtual_drives, capsys):
    d = servotwin_virtual_drives("5:lens")
    rc, out, err = run(capsys, "read", "--node", 5, *bus(d))
    assert rc == 1 and "no active controller set" in err


def _remote(drives, node_id):
    net = canopen.Network()
    net.connect(interface="virtual", channel=drives.bus_config.channel)
    from tuner.master.client import DriveClient

    return net, DriveClient(net, node_id)


def test_backup_restore_defaults_restore_backup_round_trip(servotwin_virtual_drives,
                                                            capsys, tmp_path):
    d = servotwin_virtual_drives("5:lens")
    node = d.nodes[0]
    net, cl = _remote(d, 5)
    try:
        # a configured drive: a set, heartbeat, a re-mapped TPDO4, profile, plant parameter
        cl.apply_set(7, lens_set().values)
        cl.write(0x1017, 0, 250)
        cl.write(0x1803, 1, 0x80000485)
        cl.write(0x1A03, 0, 0)
        cl.write(0x1A03, 1, 0x60640020)
        cl.write(0x1A03, 2, 0x606C0020)
        cl.write(0x1A03, 0, 2)
        cl.write(0x1803, 2, 10)
        cl.write(0x1803, 1, 0x00000485)
        cl.write(0x6081, 0, 12345)
        cl.write(0x2001, 3, 0.3)                                  # zeta of the lens
        first = tmp_path / "drive5.dcf"
        rc, out, err = run(capsys, "backup", "--node", 5, "-o", first, "--json", *bus(d))
        assert rc == 0, err
        r = json.loads(out)
        assert r["objects"] == len(read_dcf(first.read_text())) > 100
        assert r["set"]["set_id"] == 7
        # the DCF is a CiA 306 file canopen reads: values, commissioning section
        cod = canopen.import_od(str(first))
        assert cod.node_id == 5 == dcf_node_id(first.read_text())
        assert cod[0x1017].value == 250 and cod[0x1A03][1].value == 0x60640020
        assert cod[0x2103][1].value == 7 and cod[0x2001][3].value == 0.3
        assert "$NODEID+0x480" in first.read_text()              # relative COB-ID kept
        # restore defaults: 'load' + reset node
        boots = cl.boots_seen
        cl.write(0x1011, 1, LOAD_SIGNATURE)
        cl.nmt_reset()
        deadline = time.monotonic() + 5
        while cl.boots_seen == boots and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.values[(0x1017, 0)] == 1000 and node.values[(0x2103, 3)] == 0
        rc, out, err = run(capsys, "restore", first, "--node", 5, "--store", "--json",
                           *bus(d))
        assert rc == 0, err
        rep = json.loads(out)
        assert rep["ok"] and rep["differences"] == [] and rep["set_committed"]
        assert rep["stored"] and rep["writes"] > 0
        second = tmp_path / "again.dcf"
        assert run(capsys, "backup", "--node", 5, "-o", second, *bus(d))[0] == 0
        a, b = read_dcf(first.read_text()), read_dcf(second.read_text())
        assert a == b and len(a) == r["objects"]
        # a second restore has nothing to write
        rc, out, err = run(capsys, "restore", first, "--node", 5, "--json", *bus(d))
        assert rc == 0 and json.loads(out)["writes"] == 0
    finally:
        cl.close()
        net.disconnect()


def test_restore_refuses_a_dcf_of_another_drive(servotwin_virtual_drives, capsys,
                                                tmp_path):
    d = servotwin_virtual_drives("5:lens", "6:arm")
    f = tmp_path / "lens.dcf"
    assert run(capsys, "backup", "--node", 5, "-o", f, *bus(d))[0] == 0
    rc, out, err = run(capsys, "restore", f, "--node", 6, *bus(d))
    assert rc == 2 and "0x2000:1" in err and "nothing written" in err
    f.write_text("not a dcf")
    rc, out, err = run(capsys, "restore", f, "--node", 5, *bus(d))
    assert rc == 2 and "DCF" in err


def test_restore_plan_follows_the_cia301_pdo_procedure():
    cur = {(e.index, e.subindex): e.default_for(5) for e in backup_entries(OD, 3, 0)}
    tgt = dict(cur)
    tgt[(0x1A00, 1)] = 0x60640020
    tgt[(0x1A00, 0)] = 1
    tgt[(0x1800, 2)] = 5
    tgt[(0x1017, 0)] = 200
    tgt[(0x2001, 1)] = 4e5
    plan = restore_plan(tgt, cur)
    keys = [k for k, _ in plan]
    assert keys[0] == (0x1017, 0) and keys[1] == (0x2001, 1)
    assert plan[2:] == [((0x1800, 1), 0x185 | CobId.INVALID), ((0x1800, 2), 5),
                        ((0x1A00, 0), 0), ((0x1A00, 1), 0x60640020), ((0x1A00, 0), 1),
                        ((0x1800, 1), 0x185)]
    assert restore_plan(cur, cur) == []
    # a SYNC counter change zeroes the communication cycle first (CiA 301)
    cur[(0x1006, 0)] = 1000
    tgt = dict(cur, **{})
    tgt[(0x1019, 0)] = 8
    assert restore_plan(tgt, cur) == [((0x1006, 0), 0), ((0x1019, 0), 8),
                                      ((0x1006, 0), 1000)]
