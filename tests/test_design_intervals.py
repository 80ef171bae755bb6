"""Feasible intervals of tau, warnings, nonsense input, and the PFC fit check.

The plants of the "stability bound assumes one crossing" report are reproduced first;
the property test checks the reported intervals of 200+ random plants against a dense
scan computed independently: a batched LPP solve and the roots of the whole closed-loop
characteristic polynomial (not the structure's determined-pole path).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from protocol.errors import DesignError
from protocol.plant import PlantModel
from tuner.cli import main
from tuner.design import analysis as an
from tuner.design.cdm import cdm_unit_poles
from tuner.design.discrete import zoh
from tuner.design.lpp import lens_structure, stability_bound, tau_intervals

MW = PlantModel.from_json('{"schema":"servotwin.plant/1","name":"mw","Ts":2e-4,'
                          '"delay_samples":4,"num":[601155],"den":[1,1241.56,3489021]}')
M2 = PlantModel.from_json('{"schema":"servotwin.plant/1","name":"m2","Ts":5e-4,'
                          '"delay_samples":2,"num":[1412519],"den":[1,2025.95,3205347]}')


def two_mass_suspended() -> PlantModel:
    """Suspension 30 Hz zeta 0.2, anti-resonance 90 Hz zeta 0.03, resonance 137 Hz
    zeta 0.04, DC gain 2.7 um/A, Ts 1e-4 s, delay 2."""
    ws, wa, wr = (2 * math.pi * f for f in (30.0, 90.0, 137.0))
    num = 2.7 * np.array([1 / wa ** 2, 2 * 0.03 / wa, 1.0])
    den = np.polymul([1 / ws ** 2, 2 * 0.2 / ws, 1.0], [1 / wr ** 2, 2 * 0.04 / wr, 1.0])
    return PlantModel(name="suspended-two-mass", Ts=1e-4, delay_samples=2,
                      num=tuple(num / den[0]), den=tuple(den / den[0]), input_unit="A",
                      output_units=("um",))


def run(capsys, *argv, rc=0):
    code = main(list(argv))
    cap = capsys.readouterr()
    assert code == rc, cap.err
    return cap


def run_json(capsys, tmp_path, model, *argv):
    f = tmp_path / "plant.json"
    f.write_text(model.to_json())
    return json.loads(run(capsys, "design", "lpp", "--plant-file", str(f), *argv,
                          "--json").out)


# ------------------------------------------------------------------ the reported plants
def test_mw_plant_has_several_stable_intervals(capsys, tmp_path):
    """Was: '--stability-bound says 1.3222 ms', yet tau 2.1 ms is unstable (|q| 1.187)."""
    st = lens_structure(MW)
    assert st.determined_radius(0.0021) == pytest.approx(1.187, abs=5e-4)
    r = run_json(capsys, tmp_path, MW, "--stability-bound")
    iv = r["stable_intervals"]
    assert len(iv) >= 3
    mid = [x for x in iv if x[0] <= 1.5e-3 <= x[1]][0]
    assert mid[0] == pytest.approx(1.3222e-3, abs=5e-8)     # the old answer is a start
    assert not any(lo <= 0.0021 <= hi for lo, hi in iv)
    assert r["tau_bound"] == iv[-1][0] > 0.0021
    assert iv[-1][1] == r["examined_tau"][1]
    # tau_bound's definition: every larger examined tau is stable
    taus = np.geomspace(r["tau_bound"] * (1 + 1e-6), r["examined_tau"][1], 300)
    assert max(st.determined_radius(t) for t in taus) < 1.0
    assert "[1.3222, 1.9113]" in r["stable_intervals_text"]


def test_m2_plant_gap_is_reported(capsys, tmp_path):
    """Was: 'no bound' although tau 1.13 ms is unstable (|q| 10.7)."""
    assert lens_structure(M2).determined_radius(0.00113) == pytest.approx(10.7, abs=0.05)
    r = run_json(capsys, tmp_path, M2, "--stability-bound")
    assert not any(lo <= 0.00113 <= hi for lo, hi in r["stable_intervals"])
    assert len(r["stable_intervals"]) >= 3 and r["tau_bound"] is not None


def test_two_mass_radius_09_is_found(capsys, tmp_path):
    """Was: 'no tau up to 4.6e16 s puts the determined poles inside radius 0.9' although
    tau 9 ms gives 0.84."""
    m = two_mass_suspended()
    st = lens_structure(m)
    assert st.determined_radius(0.009) == pytest.approx(0.84, abs=0.005)
    r = run_json(capsys, tmp_path, m, "--stability-bound", "--radius", "0.9")
    inner = [iv for iv in r["radius_intervals"] if iv[0] <= 0.009 <= iv[1]]
    assert len(inner) == 1
    for edge in inner[0]:
        assert st.determined_radius(edge) == pytest.approx(0.9, abs=1e-6)
    # a closed interval: there is no bound for 0.9, and the failure says where it is
    assert r["tau_bound"] is None
    with pytest.raises(DesignError, match=r"inside radius 0.9 for tau in \[8\.7"):
        stability_bound(st, 0.9)
    assert r["stable_intervals"][-1][1] == r["examined_tau"][1]


def test_no_determined_poles_is_no_traceback(capsys, tmp_path):
    m = PlantModel(name="d0", Ts=1e-4, delay_samples=0, num=(380000.0,),
                   den=(1.0, 188.5, 142122.3))
    f = tmp_path / "d0.json"
    f.write_text(m.to_json())
    out = run(capsys, "design", "lpp", "--plant-file", str(f), "--stability-bound").out
    assert "no determined poles: every tau is stable" in out
    r = json.loads(run(capsys, "design", "lpp", "--plant-file", str(f), "--stability-bound",
                       "--json").out)
    assert r["stable_intervals"] == [[0.0, "inf"]] and r["tau_bound"] is None
    assert r["determined_pole_count"] == 0
    r = run_json(capsys, tmp_path, m, "--tau", "0.006")
    assert r["determined_poles"] == [] and r["max_determined_radius"] == 0.0
    assert r["margins"]["stable"] is True


# ------------------------------------------------------------------ nonsense and warnings
@pytest.mark.parametrize("tau", ["0", "-1e-3", "nan", "inf", "-inf"])
def test_bad_tau_is_one_line_exit_2(capsys, tau):
    for cmd in ("lpp", "pzc", "tustin"):
        cap = run(capsys, "design", cmd, f"--tau={tau}", rc=2)
        assert cap.err.count("\n") == 1 and "--tau" in cap.err


def test_nonsense_taus_warn(capsys):
    r = json.loads(run(capsys, "design", "lpp", "--tau", "1e-5", "--json").out)
    assert any("does next to nothing" in w for w in r["warnings"])
    assert r["Kpz"] < 1e-10
    r = json.loads(run(capsys, "design", "lpp", "--tau", "0.2", "--json").out)
    assert r["Kpz"] <= 0 and r["stable"]            # determined poles inside, yet ...
    assert any("Kpz" in w and "<= 0" in w for w in r["warnings"])
    assert any("outside the unit circle" in w for w in r["warnings"])
    r = json.loads(run(capsys, "design", "lpp", "--tau", "100", "--json").out)
    assert any("crowd at z = 1" in w for w in r["warnings"])
    cap = run(capsys, "design", "lpp", "--tau", "1e300", rc=2)
    assert cap.err.count("\n") == 1 and "tau (=1e+300) is beyond" in cap.err
    out = run(capsys, "design", "lpp", "--tau", "0.2").out
    assert out.count("WARNING:") == 2


def test_table1_row_22ms_keeps_its_values_and_warns(capsys):
    r = json.loads(run(capsys, "design", "lpp", "--tau", "0.0022", "--json").out)
    assert round(r["az"], 4) == 1.2349 and round(r["Kpz"], 4) == 104.5798
    assert round(r["determined_poles"][2][0], 4) == -1.2242
    assert not r["stable"] and r["margins"]["stable"] is False
    assert any("z = -1.235 is outside the unit circle" in w for w in r["warnings"])
    assert "WARNING: controller pole" in run(capsys, "design", "lpp", "--tau", "0.0022").out
    r6 = json.loads(run(capsys, "design", "lpp", "--tau", "0.006", "--json").out)
    assert r6["warnings"] == [] and r6["violations"] == []


@pytest.mark.slow
def test_pfc_conventional_without_lead_fails_cleanly(capsys):
    cap = run(capsys, "design", "pfc", "--method", "conventional", "--iterations", "30",
              rc=2)
    assert cap.err.count("\n") == 1
    assert "fits Ga to Gr at 18." in cap.err and "no --b-lead given" in cap.err
    assert cap.out == ""
    cap = run(capsys, "design", "pfc", "--method", "conventional", "--min-fit", "150", rc=2)
    assert "min fit (=150.0)" in cap.err


# ------------------------------------------------------------------ property test
def dense_radii(model: PlantModel, taus: np.ndarray) -> np.ndarray:
    """max |determined pole| for every tau at once, written independently of
    :class:`LensStructure`: one batched solve of Eq. 11 in v = (z - 1)/sigma,
    sigma = Ts/tau (the conditioning the z-domain system lacks for fourth-order
    plants); the closed-loop polynomial alpha d + beta n of that solution, deflated by
    the CDM polynomial; its roots by batched companion-matrix eigenvalues."""
    pl = zoh(model)
    dfix = np.polymul(np.polymul(pl.den, [1.0, -1.0]), np.r_[1.0, np.zeros(pl.delay)])
    shift = np.poly1d([1.0, 1.0])
    td = np.poly1d(dfix)(shift).coeffs[::-1]             # d(1 + w), ascending
    tn = np.poly1d(pl.num)(shift).coeffs[::-1]
    N = taus.size
    sig = pl.Ts / taus
    ng = td.size                                       # deg gamma = deg d + deg alpha
    nq = ng - 4
    k = np.arange(max(td.size, tn.size))
    dv = td[None, :] * sig[:, None] ** k[None, :td.size]
    nv = tn[None, :] * sig[:, None] ** k[None, :tn.size]
    rho = np.expm1(np.outer(pl.Ts / taus, cdm_unit_poles())) / sig[:, None]
    P = np.ones((N, 1), dtype=complex)                 # prod (v - rho_k), descending
    for j in range(4):
        P = np.concatenate((P, np.zeros((N, 1))), axis=1) - \
            np.concatenate((np.zeros((N, 1)), P * rho[:, j:j + 1]), axis=1)
    Pd = P.real
    Pa = Pd[:, ::-1]
    E = np.zeros((N, 5 + nq, ng + 1))
    for i in range(2):
        E[:, i, i:i + td.size] = dv
    for j in range(3):
        E[:, 2 + j, j:j + tn.size] = nv
    for j in range(nq):
        E[:, 5 + j, j:j + 5] = -Pa
    psi = np.zeros((N, ng + 1))
    psi[:, nq:nq + 5] = Pa
    sc = np.max(np.abs(E), axis=2)
    theta = np.linalg.solve(np.transpose(E / sc[:, :, None], (0, 2, 1)),
                            psi[..., None])[..., 0] / sc
    # gamma~(v) = alpha~ d~ + beta~ n~ (ascending), then divide by P (descending)
    g = np.zeros((N, ng + 1))
    for i in range(2):
        g[:, i:i + td.size] += theta[:, i:i + 1] * dv
    for j in range(3):
        g[:, j:j + tn.size] += theta[:, 2 + j:3 + j] * nv
    g = g[:, ::-1] / g[:, -1:]
    quot = np.zeros((N, g.shape[1] - 4))
    rem = g.copy()
    for j in range(quot.shape[1]):
        quot[:, j] = rem[:, j]
        rem[:, j:j + 5] -= quot[:, j:j + 1] * Pd
    n = quot.shape[1] - 1
    comp = np.zeros((N, n, n))
    comp[:, 0, :] = -quot[:, 1:]
    comp[:, np.arange(1, n), np.arange(n - 1)] = 1.0
    v = np.linalg.eigvals(comp)
    return np.max(np.abs(1.0 + sig[:, None] * v), axis=1)


def random_plant(rng: np.random.Generator, i: int) -> PlantModel:
    Ts = float(10 ** rng.uniform(-4, -3))
    delay = int(rng.integers(1, 5))
    f = 10 ** rng.uniform(1, math.log10(300))
    z = 10 ** rng.uniform(-2, math.log10(0.6))
    w = 2 * math.pi * f
    if rng.random() < 0.6:
        num = (float(10 ** rng.uniform(-1, 1)) * w * w,)
        den = (1.0, 2 * z * w, w * w)
    else:                                           # two-mass: anti-resonance below
        wa = w / float(rng.uniform(1.3, 3.0))
        za = float(10 ** rng.uniform(-2, -0.7))
        g = float(10 ** rng.uniform(-1, 1))
        num = tuple(g * w * w / (wa * wa) * np.array([1.0, 2 * za * wa, wa * wa]))
        ws = wa / float(rng.uniform(1.5, 4.0))
        den = tuple(np.polymul([1.0, 2 * 0.2 * ws, ws * ws], [1.0, 2 * z * w, w * w])
                    / (ws * ws))
    return PlantModel(name=f"rand{i}", Ts=Ts, delay_samples=delay, num=num, den=den)


@pytest.mark.slow
def test_reported_intervals_match_a_dense_independent_scan():
    rng = np.random.default_rng(20240610)
    n_plants, multiple, checked = 210, 0, 0
    for i in range(n_plants):
        m = random_plant(rng, i)
        st = lens_structure(m)
        lo, hi = st.tau_range()
        taus = np.geomspace(lo, hi, int(400 * math.log10(hi / lo)))
        rad = dense_radii(m, taus)
        for radius in (1.0, 0.9):
            iv = tau_intervals(st, radius)
            inside = np.array([iv.contains(t) for t in taus])
            edges = np.array([e for ab in iv.intervals for e in ab])
            # away from the reported edges (and where the dense roots are not razor-close
            # to the radius) the dense scan agrees point by point
            far = np.ones(taus.size, bool)
            if edges.size:
                far &= np.min(np.abs(np.log(taus[:, None] / edges[None, :])), axis=1) > 2e-3
            far &= np.abs(rad - radius) > 1e-6
            bad = far & (inside != (rad < radius))
            assert not np.any(bad), (m.to_json(), radius, iv.intervals,
                                     taus[bad][:5].tolist(), rad[bad][:5].tolist())
            # every reported edge is a crossing, to 3e-9 relative in tau and 1e-6 in
            # radius: inside on its inner side, outside on its outer side
            tol = 1e-6
            for a, b in iv.intervals:
                assert st.determined_radius(a * (1 + 3e-9)) < radius + tol
                assert st.determined_radius(b * (1 - 3e-9)) < radius + tol
                if a > lo:
                    assert st.determined_radius(a * (1 - 3e-9)) >= radius - tol
                if b < hi:
                    assert st.determined_radius(b * (1 + 3e-9)) >= radius - tol
            checked += int(np.sum(far))
            if radius == 1.0 and len(iv.intervals) > 1:
                multiple += 1
            if radius == 1.0:
                # other numerics again: the designed controller's loop, as a state space
                for t in np.exp(rng.uniform(math.log(lo), math.log(hi), 6)):
                    if edges.size and np.min(np.abs(np.log(t / edges))) < 2e-3:
                        continue
                    d = st.design(float(t))
                    ctrl = an.lens_controller(d.Kpz, d.az, d.bz, d.cz)
                    pmax = float(np.max(np.abs(an.closed_loop_poles(st.plant, ctrl))))
                    # (the four assigned poles cluster near z = 1 at large tau: the
                    # eigenvalue solver has ~1e-4 there)
                    if abs(pmax - 1.0) > 1e-3:
                        assert (pmax < 1.0) == iv.contains(float(t)), (m.to_json(), t)
    print(f"\n{multiple} of {n_plants} random plants have several stable intervals; "
          f"{checked} dense points checked")
    assert multiple >= 5                     # the one-crossing assumption is really wrong
