"""The autotuner a servo engineer signs off, on the virtual bus (drives in-process):
the automatic design and the bootstrap set meet the margin constraints, judged on the
TRUE plant by python-control here, independently of the design code path."""
from __future__ import annotations

import itertools
import math
import warnings

import can
import control
import numpy as np
import pytest

from drive_emulator.node.device import DriveNode, NodeConfig
from drive_emulator.node.drive_port import servo_drive_factory
from drive_emulator.node.runner import NodeRunner
from drive_emulator.node.store import MemoryStore
from drive_emulator.sim.drive import DriveConfig
from protocol.bus import BusConfig
from protocol.catalog import get_model
from protocol.plant import PlantModel
from tuner.commissioning.options import CommissionOptions
from tuner.master.bus import close_network, open_network
from tuner.master.commission import commission

pytestmark = pytest.mark.bus

_chan = itertools.count()


# ------------------------------------------------------------ independent judgement
def true_loop(model: PlantModel, structure: str, params: dict[str, float]
              ) -> control.TransferFunction:
    """Open loop C_y(z) P(z) z^-d of a drive set on ``model``, built here from the
    structures' feedback laws (Fig. 6 lens, sec. 4.2 PID) and python-control's ZOH."""
    Ts, d = model.Ts, model.delay_samples
    num, den = model.tf(0)
    P = control.c2d(control.tf(list(num), list(den)), Ts, "zoh")
    if d:
        P = P * control.tf([1.0], [1.0] + [0.0] * d, Ts)
    z = control.tf([1.0, 0.0], [1.0], Ts)
    if structure == "lpp":
        p = params
        C = p["Kpz"] * (z * z + p["bz"] * z + p["cz"]) / ((z - 1) * (z + p["az"]))
    else:
        p = params
        C = p["Kp"] * (p["Ki"] * Ts * (z + 1) / (2 * (z - 1)) + 1 + p["Kd"] * (z - 1) / (Ts * z))
    return control.minreal(C * P, verbose=False)


