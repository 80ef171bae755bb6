"""The velocity and torque modes through an independent master: the `canopen` library's
BaseNode402 runs profile velocity (3), cyclic synchronous velocity (9) and torque (10)
on a lockstep drive (one cycle per SYNC, the SYNCs sent by the test), the one-mass arm
Gp / (s (T0 s + 1)) with a position PID and its own velocity-pi set."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from drive_emulator.sim.switches import AxisSwitches
from drive_emulator.testing import LockstepSync
from protocol.catalog import get_model
from protocol.od import SUPPORTED_MODES, SdoAbort
from support import (arm_pid_params, arm_velocity_params, make_node, open_bus, served,
                     unique_channel)

pytestmark = pytest.mark.bus

EDS = str(Path(__file__).resolve().parents[1] / "protocol" / "servotwin.eds")
NODE = 6
INC = 100.0                    # increments per rad (make_node)
CYCLE = 5e-3                   # 10 samples of 500 us per SYNC
TAU = 0.01                     # the velocity loop's time constant (arm_velocity_params)


#: the axis switches of the homing tests [rad]: limit switches at -0.5 and 0.8, an index
#: pulse every 0.3 rad from 0.1 (-0.2, 0.1, 0.4, 0.7 between the switches)
SWITCHES = AxisSwitches(negative=-0.5, positive=0.8, index=0.1, period=0.3)


@pytest.fixture
def arm(no_leaks, request):
    ch = unique_channel()
    switches = getattr(request, "param", AxisSwitches())
    node = make_node(NODE, plant="arm-onemass", structure="pid", switches=switches)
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


def commit(drive, staged: int, params: dict[str, float], set_id: int) -> None:
    """Write a set entry by entry into ``staged`` (0x2100 / 0x2110), commit it."""
    names = drive.sdo[staged + 1].raw.split(",")
    for i, n in enumerate(names, 1):
        drive.sdo[staged][i].raw = params[n]
    drive.sdo[staged + 2].raw = set_id


def _map(pdo, *objects) -> None:
    pdo.clear()
    for o in objects:
        pdo.add_variable(*o) if isinstance(o, tuple) else pdo.add_variable(o)
    pdo.trans_type = 1
    pdo.enabled = True
    pdo.save()


def _enable(net, drive, mode: str, tpdo3: tuple = (0x606B, 0x6077, 0x6074)) -> None:
    """Both sets, RPDO2 = target velocity + target torque + torque offset, TPDO3 =
    velocity demand + torque actual + torque demand, TPDO4 = the SYNC count, then
    OPERATION ENABLED in ``mode`` with SYNCs on; the test steps the cycles itself after
    that."""
    commit(drive, 0x2100, arm_pid_params(), 1)
    commit(drive, 0x2110, arm_velocity_params(TAU), 2)
    drive.rpdo.read()
    drive.tpdo.read()
    _map(drive.rpdo[2], 0x60FF, 0x6071, 0x60B2)
    _map(drive.tpdo[3], *tpdo3)
    _map(drive.tpdo[4], (0x2400, 4))
    drive.sdo[0x1017].raw = 100
    drive.nmt.wait_for_heartbeat(3.0)
    drive.setup_402_state_machine()
    drive.nmt.state = "OPERATIONAL"
    net.sync.start(0.005)
    drive.op_mode = mode
    drive.state = "SWITCH ON DISABLED"
    drive.state = "OPERATION ENABLED"
    assert drive.state == "OPERATION ENABLED" and drive.op_mode == mode
    net.sync.stop()
    drive.cycles = _Cycles(drive)


class _Cycles:
    """The TPDO values of each cycle. TPDO4 carries the drive's SYNC count (0x2400:4)
    and is the last one the drive sends on a SYNC: its callback files the values of
    TPDO1-4 under that count."""

    def __init__(self, drive) -> None:
        self.lock = threading.Lock()
        self.values: dict[int, int] = {}
        self.by_sync: dict[int, dict[int, int]] = {}
        self.last = drive.sdo[0x2400][4].raw
        for n in (1, 2, 3, 4):
            drive.tpdo[n].add_callback(self._got)

    def _got(self, m) -> None:
        with self.lock:
            self.values.update({v.index: v.raw for v in m.map if v.index != 0x2400})
            if m.map[0].index == 0x2400:
                self.by_sync[m.map[0].raw] = dict(self.values)

    def next(self) -> dict[int, int]:
        """The values of the SYNC after the last one returned."""
        self.last += 1
        deadline = time.monotonic() + 3.0
        while True:
            with self.lock:
                if self.last in self.by_sync:
                    return self.by_sync[self.last]
            assert time.monotonic() < deadline, f"no TPDO4 for SYNC {self.last}"
            time.sleep(0.0005)


def _cycle(net, drive, rpdo2: dict[int, int] | None = None) -> dict[int, int]:
    """One SYNC (after RPDO2 with ``rpdo2``): the TPDO values of that cycle."""
    if rpdo2:
        for index, value in rpdo2.items():
            [v for v in drive.rpdo[2].map if v.index == index][0].raw = value
        drive.rpdo[2].transmit()
    net.sync.transmit()
    return drive.cycles.next()


def test_supported_modes_and_the_velocity_set_objects(arm):
    net, drive, node = arm
    assert drive.sdo[0x6502].raw == SUPPORTED_MODES == 0b11_1110_0101   # 1 3 6 7 8 9 10
    for mode in ("PROFILED POSITION", "PROFILED VELOCITY", "HOMING", "INTERPOLATED POSITION",
                 "CYCLIC SYNCHRONOUS POSITION",
                 "CYCLIC SYNCHRONOUS VELOCITY", "CYCLIC SYNCHRONOUS TORQUE"):
        assert drive.is_op_mode_supported(mode)
    assert drive.sdo[0x2010][9].raw == 4 and drive.sdo[0x2010][10].raw == "velocity-pi"
    assert drive.sdo[0x2111].raw == "Kp,Ki"
    p = arm_velocity_params(TAU)
    cases = [(lambda: drive.sdo.download(0x6060, 0, b"\x04"), SdoAbort.INVALID_VALUE),
             (lambda: drive.sdo.upload(0x2110, 3), SdoAbort.NO_SUBINDEX),
             (lambda: commit(drive, 0x2110, dict(p, Kp=float("nan")), 3),
              SdoAbort.INVALID_VALUE),
             (lambda: commit(drive, 0x2110, dict(p, Kp=-p["Kp"]), 3),      # Kp > 0
              SdoAbort.INVALID_VALUE),
             (lambda: commit(drive, 0x2110, dict(p, Kp=100 * p["Kp"]), 3),  # unstable
              SdoAbort.CANNOT_STORE)]
    for call, code in cases:
        with pytest.raises(canopen.SdoAbortedError) as ei:
            call()
        assert ei.value.code == code, (hex(ei.value.code), hex(code))
    assert drive.sdo[0x2113][1].raw == 0            # nothing committed by the refusals


def test_profile_velocity_step_reaches_the_target_within_the_window(arm):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5                       # velocity window 0.05 rad/s
    drive.sdo[0x606E].raw = 10                      # ... for 10 ms
    drive.sdo[0x606F].raw = 2                       # speed = 0 below 0.02 rad/s
    drive.sdo[0x6083].raw = 20000                   # 200 rad/s^2: a 10 ms ramp to 2 rad/s
    drive.sdo[0x6084].raw = 10000
    _enable(net, drive, "PROFILED VELOCITY")
    assert _cycle(net, drive)[0x6041] & 0x1000       # speed = 0 at rest
    target = 200                                     # 2 rad/s
    rows = [_cycle(net, drive, {0x60FF: target})]
    while not rows[-1][0x6041] & 0x0400 and len(rows) < 100:
        rows.append(_cycle(net, drive))
    reached = len(rows)
    for _ in range(20):
        rows.append(_cycle(net, drive))
    v = [r[0x606C] for r in rows]
    rise = next(k for k, x in enumerate(v) if x >= 0.9 * target) + 1
    # the demand ramps in 10 ms, the loop follows with tau = 10 ms: target reached in
    # ramp + a few tau, and it stays within the window
    assert rows[1][0x606B] > 0 and rows[-1][0x606B] == target
    assert rise * CYCLE <= 0.01 + 3 * TAU, rise
    assert reached * CYCLE <= 0.01 + 6 * TAU + 0.01, reached
    assert all(abs(x - target) <= 5 for x in v[reached:]), v[reached:]
    assert all(r[0x6041] & 0x0400 for r in rows[reached:])
    assert not rows[-1][0x6041] & 0x1000             # moving: speed = 0 is off
    # position keeps integrating the velocity (0x6064 in increments)
    assert rows[-1][0x6064] > rows[reached][0x6064] + 0.9 * target * 19 * CYCLE
    # back to 0 on 0x6084: half the acceleration, twice the ramp time
    rows = [_cycle(net, drive, {0x60FF: 0})]
    while not rows[-1][0x6041] & 0x1000 and len(rows) < 100:
        rows.append(_cycle(net, drive))
    assert rows[-1][0x6041] & 0x1000 and abs(rows[-1][0x606C]) <= 2
    assert len(rows) * CYCLE >= target / 10000 - CYCLE


def test_cyclic_synchronous_velocity_follows_target_plus_offset(arm):
    net, drive, node = arm
    drive.sdo[0x60B1].raw = 50                       # velocity offset 0.5 rad/s
    _enable(net, drive, "CYCLIC SYNCHRONOUS VELOCITY")
    rows = [_cycle(net, drive, {0x60FF: min(k, 20) * 5}) for k in range(80)]
    assert rows[-1][0x6041] & 0x1000                 # the drive follows the command value
    assert rows[-1][0x606B] == 150
    assert abs(rows[-1][0x606C] - 150) <= 2
    # the demand is a ramp of 1 rad/s^2 per cycle: the loop lags by about tau
    assert abs(rows[10][0x606C] - rows[10][0x606B]) <= 5 * 1000 * TAU + 5


def test_cyclic_synchronous_torque_gives_the_torque_demanded(arm):
    net, drive, node = arm
    drive.sdo[0x6072].raw = 40                       # max torque 4 % of 0x6076
    _enable(net, drive, "CYCLIC SYNCHRONOUS TORQUE")
    gp = get_model("arm-onemass").params["Gp"]
    demanded = 25                                    # 2.5 % of the rated torque (1 cmd)
    rows = [_cycle(net, drive, {0x6071: demanded}) for _ in range(300)]
    last = rows[-1]
    assert last[0x6074] == demanded and last[0x6077] == demanded
    assert not last[0x6041] & 0x0800
    # at 1.5 s = 7 T0 the one-mass arm turns at Gp u [rad/s]
    v_expected = gp * demanded / 1000 * INC
    assert abs(last[0x606C] - v_expected) <= 0.01 * v_expected, (last[0x606C], v_expected)
    # the torque offset adds; max torque 0x6072 clips the sum, bit 11 shows it
    rows = [_cycle(net, drive, {0x6071: demanded, 0x60B2: 30}) for _ in range(3)]
    assert rows[-1][0x6074] == 40 and rows[-1][0x6077] == 40
    assert rows[-1][0x6041] & 0x0800
    # a quick stop out of torque mode stops the axis on 0x6085 on the position loop,
    # then (option code 2) disables at standstill
    drive.sdo[0x6085].raw = 10000                   # 100 rad/s^2
    drive.rpdo[1]["Controlword"].raw = 0x0B
    drive.rpdo[1].transmit()
    drive.sdo[0x6072].raw = 0x7FFF                  # the position loop gets full torque
    drive.sdo[0x606F].raw = 2                       # standstill: below 0.02 rad/s
    rows = [_cycle(net, drive) for _ in range(40)]
    assert abs(rows[-1][0x606C]) <= 2
    assert drive.state == "SWITCH ON DISABLED"


def _controlword(drive, cw: int) -> None:
    drive.rpdo[1]["Controlword"].raw = cw
    drive.rpdo[1].transmit()


def _run_pv(net, drive, target: int = 200) -> list[dict[int, int]]:
    """PV at ``target`` until target reached (window 0x606D = 5)."""
    rows = [_cycle(net, drive, {0x60FF: target})]
    while not rows[-1][0x6041] & 0x0400 and len(rows) < 200:
        rows.append(_cycle(net, drive))
    assert rows[-1][0x6041] & 0x0400
    return rows


def deceleration(rows: list[dict[int, int]], v0: float) -> float:
    """|dv/dt| of 0x606C [inc/s^2] between 80 % and 20 % of ``v0`` (a straight-line fit
    over the cycles in that band)."""
    import numpy as np

    v = np.array([r[0x606C] for r in rows], dtype=float)
    k = np.flatnonzero((v <= 0.8 * v0) & (v >= 0.2 * v0))
    assert k.size >= 3, v
    return float(-np.polyfit(k * CYCLE, v[k], 1)[0])


@pytest.mark.parametrize("option,decel_object,final", [
    (2, 0x6085, "SWITCH ON DISABLED"), (1, 0x6084, "SWITCH ON DISABLED"),
    (6, 0x6085, "QUICK STOP ACTIVE")])
def test_quick_stop_decelerates_as_its_option_code_says(arm, option, decel_object, final):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5
    drive.sdo[0x606F].raw = 2
    drive.sdo[0x6084].raw = 2000                    # 20 rad/s^2: 100 ms from 2 rad/s
    drive.sdo[0x6085].raw = 4000                    # 40 rad/s^2: 50 ms
    drive.sdo[0x605A].raw = option
    _enable(net, drive, "PROFILED VELOCITY")
    _run_pv(net, drive)
    _controlword(drive, 0x0B)                        # quick stop (bit 2 low)
    rows = [_cycle(net, drive) for _ in range(40)]
    measured = deceleration(rows, 200)
    expected = drive.sdo[decel_object].raw
    assert abs(measured - expected) <= 0.1 * expected, (measured, expected)
    assert abs(rows[-1][0x606C]) <= 2
    assert drive.state == final
    if option == 6:                                  # transition 16 back to operation
        _controlword(drive, 0x0F)
        _cycle(net, drive)
        assert drive.state == "OPERATION ENABLED"


def test_quick_stop_option_0_lets_the_motor_coast(arm):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5
    drive.sdo[0x605A].raw = 0
    _enable(net, drive, "PROFILED VELOCITY")
    _run_pv(net, drive)
    _controlword(drive, 0x0B)
    rows = [_cycle(net, drive) for _ in range(40)]
    assert drive.state == "SWITCH ON DISABLED"
    assert rows[-1][0x6074] == 0                     # no torque: the axis runs down
    # alone the motor's own time constant T0 slows it: 200 exp(-0.2 / T0) after 40 cycles
    t0 = get_model("arm-onemass").params["T0"]
    import math

    assert abs(rows[-1][0x606C] - 200 * math.exp(-40 * CYCLE / t0)) <= 10


@pytest.mark.parametrize("option,decel_object", [(2, 0x6085), (1, 0x6084)])
def test_halt_stops_on_the_halt_option_and_resumes(arm, option, decel_object):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5
    drive.sdo[0x606F].raw = 2
    drive.sdo[0x6084].raw = 3000
    drive.sdo[0x6085].raw = 4000
    drive.sdo[0x605D].raw = option                   # halt on 0x6085 (2) / 0x6084 (1)
    _enable(net, drive, "PROFILED VELOCITY")
    _run_pv(net, drive)
    _controlword(drive, 0x010F)                      # halt (bit 8)
    rows = [_cycle(net, drive) for _ in range(30)]
    measured = deceleration(rows, 200)
    expected = drive.sdo[decel_object].raw
    assert abs(measured - expected) <= 0.1 * expected, (measured, expected)
    assert rows[-1][0x6041] & 0x1000 and drive.state == "OPERATION ENABLED"
    _controlword(drive, 0x000F)                      # halt off: back to 0x60FF
    rows = [_cycle(net, drive) for _ in range(30)]
    assert abs(rows[-1][0x606C] - 200) <= 5


def test_shutdown_with_option_1_ramps_down_first(arm):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5
    drive.sdo[0x606F].raw = 2
    drive.sdo[0x6084].raw = 4000
    drive.sdo[0x605B].raw = 1
    _enable(net, drive, "PROFILED VELOCITY")
    _run_pv(net, drive)
    _controlword(drive, 0x06)                        # shutdown (transition 8)
    rows = [_cycle(net, drive)]
    assert rows[0][0x6041] & 0x6F == 0x27             # still operation enabled: ramping
    while rows[-1][0x6041] & 0x6F == 0x27 and len(rows) < 60:
        rows.append(_cycle(net, drive))
    assert rows[-1][0x6041] & 0x6F == 0x21            # ready to switch on at standstill
    assert abs(deceleration(rows, 200) - 4000) <= 400
    assert abs(rows[-1][0x606C]) <= 2


def test_software_limits_stop_the_axis_at_the_limit(arm):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5
    drive.sdo[0x6085].raw = 4000
    drive.sdo[0x6067].raw = 10                       # position window: the overrun allowed
    drive.sdo[0x607D][2].raw = 60                    # max limit 0.6 rad
    drive.sdo[0x607D][1].raw = -60
    _enable(net, drive, "PROFILED VELOCITY")
    rows = [_cycle(net, drive, {0x60FF: 200}) for _ in range(80)]
    pos = [r[0x6064] for r in rows]
    assert max(pos) <= 60 + 10 and abs(pos[-1] - 60) <= 5, pos[-5:]
    assert rows[-1][0x6041] & 0x0800                 # internal limit active
    assert drive.state == "OPERATION ENABLED"        # stopped, not faulted
    rows = [_cycle(net, drive, {0x60FF: -200}) for _ in range(20)]
    assert rows[-1][0x6064] < 50 and not rows[-1][0x6041] & 0x0800
    # a PP target past the limit is limited to it
    drive.sdo[0x6081].raw = 200
    drive.sdo[0x6083].raw = 4000
    drive.sdo[0x6084].raw = 4000
    drive.op_mode = "PROFILED POSITION"
    drive.rpdo[1]["Target position"].raw = 100000
    _controlword(drive, 0x0F)
    _cycle(net, drive)
    _controlword(drive, 0x1F)
    rows = [_cycle(net, drive) for _ in range(200)]
    assert abs(rows[-1][0x6064] - 60) <= 10 and rows[-1][0x6041] & 0x0400


def test_interpolated_position_follows_the_set_points_linearly(arm):
    net, drive, node = arm
    drive.sdo[0x60C2][1].raw = 5                     # interpolation period 5 ms = the cycle
    drive.sdo[0x60C2][2].raw = -3
    drive.rpdo.read()
    _map(drive.rpdo[3], (0x60C1, 1))
    _enable(net, drive, "INTERPOLATED POSITION")

    def step(target: int, cw: int) -> dict[int, int]:
        drive.rpdo[3][0].raw = target
        drive.rpdo[3].transmit()
        _controlword(drive, cw)
        return _cycle(net, drive)

    assert not step(0, 0x0F)[0x6041] & 0x1000        # bit 4 clear: not interpolating
    rows = [step(min(k, 40), 0x1F) for k in range(1, 80)]   # 0.2 rad/s, then hold at 40
    assert all(r[0x6041] & 0x1000 for r in rows)     # interpolation active
    # the demand (0x6064 + 0x60F4) reaches each set-point one period after its SYNC
    demand = [r[0x6064] + r[0x60F4] for r in rows[5:30]]
    assert all(abs(d - t) <= 1 for d, t in zip(demand, range(6, 31))), demand
    assert abs(rows[-1][0x6064] - 40) <= 1
    assert not step(40, 0x0F)[0x6041] & 0x1000       # bit 4 off: holds


# ------------------------------------------------------------------ homing
def _homing_objects(drive, method: int) -> None:
    drive.sdo[0x6098].raw = method
    drive.sdo[0x6099][1].raw = 100                   # search for the switch at 1 rad/s
    drive.sdo[0x6099][2].raw = 20                    # search for zero at 0.2 rad/s
    drive.sdo[0x609A].raw = 1000                     # 10 rad/s^2
    drive.sdo[0x607C].raw = 1000                     # home offset: 10 rad
    drive.sdo[0x6067].raw = 1                        # at home within 0.01 rad


def _home(net, drive, limit: int = 1000) -> list[dict[int, int]]:
    """Controlword bit 4 (start homing), then cycles until bit 12 or bit 13."""
    _controlword(drive, 0x1F)
    rows = [_cycle(net, drive)]
    while not rows[-1][0x6041] & 0x3000 and len(rows) < limit:
        rows.append(_cycle(net, drive))
    return rows


#: method -> where home is on the axis of SWITCHES [rad]
HOME = {1: -0.2,      # the first index pulse after leaving the negative limit switch
        2: 0.7,       # ... after leaving the positive one
        17: -0.5,     # the negative limit switch's edge
        18: 0.8,      # the positive limit switch's edge
        35: 0.0, 37: 0.0}                            # where the axis stands


@pytest.mark.parametrize("arm", [SWITCHES], indirect=True)
@pytest.mark.parametrize("method", sorted(HOME))
def test_homing_method_ends_at_home_with_the_home_offset(arm, method):
    net, drive, node = arm
    _homing_objects(drive, method)
    drive.rpdo.read()
    _enable(net, drive, "HOMING")
    idle = _cycle(net, drive)[0x6041]
    assert idle & 0x3400 == 0x0400                   # not started: bit 10 only
    rows = _home(net, drive)
    last = rows[-1]
    assert last[0x6041] & 0x3400 == 0x1400, hex(last[0x6041])     # attained, reached
    assert abs(last[0x6064] - 1000) <= 1             # 0x6064 at home = 0x607C
    assert abs(node.control.actual - HOME[method]) <= 0.01, node.control.actual
    before = [r[0x6064] for r in rows[:-1]]          # still counted from the old origin
    speeds = [abs(r[0x606C]) for r in rows]
    if method in (35, 37):
        assert len(rows) == 1 and max(speeds) <= 1   # nothing moves
        return
    # the plant went through the servo loop: onto the switch and back, no faster than
    # the switch search speed, every cycle a small step
    side = -1 if method in (1, 17) else 1
    edge = SWITCHES.negative if side < 0 else SWITCHES.positive
    assert max(p * side for p in before) >= edge * side * INC
    assert max(speeds) <= 100 * 1.1
    assert max(abs(b - a) for a, b in zip(before, before[1:])) <= 1.1 * 100 * CYCLE + 1
    # the home is kept: still attained after more cycles, the axis at rest
    more = [_cycle(net, drive) for _ in range(20)]
    assert all(r[0x6041] & 0x1400 == 0x1400 for r in more)
    assert abs(more[-1][0x6064] - 1000) <= 1


@pytest.mark.parametrize("arm", [SWITCHES], indirect=True)
def test_canopen_homing_runs_method_2_on_its_own(arm):
    """BaseNode402.homing(): the master's own procedure, SYNCs in the background (one
    in flight at a time: LockstepSync)."""
    net, drive, node = arm
    _homing_objects(drive, 2)
    drive.rpdo.read()
    _enable(net, drive, "HOMING")
    with LockstepSync(net, drive):
        assert drive.homing(timeout=60) is True
        assert drive.is_homed()
    assert abs(drive.sdo[0x6064].raw - 1000) <= 1
    assert abs(node.control.actual - HOME[2]) <= 0.01


def test_an_unsupported_homing_method_is_refused(arm):
    net, drive, node = arm
    assert [drive.sdo[0x60E3][i].raw for i in range(1, 7)] == [1, 2, 17, 18, 35, 37]
    for method in (0, 3, 34, -1):
        with pytest.raises(canopen.SdoAbortedError) as ei:
            drive.sdo[0x6098].raw = method
        assert ei.value.code == SdoAbort.INVALID_VALUE == 0x06090030
    assert drive.sdo[0x6098].raw == 37


@pytest.mark.parametrize("arm", [SWITCHES], indirect=True)
def test_halt_interrupts_homing_on_the_homing_acceleration(arm):
    net, drive, node = arm
    _homing_objects(drive, 17)
    drive.sdo[0x609A].raw = 2000                     # 20 rad/s^2
    drive.rpdo.read()
    _enable(net, drive, "HOMING")
    _controlword(drive, 0x1F)
    rows = [_cycle(net, drive) for _ in range(30)]    # at -1 rad/s towards the switch
    assert abs(rows[-1][0x606C] + 100) <= 2 and rows[-1][0x6041] & 0x3400 == 0
    _controlword(drive, 0x11F)                       # halt
    rows = [_cycle(net, drive) for _ in range(30)]
    v = [-r[0x606C] for r in rows]
    measured = deceleration([{0x606C: x} for x in v], 100)
    assert abs(measured - 2000) <= 200, measured
    assert rows[-1][0x6041] & 0x3400 == 0x0400       # interrupted, standing
    assert node.control.actual > SWITCHES.negative   # stopped before the switch
    _controlword(drive, 0x0F)                        # bit 4 off, halt off; a new start
    _cycle(net, drive)
    rows = _home(net, drive)
    assert rows[-1][0x6041] & 0x3400 == 0x1400
    assert abs(node.control.actual - HOME[17]) <= 0.01


@pytest.mark.parametrize("arm", [AxisSwitches(positive=0.8)], indirect=True)
def test_homing_on_a_missing_switch_is_a_homing_error(arm):
    net, drive, node = arm
    _homing_objects(drive, 17)                       # the negative switch: none here
    drive.rpdo.read()
    _enable(net, drive, "HOMING")
    rows = _home(net, drive, limit=10)
    assert rows[-1][0x6041] & 0x3400 == 0x2400       # error, velocity 0
    drive.sdo[0x6098].raw = 1                        # index pulse method: none either
    _controlword(drive, 0x0F)
    _cycle(net, drive)
    rows = _home(net, drive, limit=10)
    assert rows[-1][0x6041] & 0x2000


@pytest.mark.parametrize("arm", [SWITCHES], indirect=True)
def test_a_limit_switch_stops_a_velocity_mode_on_the_quick_stop_ramp(arm):
    net, drive, node = arm
    drive.sdo[0x606D].raw = 5
    drive.sdo[0x6085].raw = 4000                     # 40 rad/s^2
    _enable(net, drive, "PROFILED VELOCITY", tpdo3=(0x606B, 0x60FD))
    rows = [_cycle(net, drive, {0x60FF: 200}) for _ in range(120)]
    k = next(i for i, r in enumerate(rows) if r[0x60FD] & 0x2)
    assert all(r[0x60FD] == 0 for r in rows[:k])
    measured = deceleration(rows[k - 1:], 200)
    assert abs(measured - 4000) <= 400, measured
    pos = [r[0x6064] for r in rows]
    stop = 200 ** 2 / (2 * 4000)                     # 5 increments past the switch
    assert 80 <= pos[-1] <= 80 + stop + 200 * CYCLE + 2, pos[-1]
    assert abs(rows[-1][0x606C]) <= 2
    assert rows[-1][0x6041] & 0x0800 and drive.state == "OPERATION ENABLED"
    # away from the switch the axis moves again, bit 11 and 0x60FD clear off it
    rows = [_cycle(net, drive, {0x60FF: -200}) for _ in range(20)]
    assert rows[-1][0x6064] < 80 and rows[-1][0x60FD] == 0
    assert not rows[-1][0x6041] & 0x0800


# ------------------------------------------------------------- fault reaction
@pytest.mark.parametrize("option,decel_object", [(1, 0x6084), (2, 0x6085), (0, None)])
def test_fault_reaction_option_code(arm, option, decel_object):
    """A following error fault while a PP move cruises at 2 rad/s: 0x605E 1 / 2 stop it
    on 0x6084 / 0x6085 in FAULT REACTION ACTIVE, then FAULT; 0 lets it coast."""
    net, drive, node = arm
    drive.sdo[0x606F].raw = 2
    drive.sdo[0x6081].raw = 200
    drive.sdo[0x6083].raw = 4000
    drive.sdo[0x6084].raw = 2000
    drive.sdo[0x6085].raw = 4000
    drive.sdo[0x6066].raw = 0                        # fault at once past the window
    drive.sdo[0x605E].raw = option
    emcy: list[int] = []
    drive.emcy.add_callback(lambda e: emcy.append(e.code))
    _enable(net, drive, "PROFILED POSITION")
    drive.rpdo[1]["Target position"].raw = 100000
    _controlword(drive, 0x0F)
    _cycle(net, drive)
    _controlword(drive, 0x1F)
    rows = [_cycle(net, drive) for _ in range(40)]
    assert abs(rows[-1][0x606C] - 200) <= 2
    drive.sdo[0x6065].raw = 0                        # every following error is too much
    rows = [_cycle(net, drive) for _ in range(60)]
    states = [r[0x6041] & 0x4F for r in rows]
    assert emcy and emcy[0] == 0x8611
    if decel_object is None:
        assert states[0] == 0x08                     # FAULT at once
        assert rows[1][0x6074] == 0                  # no torque: the axis coasts
        assert rows[10][0x606C] > 100
        return
    assert states[0] == 0x0F                         # FAULT REACTION ACTIVE
    measured = deceleration(rows, 200)
    expected = drive.sdo[decel_object].raw
    assert abs(measured - expected) <= 0.1 * expected, (measured, expected)
    assert states[-1] == 0x08 and abs(rows[-1][0x606C]) <= 2
    assert drive.state == "FAULT"


# ------------------------------------------------------------------ modulo axis
def test_a_modulo_axis_wraps_the_positions_and_takes_the_shortest_way(arm):
    net, drive, node = arm
    drive.sdo[0x607B][1].raw = 0
    drive.sdo[0x607B][2].raw = 359                   # 360 increments a turn
    with pytest.raises(canopen.SdoAbortedError) as ei:
        drive.sdo[0x607D][2].raw = 100               # not with software limits
    assert ei.value.code == SdoAbort.INVALID_VALUE
    drive.sdo[0x606D].raw = 5
    _enable(net, drive, "PROFILED VELOCITY")
    rows = [_cycle(net, drive, {0x60FF: 200}) for _ in range(400)]   # 2 s: 400 inc
    pos = [r[0x6064] for r in rows]
    assert all(0 <= p <= 359 for p in pos)
    wraps = [k for k in range(1, len(pos)) if pos[k] < pos[k - 1] - 180]
    assert len(wraps) == 1 and node.control.actual * INC > 360
    rows = [_cycle(net, drive, {0x60FF: 0}) for _ in range(40)]
    start = rows[-1][0x6064]                         # about 40 + the ramp down
    x0 = node.control.actual
    # PP to 350 (= -10): the shortest way is back through 0, not forward
    drive.sdo[0x6081].raw = 200
    drive.sdo[0x6083].raw = 4000
    drive.sdo[0x6084].raw = 4000
    drive.op_mode = "PROFILED POSITION"
    drive.rpdo[1]["Target position"].raw = 350
    _controlword(drive, 0x0F)
    _cycle(net, drive)
    _controlword(drive, 0x1F)
    rows = [_cycle(net, drive) for _ in range(200)]
    assert all(r[0x606C] <= 2 for r in rows)         # backwards only
    assert abs(rows[-1][0x6064] - 350) <= 1 and rows[-1][0x6041] & 0x0400
    moved = (x0 - node.control.actual) * INC         # the plant went back this far
    assert abs(moved - (start - 350) % 360) <= 1, (moved, start)
    # a target outside the range is taken modulo it (bit 11 while it runs)
    drive.rpdo[1]["Target position"].raw = 360 + 5
    _controlword(drive, 0x0F)
    _cycle(net, drive)
    _controlword(drive, 0x1F)
    rows = [_cycle(net, drive) for _ in range(200)]
    assert rows[0][0x6041] & 0x0800
    assert abs(rows[-1][0x6064] - 5) <= 1 and not rows[-1][0x6041] & 0x0800
