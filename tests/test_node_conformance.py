"""Conformance with an independent master: the `canopen` library's RemoteNode and
BaseNode402 commission the emulated drive over a python-can `virtual` bus."""
from __future__ import annotations

import struct
import time
from pathlib import Path

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from drive_emulator.node.store import FileStore
from protocol import codecs, paramset
from protocol.od import DEVICE_TYPE, PRODUCT_CODE, VENDOR_ID, SdoAbort
from support import lens_params, make_node, open_bus, served, unique_channel

pytestmark = pytest.mark.bus

EDS = str(Path(__file__).resolve().parents[1] / "protocol" / "servotwin.eds")
NODE = 5


@pytest.fixture
def rig(no_leaks, tmp_path):
    ch = unique_channel()
    node = make_node(NODE, store=FileStore(tmp_path / "store.json"))
    nbus = open_bus(interface="virtual", channel=ch)
    runner = served(nbus, [node])
    net = canopen.Network(open_bus(interface="virtual", channel=ch))
    net.connect()
    drive = BaseNode402(NODE, EDS)
    net.add_node(drive)
    drive.sdo.RESPONSE_TIMEOUT = 2.0
    for attr in ("TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_SWITCH_STATE_FINAL",
                 "TIMEOUT_CHECK_TPDO", "TIMEOUT_SWITCH_OP_MODE"):
        setattr(drive, attr, 3.0)
    try:
        yield net, drive, node
    finally:
        net.sync.stop()
        net.disconnect()
        runner.stop()
        nbus.shutdown()
        assert runner.error is None, runner.error


def commit(drive: canopen.RemoteNode, params: dict[str, float], set_id: int) -> None:
    names = drive.sdo[0x2101].raw.split(",")
    for i, n in enumerate(names, 1):
        drive.sdo[0x2100][i].raw = params[n]
    drive.sdo[0x2102].raw = set_id


def test_identity_device_type_and_bootup(rig):
    net, drive, node = rig
    assert drive.sdo[0x1000].raw == DEVICE_TYPE == 0x00020192
    assert drive.sdo[0x1018][1].raw == VENDOR_ID
    assert drive.sdo[0x1018][2].raw == PRODUCT_CODE
    assert drive.sdo[0x1018][4].raw == NODE
    assert drive.sdo[0x1008].raw == "servotwin drive"
    drive.nmt.state = "RESET"                    # reset node: boot-up, then pre-operational
    drive.nmt.wait_for_bootup(3.0)
    drive.nmt.wait_for_heartbeat(3.0)
    assert drive.nmt.state == "PRE-OPERATIONAL"
    drive.sdo[0x1017].raw = 50
    drive.nmt.wait_for_heartbeat(2.0)
    t0 = time.monotonic()
    drive.nmt.wait_for_heartbeat(2.0)
    assert time.monotonic() - t0 < 1.5


def test_sdo_aborts_through_the_canopen_client(rig):
    net, drive, node = rig
    cases = [(lambda: drive.sdo.upload(0x5555, 0), SdoAbort.NO_OBJECT),
             (lambda: drive.sdo.upload(0x1018, 7), SdoAbort.NO_SUBINDEX),
             (lambda: drive.sdo.download(0x1000, 0, b"\0\0\0\0"), SdoAbort.READ_ONLY),
             (lambda: drive.sdo.download(0x1017, 0, b"\0\0\0\0"), SdoAbort.LENGTH_TOO_HIGH),
             (lambda: drive.sdo.download(0x2200, 2, struct.pack("<I", 0)),
              SdoAbort.VALUE_TOO_LOW),
             (lambda: drive.sdo.download(0x2200, 4, b"\x09"), SdoAbort.VALUE_TOO_HIGH),
             (lambda: drive.sdo.download(0x6060, 0, b"\x04"), SdoAbort.INVALID_VALUE),
             (lambda: drive.sdo.download(0x1010, 1, b"nope"), SdoAbort.CANNOT_STORE)]
    for call, code in cases:
        with pytest.raises(canopen.SdoAbortedError) as ei:
            call()
        assert ei.value.code == code, (hex(ei.value.code), hex(code))
    assert drive.sdo[0x2400][3].raw == len(cases)
    assert drive.sdo[0x2200][2].raw == 1000          # rejected writes changed nothing


