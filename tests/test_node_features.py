"""The node as an object-dictionary store: handlers registered once by the feature
modules, the indices named once in protocol.od, modes of operation as modules."""
from __future__ import annotations

import io
import struct
import tokenize
from pathlib import Path

import pytest

from drive_emulator.node.device import DriveNode, Frame, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.features.profile_position import ProfilePosition
from drive_emulator.sim.drive import DriveConfig
from protocol.od import OD, SUPPORTED_MODES, Index, SdoAbort
from support import lens_params, make_node

NODE_DIR = Path(__file__).resolve().parents[1] / "drive_emulator" / "node"


def _hex_index_literals(path: Path) -> list[tuple[int, str]]:
    """Hex number tokens (not strings or comments) that look like an OD index."""
    out = []
    toks = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
    for tok in toks:
        if tok.type == tokenize.NUMBER and tok.string.lower().startswith("0x"):
            v = int(tok.string, 16)
            if 0x1000 <= v <= 0x9FFF and (v in {int(i) for i in Index} or OD.object(v)):
                out.append((tok.start[0], tok.string))
    return out


def test_no_raw_object_indices_in_the_node():
    found = {str(p.relative_to(NODE_DIR)): hits for p in sorted(NODE_DIR.rglob("*.py"))
             if (hits := _hex_index_literals(p))}
    assert not found, f"name these indices in protocol.od.Index: {found}"


def test_every_index_of_the_table_is_named():
    named = {int(i) for i in Index}
    for o in OD.objects:
        base = o.index
        for pdo in (Index.RPDO_COMMUNICATION, Index.RPDO_MAPPING, Index.TPDO_COMMUNICATION,
                    Index.TPDO_MAPPING):
            if pdo <= o.index < pdo + 4:
                base = pdo
        assert base in named, hex(o.index)


def test_a_handler_has_one_owner():
    node = make_node(5)
    with pytest.raises(ValueError, match="0x6040"):
        node.add_write_callback(Index.CONTROLWORD, lambda e, v: [])
    with pytest.raises(ValueError, match="0x2400"):
        node.add_read_callback(Index.STATISTICS, lambda e: 0)


def _sdo(node: DriveNode, cmd: int, index: int, sub: int, payload: bytes) -> bytes:
    out = node.handle(Frame(0x605, struct.pack("<BHB", cmd, index, sub)
                            + payload.ljust(4, b"\0")), 0.0)
    return [f for f in out if f.can_id == 0x585][0].data


def test_modes_of_operation_are_modules():
    node = make_node(5, params=lens_params())
    node.power_on(0.0)
    assert node.read_entry(OD.entry(Index.SUPPORTED_MODES, 0)) == SUPPORTED_MODES
    cfg = DriveConfig(plant="lens", structure="lpp", cycle_ratio=10, params=lens_params())
    pp_only = DriveNode(NodeConfig(5, increments_per_unit=100.0), servo_drive_factory(cfg),
                        modes=(ProfilePosition,))
    pp_only.power_on(0.0)
    assert pp_only.read_entry(OD.entry(Index.SUPPORTED_MODES, 0)) == 0x1
    resp = _sdo(pp_only, 0x2F, Index.MODES_OF_OPERATION, 0, b"\x08")
    assert resp[0] == 0x80 and struct.unpack_from("<I", resp, 4)[0] == SdoAbort.INVALID_VALUE
    assert _sdo(pp_only, 0x2F, Index.MODES_OF_OPERATION, 0, b"\x01")[0] == 0x60
    with pytest.raises(ValueError, match="twice"):
        DriveNode(NodeConfig(5), servo_drive_factory(cfg),
                  modes=(ProfilePosition, ProfilePosition))
