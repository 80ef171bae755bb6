"""``params`` record from a real drive node's object dictionary (its SDO read path,
without the transport), and the CRC check of the active set."""
import pytest

from protocol import paramset
from protocol.errors import ProtocolError, SdoAbortError
from protocol.paramset import ParamSet, Structure
from tuner.service.params import ActiveSet, read_active_set, read_params, read_tpdo_layout

from support import lens_node, lens_pzc_params


class NodeUpload:
    """SDO upload served by the drive node's own SDO read (aborts as the drive sends)."""

    def __init__(self, node):
        self.node = node

    def upload(self, index, sub):
        try:
            return self.node.sdo_read(index, sub)
        except SdoAbortError as err:
            raise ProtocolError(f"abort 0x{err.code:08X}") from err


def test_params_of_a_drive_with_a_controller_set():
    p = lens_pzc_params()
    node = lens_node(params=p)
    node.power_on(0.0)
    rec = read_params(NodeUpload(node), "can0-5")
    assert rec["schema"] == "servotwin.drive-params/1" and rec["drive"] == "can0-5"
    doc = rec["active_set"]["params"]
    ps = ParamSet.from_dict(doc)          # the servotwin.params/1 contract, whole
    assert ps.structure is Structure.LPP and ps.as_mapping() == pytest.approx(p)
    assert rec["active_set"]["crc_ok"] is True
    assert rec["active_set"]["crc32"] == doc["crc32"] == paramset.crc_text(
        paramset.crc32(list(p.values())))
    assert doc["provenance"] == {"drive": "can0-5", "set_id": 0}
    assert rec["declared_model"]["name"] == "lens"
    assert rec["loop"]["plant"] == "lens" and rec["loop"]["variant"] == ""
    assert rec["loop"]["structure_name"] == "lpp" and rec["loop"]["cycle_ratio"] == 10
    assert rec["loop"]["heartbeat_ms"] == 1000


def test_active_set_crc_mismatch_is_visible():
    a = ActiveSet(1, 0x12345678, ("Kpz",), (1.0,))
    assert a.crc_ok is False
    assert ActiveSet(1, paramset.crc32([1.0]), ("Kpz",), (1.0,)).crc_ok


def test_a_drive_without_a_set_reads_empty():
    node = lens_node()
    node.power_on(0.0)
    a = read_active_set(NodeUpload(node))
    assert (a.set_id, a.values) == (0, ())


def test_tpdo_layout_read_back_follows_a_remapped_drive():
    from drive_emulator.node.device import Frame
    from tuner.service.decode import BusMonitor, DriveSample, TpdoLayout, outputs_of

    node = lens_node(params=lens_pzc_params())
    node.power_on(0.0)
    up = NodeUpload(node)
    assert read_tpdo_layout(up, 5) == TpdoLayout.from_od_defaults(5)
    # CiA 301 re-mapping: TPDO2 invalid -> only 0x60F4 -> valid; TPDO3 off
    for (i, s, v) in [(0x1801, 1, 0x80000285), (0x1A01, 0, 0), (0x1A01, 1, 0x60F40020),
                      (0x1A01, 0, 1), (0x1801, 1, 0x285), (0x1802, 1, 0x80000385)]:
        node.write_entry(node.od.entry(i, s), v)
    lay = read_tpdo_layout(up, 5)
    assert sorted(lay.pdos) == [0x185, 0x285] and lay.per_cycle == {0x185, 0x285}
    assert [k for k, _ in lay.pdos[0x285]] == [(0x60F4, 0)]
    # the monitor with that layout closes each cycle on two TPDOs
    m = BusMonitor("can0", layouts={5: lay})
    node.handle(Frame(0, bytes([1, 5])), 0.0)
    m.notify(0x705, b"\x05", 0.0)
    for k in range(1, 4):
        m.on_sync(k)
        frames = node.handle(Frame(0x80, b""), k * 1e-3)
        assert [f.can_id for f in frames] == [0x185, 0x285]
        out = [o for f in frames for o in m.notify(f.can_id, f.data, k * 1e-3)]
        (s,) = outputs_of(DriveSample, out)
        assert s.sample.following_error == node.values[(0x60F4, 0)]
        assert m.cycle_complete()