def test_staged_set_commit_crc_and_refusals(rig):
    net, drive, node = rig
    p = lens_params()
    names = drive.sdo[0x2101].raw.split(",")
    assert drive.sdo[0x2103][3].raw == 0             # no factory set
    commit(drive, p, 7)
    vals = [p[n] for n in names]
    assert drive.sdo[0x2103][1].raw == 7
    assert drive.sdo[0x2103][2].raw == paramset.crc32(vals)
    assert [drive.sdo[0x2104][i].raw for i in range(1, len(vals) + 1)] == vals
    # the packed DOMAIN in one segmented transfer, then refusals leave the set untouched
    for bad, code in ((dict(p, az=float("nan")), SdoAbort.INVALID_VALUE),
                      (dict(p, Kpz=-1.0), SdoAbort.CANNOT_STORE),     # unstable
                      (dict(p, Kpz=p["Kpz"] * 40.0), SdoAbort.CANNOT_STORE)):
        drive.sdo[0x2106].raw = paramset.pack([bad[n] for n in names])
        with pytest.raises(canopen.SdoAbortedError) as ei:
            drive.sdo[0x2102].raw = 8
        assert ei.value.code == code
        assert drive.sdo[0x2103][1].raw == 7
        assert drive.sdo[0x2103][2].raw == paramset.crc32(vals)
    with pytest.raises(canopen.SdoAbortedError) as ei:
        drive.sdo[0x2106].raw = b"\0" * 8
    assert ei.value.code == SdoAbort.LENGTH_TOO_LOW
    # the same set by SDO block download (canopen's BlockDownloadStream), then commit
    blob = paramset.pack([p[n] for n in names])
    with drive.sdo.open(0x2106, 0, "wb", size=len(blob), block_transfer=True) as f:
        f.write(blob)
    drive.sdo[0x2102].raw = 9
    assert drive.sdo[0x2103][1].raw == 9
    assert drive.sdo[0x2103][2].raw == paramset.crc32(vals)


def _emcy_codes(net):
    codes = []
    net.subscribe(0x80 + NODE, lambda cid, data, ts: codes.append(
        struct.unpack_from("<H", bytes(data))[0]))
    return codes