def true_margins(model: PlantModel, structure: str, params: dict[str, float]) -> dict[str, float]:
    """GM [dB], PM [deg], Ms, delay margin [samples] and closed-loop stability."""
    L = true_loop(model, structure, params)
    Ts = model.Ts
    cl = control.feedback(L, 1)
    stable = bool(np.all(np.abs(cl.poles()) < 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, _, _, _ = control.stability_margins(L)
    w = np.geomspace(1e-3, math.pi / Ts * (1 - 1e-9), 40000)
    Lw = np.asarray(L(np.exp(1j * w * Ts))).ravel()
    ms = float(np.max(np.abs(1.0 / (1.0 + Lw))))
    # delay margin: the smallest over every gain crossover of PM_i / (w_i Ts)
    mag = np.abs(Lw)
    idx = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    dm = math.inf
    for i in idx:
        ph = math.degrees(np.angle(-Lw[i]))           # distance to -180 deg
        dm = min(dm, abs(math.radians(ph)) / (w[i] * Ts))
    return {"stable": stable, "gm_db": 20 * math.log10(gm) if gm and math.isfinite(gm)
            else math.inf, "pm_deg": pm, "ms": ms, "delay_margin": dm}


def assert_meets(m: dict[str, float], gm=10.0, pm=40.0, ms=1.7, dm=3.0, tol=0.02) -> None:
    assert m["stable"], m
    assert m["gm_db"] >= gm * (1 - tol), m
    assert m["pm_deg"] >= pm * (1 - tol), m
    assert m["ms"] <= ms * (1 + tol), m
    assert m["delay_margin"] >= dm * (1 - tol), m


# ------------------------------------------------------------ bench
class Bench:
    def __init__(self, nodes: list[DriveNode]) -> None:
        self.channel = f"autotune-test-{next(_chan)}"
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.runner = NodeRunner(self.bus, nodes).start_thread()
        self.net = open_network(BusConfig("virtual", self.channel))

    def close(self) -> None:
        close_network(self.net)
        self.runner.stop()
        self.bus.shutdown()


@pytest.fixture
def bench_factory():
    made: list[Bench] = []

    def make(nodes: list[DriveNode]) -> Bench:
        b = Bench(nodes)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


def drive(nid: int, plant: str | PlantModel, structure: str = "lpp",
          params: dict[str, float] | None = None, increments: float = 100.0,
          cycle_ratio: int = 100, **kw) -> DriveNode:
    cfg = DriveConfig(plant=plant, structure=structure, params=params,
                      cycle_ratio=cycle_ratio, **kw)
    return DriveNode(NodeConfig(nid, increments_per_unit=increments),
                     servo_drive_factory(cfg), MemoryStore())


# ------------------------------------------------------------ tests
def test_lens_without_a_set_bootstraps_by_the_margins(bench_factory):
    """A drive with no set: the identification set is chosen by the margin constraints
    on the declared model's worst uncertainty corners, so it meets them on the true
    plant; the final set meets them too."""
    lens = get_model("lens")
    b = bench_factory([drive(5, "lens")])
    res = commission(b.net, 5, CommissionOptions(model="identify", store=False))
    assert res.bootstrap is not None
    assert res.bootstrap.info["rule"] == "margins"
    assert res.bootstrap.info["automatic"]["bootstrap"] is True
    assert_meets(true_margins(lens, "lpp", dict(res.bootstrap.params)))
    assert res.status == "accepted", res.reason
    assert_meets(true_margins(lens, "lpp", dict(res.design.params)))
    d = res.to_dict()
    assert d["bootstrap"]["margins"]["gain_margin_db"] >= 10.0


def test_independent_margins_reproduce_the_former_rule():
    """Item 1 of the issue, by the test's own margins: the former radius-0.9 rule's lens
    set has GM 7.2 dB, PM 27 deg, Ms 2.35 on the plant; the automatic one meets them."""
    from tuner.commissioning.design import design_lpp_pzc

    lens = get_model("lens")
    old = true_margins(lens, "lpp", dict(design_lpp_pzc(lens, radius=0.9).params))
    assert old["gm_db"] == pytest.approx(7.2, abs=0.1)
    assert old["pm_deg"] == pytest.approx(27.0, abs=1.0)
    assert old["ms"] == pytest.approx(2.35, abs=0.05)
    with pytest.raises(AssertionError):
        assert_meets(old)
    assert_meets(true_margins(lens, "lpp", dict(design_lpp_pzc(lens).params)))


def _two_mass() -> PlantModel:
    """Item 3 of the issue: a suspended two-mass plant of our own (suspension 30 Hz
    zeta 0.2, anti-resonance 90 Hz zeta 0.03, resonance 137 Hz zeta 0.04, DC gain
    2.7 um/A, Ts 1e-4 s, delay 2)."""
    def q(f: float, z: float) -> np.ndarray:
        w = 2 * np.pi * f
        return np.array([1 / w ** 2, 2 * z / w, 1.0])

    num = 2.7 * q(90, 0.03)
    den = np.polymul(q(30, 0.2), q(137, 0.04))
    return PlantModel(name="two-mass-suspended", Ts=1e-4, delay_samples=2,
                      num=tuple(num / den[0]), den=tuple(den / den[0]), input_unit="A",
                      output_units=("um",), output_names=("carriage",))


def _lens_factory_set() -> dict[str, float]:
    from tuner.commissioning.design import design_lpp_pzc

    return dict(design_lpp_pzc(get_model("lens"), tau=0.006, pzc=False).params)


def test_noisy_lens_identified_is_accepted_and_meets_the_margins_on_the_true_plant(
        bench_factory):
    """Item 2: feedback noise 0.005 um and a 0.01 um encoder; --model identify. The
    1 um move reads one or two encoder steps of overshoot: within the noise tolerance
    (3 sigma rounded up to the step), not a rejection; the measured loop margins sit
    next to the predicted ones; the set meets the constraints on the TRUE plant."""
    b = bench_factory([drive(5, "lens", params=_lens_factory_set(), noise_std=0.005,
                             encoder_resolution=0.01, seed=5)])
    res = commission(b.net, 5, CommissionOptions(model="identify", store=False))
    assert res.status == "accepted", res.reason
    nf = res.steps[[s.name for s in res.steps].index("model")].detail["noise_floor"]
    assert nf["step"] == pytest.approx(0.01, rel=1e-6)
    assert nf["sigma"] == pytest.approx(math.hypot(0.005, 0.01 / math.sqrt(12)), rel=0.15)
    assert nf["tolerance"] == pytest.approx(0.02, rel=1e-6)
    assert_meets(true_margins(get_model("lens"), "lpp", dict(res.design.params)), tol=0.0)
    lm = res.loop_margins
    assert lm is not None
    for k, tol in (("gain_margin_db", 1.5), ("phase_margin_deg", 5.0), ("ms", 0.15)):
        assert lm["measured"][k] == pytest.approx(lm["predicted_on_lines"][k], abs=tol)
    names = {c.name for c in res.checks}
    assert {"measured_gm", "measured_pm", "measured_ms", "measured_delay_margin"} <= names


def test_suspended_two_mass_commissions_from_no_set(bench_factory):
    """Item 3: the verify move starts at rest (measured, not a fixed 20 ms hold), so
    a set with good margins on the true plant is accepted; the bootstrap set and the
    final set meet the constraints on the true plant."""
    plant = _two_mass()
    b = bench_factory([drive(5, plant)])
    res = commission(b.net, 5, CommissionOptions(model="identify", store=False))
    assert res.status == "accepted", res.reason
    assert res.after.metrics.overshoot_pct < 1.0
    assert_meets(true_margins(plant, "lpp", dict(res.bootstrap.params)))
    assert_meets(true_margins(plant, "lpp", dict(res.design.params)), tol=0.0)
    verify = res.steps[[s.name for s in res.steps].index("verify")].detail
    assert all(r.get("rest_after_s", 0.0) < 10.0 for r in verify["rest"].values())


def test_hold_is_an_option_and_a_short_hold_is_seen(bench_factory):
    """The fixed hold stays available (``hold_s``); measured rest is the default."""
    b = bench_factory([drive(5, "lens", params=_lens_factory_set())])
    res = commission(b.net, 5, CommissionOptions(model="declared", store=False,
                                                 hold_s=0.05, loop_margins=False))
    assert res.status == "accepted", res.reason
    verify = res.steps[[s.name for s in res.steps].index("verify")].detail
    assert all(r == {"hold_s": 0.05} for r in verify["rest"].values())
    assert not any(c.name.startswith("measured_") for c in res.checks)


@pytest.mark.slow
def test_noisy_identification_is_refused_after_retries_and_the_old_set_stays(
        bench_factory):
    """Item 4: feedback noise 0.3 um on the two-mass plant: the first fit has a fit
    error near 0.9 and modes the data do not support (a right-half-plane anti-resonance
    zero in some noise realisations: the pure gate test refuses that one); the gate
    refuses it, retries with twice the excitation and twice the averages, says what was
    tried, and the previous set stays active."""
    plant = _two_mass()
    b = bench_factory([drive(5, plant, params=None, noise_std=0.3, seed=3)])
    res = commission(b.net, 5, CommissionOptions(model="identify", store=False))
    assert res.status == "failed"
    assert "quality gate" in res.reason and "tried 0.5 A x 8192 samples" in res.reason
    first = res.quality[0]
    assert not first["passed"] and first["fit_error"] > 0.3
    assert any(not r["supported"] for r in first["rhp"]) or \
        any(m["confidence"] < 0.5 for m in first["modes"])
    assert all(not q["passed"] for q in res.quality)
    amps = [q["amplitude"] for q in res.quality]
    avgs = [q["averages"] for q in res.quality]
    assert amps == sorted(amps) and amps[-1] > amps[0]
    assert avgs == sorted(avgs) and avgs[-1] > avgs[0]
    assert res.design is None and res.committed is None
    assert res.active is not None and res.active.crc32 == res.previous.crc32


def test_progress_events_carry_fraction_and_both_times(bench_factory):
    """The long waits report piece by piece (what a progress bar and the service's
    jobs/<id> show): a fraction rising to 1 per wait, simulated and wall time."""
    b = bench_factory([drive(5, "lens", params=_lens_factory_set())])
    events: list[tuple[str, str, dict]] = []
    res = commission(b.net, 5, CommissionOptions(model="identify", store=False),
                     on_progress=lambda st, what, d: events.append((st, what, dict(d))))
    assert res.status == "accepted", res.reason
    ident = [d for st, w, d in events if w == "identification" and d["fraction"] is not None]
    assert ident and ident[-1]["fraction"] == 1.0
    assert all(a["fraction"] <= b_["fraction"] for a, b_ in zip(ident, ident[1:]))
    assert ident[-1]["sim_s"] > 0.5 and ident[-1]["wall_s"] > 0.0
    assert any(w.startswith("upload of") for _, w, _ in events)
    assert {st for st, _, _ in events} >= {"model", "verify"}


def test_measured_margins_reject_a_fragile_set_under_noise(bench_factory):
    """The lens's most aggressive set of the old automatic rule (tau 2.25 ms: GM 7.2 dB,
    PM 27 deg, Ms 2.35 on the true plant), forced as the set to write, on a noisy
    sensor: the margins measured on the drive's coherent lines see it and the previous
    set comes back; the lines used are fewer than those recorded (noise above)."""
    from tuner.commissioning.design import design_lpp_pzc

    fragile = dict(design_lpp_pzc(get_model("lens"), tau=0.00225).params)
    b = bench_factory([drive(5, "lens", params=_lens_factory_set(), noise_std=0.005,
                             encoder_resolution=0.01, seed=5)])
    res = commission(b.net, 5, CommissionOptions(model="declared", store=False,
                                                 params=fragile))
    assert res.status == "rejected", res.reason
    failed = {c.name for c in res.checks if not c.passed}
    assert failed & {"measured_gm", "measured_pm", "measured_ms"}, res.reason
    ms = next(c for c in res.checks if c.name == "measured_ms")
    assert ms.value > 1.9 and ms.limit == pytest.approx(1.7 * 1.1, rel=0.2)
    lm = res.loop_margins
    assert 20 <= lm["lines_used"] <= lm["lines"]
    assert res.active.crc32 == res.previous.crc32
