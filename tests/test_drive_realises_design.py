"""The drive runs exactly the loop that was designed.

Property test: random plants, sample periods 1e-4..1e-3 s, cycle ratios, delays 0-4,
LPP with and without the PZC feedforward and the 2DOF PID. Each case is the
commissioning sequence through the Python API (no bus): the drive runs a previous set,
enabled, at rest away from zero; the designed set is committed and takes over at a
cycle boundary; a profile move starts at a cycle boundary. The measured response must
equal the design's prediction (the tuner's block simulation of the loop from rest, with
the tuner's own trapezoid), sample for sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from drive_emulator.sim import DriveConfig, ServoDrive
from protocol.errors import DesignError
from protocol.plant import PlantModel
from tuner.design import analysis as an
from tuner.design.constrained import lowfreq_onemass
from tuner.design.discrete import zoh
from tuner.design.lpp import design_digital_pid, lens_structure, tau_intervals
from tuner.design.pzc import digital_pzc


@dataclass
class Case:
    model: PlantModel
    structure: str
    params: dict
    previous: dict
    cycle_ratio: int
    x0: float
    distance: float
    v: float
    a: float


def _settle_samples(model: PlantModel, ctrl: an.DiscreteController) -> int:
    r = float(np.max(np.abs(an.closed_loop_poles(zoh(model), ctrl))))
    return int(min(400_000, math.ceil(math.log(1e-13) / math.log(r)) + 10))


def _ctrl(structure: str, p: dict, Ts: float) -> an.DiscreteController:
    if structure == "lpp":
        return an.lens_controller(p["Kpz"], p["az"], p["bz"], p["cz"], p["dz"], p["ez"])
    return an.pid_controller(p["Kp"], p["Ki"], p["Kd"], p["alpha"], p["beta"], Ts)


def _random_tau(rng, st, iv) -> float | None:
    if iv.n_determined == 0:
        lo, hi = st.tau_range()
        spans = [(lo, hi)]
    else:
        spans = [(a, b) for a, b in iv.intervals if b > a * 1.05]
    if not spans:
        return None
    a, b = spans[int(rng.integers(len(spans)))]
    b = min(b, a * 30.0)
    return float(math.exp(rng.uniform(math.log(a * 1.01), math.log(b / 1.01))))


def lpp_case(rng: np.random.Generator, ff: bool) -> Case | None:
    Ts = float(10 ** rng.uniform(-4, -3))
    delay = int(rng.integers(0, 5))
    f = 10 ** rng.uniform(1, math.log10(min(300.0, 0.2 / Ts)))
    z = 10 ** rng.uniform(-2, math.log10(0.6))
    w = 2 * math.pi * f
    g = float(10 ** rng.uniform(-1, 1))
    m = PlantModel(name="rand", Ts=Ts, delay_samples=delay, num=(g * w * w,),
                   den=(1.0, 2 * z * w, w * w))
    st = lens_structure(m)
    iv = tau_intervals(st, 1.0)
    sets = []
    for use_ff in (ff, False):
        for _ in range(20):
            tau = _random_tau(rng, st, iv)
            if tau is None:
                return None
            try:
                d = st.design(tau)
            except DesignError:
                continue
            p = dict(Kpz=d.Kpz, az=d.az, bz=d.bz, cz=d.cz, dz=0.0, ez=0.0)
            if use_ff:
                try:
                    z_ff = digital_pzc(d)
                except DesignError:
                    continue
                p.update(dz=z_ff.dz, ez=z_ff.ez)
            ctrl = _ctrl("lpp", p, Ts)
            pr = float(np.max(np.abs(an.closed_loop_poles(zoh(m), ctrl))))
            if pr < 0.9995:
                sets.append(p)
                break
        else:
            return None
    return _case(rng, m, "lpp", *sets)


def pid_case(rng: np.random.Generator) -> Case | None:
    Ts = float(10 ** rng.uniform(-4, -3))
    delay = int(rng.integers(0, 5))
    T0 = float(10 ** rng.uniform(-2.5, -0.5))
    Gp = float(10 ** rng.uniform(0, 2))
    if rng.random() < 0.5:
        m = PlantModel(name="onemass", Ts=Ts, delay_samples=delay, num=(Gp,),
                       den=(T0, 1.0, 0.0))
    else:                                      # two-mass: an anti-resonance and resonance
        wa = 2 * math.pi * float(10 ** rng.uniform(0.7, math.log10(min(60.0, 0.1 / Ts))))
        wr = wa * float(rng.uniform(1.3, 2.5))
        za, zr = float(rng.uniform(0.01, 0.1)), float(rng.uniform(0.01, 0.1))
        num = Gp * (wr * wr / (wa * wa)) * np.array([1.0, 2 * za * wa, wa * wa])
        den = np.polymul([T0, 1.0, 0.0], [1.0, 2 * zr * wr, wr * wr])
        m = PlantModel(name="twomass", Ts=Ts, delay_samples=delay, num=tuple(num),
                       den=tuple(den))
    one = lowfreq_onemass(m)
    sets = []
    for _ in range(2):
        for _ in range(30):
            pole = -float(10 ** rng.uniform(math.log10(0.5 / T0), math.log10(0.3 / Ts)))
            d = design_digital_pid(one, pole)
            if rng.random() < 0.5:                   # PZC-like zeros off the pole
                try:
                    d = design_digital_pid(one, pole, zeros=complex(-0.2, 1.0) * 0.3 * pole)
                except DesignError:
                    pass
            p = dict(Kp=d.Kp, Ki=d.Ki, Kd=d.Kd, alpha=d.alpha, beta=d.beta)
            pr = float(np.max(np.abs(an.closed_loop_poles(zoh(m), _ctrl("pid", p, Ts)))))
            if pr < 0.9995:
                sets.append(p)
                break
        else:
            return None
    return _case(rng, m, "pid", *sets)


def _case(rng, m, structure, params, previous) -> Case:
    dist = float(rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-1, 1))
    T_move = m.Ts * float(rng.uniform(4, 400))          # from a near step to a trapezoid
    a = 4.0 * abs(dist) / T_move ** 2 * float(rng.uniform(1.0, 3.0))
    v = a * T_move / 2 * float(rng.uniform(0.3, 1.0))
    return Case(m, structure, params, previous, int(rng.choice([1, 2, 3, 5, 7, 10, 20])),
                float(rng.uniform(-2, 2)), dist, v, a)


def run_case(c: Case, n: int = 600) -> tuple[float, float]:
    """(max |drive - prediction| / |distance|, max |drive reference - tuner trapezoid|)."""
    m = c.model
    drive = ServoDrive(DriveConfig(plant=m, structure=c.structure, params=c.previous,
                                   cycle_ratio=c.cycle_ratio))
    k = c.cycle_ratio
    drive.enable()
    drive.set_position_setpoint(c.x0)
    settle = max(_settle_samples(m, _ctrl(c.structure, c.previous, m.Ts)),
                 _settle_samples(m, _ctrl(c.structure, c.params, m.Ts)))
    drive.advance(int(math.ceil(settle / k)) * k)
    drive.apply_params(c.params)                      # committed between two cycles
    for _ in range(2):
        drive.advance_cycle()
    drive.start_move(c.x0 + c.distance, c.v, c.a)
    cycles = int(math.ceil(n / k))
    sig = {s: [] for s in ("reference", "position")}
    for _ in range(cycles):
        out = drive.advance(k)
        for s in sig:
            sig[s].append(out[s])
    y = np.concatenate(sig["position"])[:n]
    r_drive = np.concatenate(sig["reference"])[:n]
    r, _ = an.trapezoid(c.distance, c.v, c.a, m.Ts, t_end=(n - 1) * m.Ts)
    pred = an.simulate_loop(zoh(m), _ctrl(c.structure, c.params, m.Ts), r).y[0] + c.x0
    return (float(np.max(np.abs(y - pred)) / abs(c.distance)),
            float(np.max(np.abs(r_drive - (r + c.x0)))))


def cases(seed: int, n: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    out: list[Case] = []
    kinds = ("lpp-ff", "lpp", "pid")
    while len(out) < n:
        kind = kinds[len(out) % 3]
        c = pid_case(rng) if kind == "pid" else lpp_case(rng, kind == "lpp-ff")
        if c is not None:
            out.append(c)
    return out


@pytest.mark.slow
def test_drive_matches_the_prediction_on_random_plants():
    worst, n_az = 0.0, 0
    cs = cases(7, 60)
    for c in cs:
        err, ref_err = run_case(c)
        assert ref_err < 1e-9 * max(1.0, abs(c.x0) + abs(c.distance)), c
        # rounding only: the worst cases are the stable-but-fragile designs of the
        # large-tau end (Kpz < 0, a controller pole outside the unit circle)
        assert err < 1e-5, (c, err)
        worst = max(worst, err)
        n_az += c.structure == "lpp" and abs(c.params["az"]) > 1
    print(f"\n{len(cs)} cases ({n_az} with |az| > 1): max |drive - prediction| / distance "
          f"= {worst:.2e}")
    assert n_az >= 3                     # the unstable-controller-pole case is covered
    assert {c.cycle_ratio for c in cs} >= {1, 5, 10}
    assert {c.model.delay_samples for c in cs} == {0, 1, 2, 3, 4}


@pytest.mark.slow
def test_drive_matches_the_prediction_quick_subset():
    for c in cases(11, 6):
        err, _ = run_case(c, n=300)
        assert err < 1e-5, (c, err)