def _wait(cond, timeout=3.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        time.sleep(0.01)
    return cond()


def test_enable_without_a_set_is_refused_visibly_by_sdo(rig):
    net, drive, node = rig
    codes = _emcy_codes(net)
    drive.sdo[0x6040].raw = 0x06
    drive.sdo[0x6040].raw = 0x07
    drive.sdo[0x6040].raw = 0x0F                     # the write is taken, the step refused
    sw = drive.sdo[0x6041].raw
    assert sw & 0x6F == 0x23 and sw & 0x80            # still switched on, warning bit 7
    assert drive.sdo[0x603F].raw == 0x6320            # CiA 301 "parameter error"
    assert _wait(lambda: 0x6320 in codes)
    drive.sdo[0x6040].raw = 0x0F                      # asked again: no second EMCY
    commit(drive, lens_params(), 1)                   # a set clears the warning
    assert not drive.sdo[0x6041].raw & 0x80 and drive.sdo[0x603F].raw == 0
    assert _wait(lambda: codes[-1:] == [0x0000]) and codes.count(0x6320) == 1
    drive.sdo[0x6040].raw = 0x0F
    assert drive.sdo[0x6041].raw & 0x6F == 0x27       # now it enables


def test_enable_without_a_set_is_refused_the_same_by_rpdo(rig):
    """canopen's BaseNode402 sends the controlword by RPDO once the PDOs are set up."""
    net, drive, node = rig
    codes = _emcy_codes(net)
    drive.sdo[0x1017].raw = 100
    drive.nmt.wait_for_heartbeat(3.0)
    drive.setup_402_state_machine()
    drive.nmt.state = "OPERATIONAL"
    net.sync.start(0.005)
    drive.op_mode = "PROFILED POSITION"
    drive.state = "SWITCHED ON"
    drive.TIMEOUT_SWITCH_STATE_FINAL = 0.5
    with pytest.raises(RuntimeError):
        drive.state = "OPERATION ENABLED"
    assert drive.state == "SWITCHED ON"
    assert _wait(lambda: 0x6320 in codes)
    net.sync.stop()                  # the SDO checks below need no SYNC traffic
    assert drive.sdo[0x603F].raw == 0x6320 and drive.sdo[0x6041].raw & 0x80


def _walk_to_operation_enabled(net, drive, mode: str) -> None:
    commit(drive, lens_params(), 1)
    drive.sdo[0x1017].raw = 100
    drive.nmt.wait_for_heartbeat(3.0)                # the master learns PRE-OPERATIONAL
    drive.setup_402_state_machine()                  # reads the PDO maps by SDO
    drive.nmt.state = "OPERATIONAL"
    net.sync.start(0.002)
    drive.op_mode = mode
    drive.state = "SWITCH ON DISABLED"
    drive.state = "OPERATION ENABLED"
    assert drive.state == "OPERATION ENABLED"


def test_read_pdo_maps(rig):
    net, drive, node = rig
    drive.tpdo.read()
    drive.rpdo.read()
    assert [v.index for v in drive.tpdo[1].map] == [0x6041, 0x6064, 0x2105]
    assert [v.index for v in drive.tpdo[2].map] == [0x60F4, 0x606C]
    assert [v.index for v in drive.rpdo[1].map] == [0x6040, 0x607A]
    assert drive.tpdo[1].trans_type == 1 and drive.tpdo[1].cob_id == 0x180 + NODE
    assert not drive.tpdo[4].enabled


def test_profile_position_move(rig):
    net, drive, node = rig
    _walk_to_operation_enabled(net, drive, "PROFILED POSITION")
    assert drive.op_mode == "PROFILED POSITION"
    drive.sdo[0x6081].raw = 20000                     # 200 um/s
    drive.sdo[0x6083].raw = 2_000_000                 # 20 mm/s^2
    drive.sdo[0x6084].raw = 2_000_000
    # RPDO1 carries controlword + target position: set the target in the master's map
    drive.rpdo[1]["Target position"].raw = 1000       # 10 um
    drive.controlword = 0x0F
    drive.controlword = 0x1F                          # new set-point
    deadline = time.monotonic() + 20
    acked = False
    while time.monotonic() < deadline:
        sw = drive.check_statusword()
        acked |= bool(sw & 0x1000)
        if acked and sw & 0x0400:
            break
    assert acked, "set-point acknowledge (bit 12) never seen"
    assert sw & 0x0400, "target reached (bit 10) never seen"
    drive.controlword = 0x0F
    pos = drive.tpdo_values[0x6064]
    assert abs(pos - 1000) <= 100                     # within the position window 0x6067
    assert drive.sdo[0x2400][1].raw > 10              # the cycles ran on SYNC


def test_cyclic_synchronous_position(rig):
    net, drive, node = rig
    drive.sdo[0x607A].raw = 0
    _walk_to_operation_enabled(net, drive, "CYCLIC SYNCHRONOUS POSITION")
    net.sync.stop()
    rpdo = drive.rpdo[1]
    tpdo = drive.tpdo[1]
    positions = []
    for k in range(120):                              # a ramp of 0.5 um per cycle, then hold
        target = min(k, 60) * 50
        rpdo["Target position"].raw = target
        rpdo["Controlword"].raw = 0x0F
        rpdo.transmit()
        net.sync.transmit()
        assert tpdo.wait_for_reception(3.0) is not None
        positions.append(tpdo["Position actual value"].raw)
    assert drive.statusword & 0x1000                  # drive follows the command value
    assert abs(positions[-1] - 3000) <= 20
    assert positions[30] > 500                        # it followed the ramp on the way


def test_quick_stop_and_fault_reset(rig):
    net, drive, node = rig
    _walk_to_operation_enabled(net, drive, "PROFILED POSITION")
    drive.controlword = 0x0B                          # quick stop (bit 2 low)
    deadline = time.monotonic() + 5
    while drive.state != "SWITCH ON DISABLED" and time.monotonic() < deadline:
        drive.check_statusword()
    assert drive.state == "SWITCH ON DISABLED"        # option code 2: stop, then disabled
    # following error fault: a 1-increment window faults at the first move
    drive.sdo[0x6065].raw = 1
    drive.sdo[0x6066].raw = 0
    drive.state = "OPERATION ENABLED"
    drive.rpdo[1]["Target position"].raw = 50000
    drive.controlword = 0x1F
    deadline = time.monotonic() + 5
    while not drive.is_faulted() and time.monotonic() < deadline:
        drive.check_statusword()
    assert drive.is_faulted()
    assert drive.sdo[0x603F].raw == 0x8611
    assert drive.sdo[0x1003][1].raw & 0xFFFF == 0x8611
    assert drive.sdo[0x1001].raw & 0x21 == 0x21
    drive.sdo[0x6065].raw = 0xFFFFFFFF
    drive.controlword = 0x00
    drive.controlword = 0x80                          # fault reset (rising edge)
    deadline = time.monotonic() + 3
    while drive.state != "SWITCH ON DISABLED" and time.monotonic() < deadline:
        drive.check_statusword()
    assert drive.state == "SWITCH ON DISABLED"
    assert drive.sdo[0x1001].raw == 0


def test_pdo_remapping_takes_effect_live(rig):
    net, drive, node = rig
    drive.tpdo.read()
    t4 = drive.tpdo[4]
    t4.clear()
    t4.add_variable(0x2400, 1)                        # cycles run
    t4.add_variable(0x2400, 4)                        # SYNC received
    t4.trans_type = 2                                 # every 2nd SYNC
    t4.cob_id = 0x480 + NODE
    t4.enabled = True
    t4.save()
    # mapping while the PDO is valid is refused per CiA 301
    with pytest.raises(canopen.SdoAbortedError) as ei:
        drive.sdo[0x1A03][1].raw = (0x2400 << 16) | (2 << 8) | 32
    assert ei.value.code == SdoAbort.DEVICE_STATE
    with pytest.raises(canopen.SdoAbortedError) as ei:   # too long: 3 x 32 bits + ...
        drive.sdo[0x1803][1].raw = 0x80000000 | (0x480 + NODE)
        drive.sdo[0x1A03][0].raw = 0
        for i in range(1, 4):
            drive.sdo[0x1A03][i].raw = (0x6064 << 16) | 32
        drive.sdo[0x1A03][0].raw = 3
        drive.sdo[0x1A03][3].raw = (0x1000 << 16) | 32
    assert ei.value.code == SdoAbort.PDO_LENGTH
    t4.save()                                         # back to the valid 2-entry map
    drive.nmt.state = "OPERATIONAL"
    got = []
    t4.add_callback(lambda m: got.append((m.map[0].raw, m.map[1].raw)))
    for _ in range(8):
        net.sync.transmit()
        time.sleep(0.01)
    deadline = time.monotonic() + 3
    while len(got) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(got) == 4
    assert [s for _, s in got] == sorted(s for _, s in got)
    assert got[-1][1] - got[0][1] == 6


def test_save_and_restore(rig):
    net, drive, node = rig
    p = lens_params()
    commit(drive, p, 42)
    drive.sdo[0x6065].raw = 1234
    drive.sdo[0x1017].raw = 200
    drive.store()                                     # 0x1010:1 'save'
    drive.sdo[0x6065].raw = 99                        # not saved
    drive.nmt.state = "RESET"
    drive.nmt.wait_for_bootup(3.0)
    assert drive.sdo[0x6065].raw == 1234
    assert drive.sdo[0x1017].raw == 200
    assert drive.sdo[0x2103][1].raw == 42
    names = drive.sdo[0x2101].raw.split(",")
    assert drive.sdo[0x2103][2].raw == paramset.crc32([p[n] for n in names])
    drive.restore()                                   # 0x1011:1 'load': defaults at reset
    assert drive.sdo[0x6065].raw == 1234              # ... not before
    drive.nmt.state = "RESET"
    drive.nmt.wait_for_bootup(3.0)
    assert drive.sdo[0x6065].raw == 0xFFFFFFFF
    assert drive.sdo[0x2103][1].raw == 0


def test_declared_model_and_recorder_block_upload(rig):
    net, drive, node = rig
    with drive.sdo.open(0x2002, 0, "rb") as f:
        model = codecs.decode_plant_model(f.read())
    assert model.name == "lens" and model.Ts == 1e-4
    assert drive.sdo[0x2000][1].raw == "lens"
    assert drive.sdo[0x2000][2].raw == ""                # empty string: segmented, size 0
    assert drive.sdo[0x2000][3].raw.split(",") == list(model.params)
    commit(drive, lens_params(), 3)
    drive.sdo[0x2200][1].raw = "reference,position,command"
    drive.sdo[0x2200][2].raw = 400
    drive.sdo[0x2200][4].raw = 0                      # trigger now
    drive.sdo[0x2200][5].raw = 1                      # arm
    drive.nmt.state = "OPERATIONAL"
    for _ in range(45):                               # 45 cycles x 10 samples
        net.sync.transmit()
    deadline = time.monotonic() + 5
    while drive.sdo[0x2200][6].raw != 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert drive.sdo[0x2200][6].raw == 3
    with drive.sdo.open(0x2201, 0, "rb", block_transfer=True) as f:
        blob = f.read()
    rec = codecs.RecorderData.decode(blob)
    assert rec.signals == ("reference", "position", "command")
    assert rec.data.shape == (400, 3)
    seg = drive.sdo.upload(0x2201, 0)                 # same DOMAIN by segmented upload
    assert seg == blob
