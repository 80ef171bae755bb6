"""PFC design (Tanemura-Chida Secs. 3-5.3) against the paper and docs/design-notes.md."""
import io
import json
from contextlib import redirect_stdout

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError, UnknownNameError
from tuner.design.pfc import (PAPER_FREQS_HZ, InitialPFCError, PFCDesigner,
                              analytic_centre, augmented_numerator, fitting_rate,
                              frequency_data, least_squares_pfc, mizumoto_pfc, pfc_cost,
                              paper_desired_model, paper_initial_pfc, steady_state_offset)

GP = get_model("paddle", "P2").tf(0)
GR = paper_desired_model()
D = paper_initial_pfc()[1]
# printed PFCs of the paper
EQ46 = ([6.380, 359.1, 247.1], [1, 22.55, 165.9, 770.1])
CASE1 = ([6.371, 315.7, 101.9], [1, 18.51, 154.9, 527.4])
CASE2 = ([10.0, 211.0, 54.11], [1, 12.79, 113.8, 295.5])
# design notes: the optimum the descriptor method converges to
OPT = ([6.363, 315.9, 101.6], [1, 18.52, 155.0, 527.6])
J_OPT = 1.1843e-7


def J(pfc):
    return pfc_cost(*GP, *GR, *pfc, D, PAPER_FREQS_HZ)


def design(method, b, **kw):
    return PFCDesigner(method, **kw).design(*GP, *GR, *paper_initial_pfc(b), d=D)


@pytest.fixture(scope="module")
def descriptor():
    return design("descriptor", 20.0)


def test_eq46_is_worse_than_the_optimum():
    # design notes: Eq. 46 evaluates to J = 3.49e-6, 29x the optimum 1.1843e-7
    assert J(EQ46) == pytest.approx(3.49e-6, rel=0.01)
    assert J(EQ46) / J(OPT) > 25


@pytest.mark.parametrize("pfc, fit", [(EQ46, 95.97), (CASE1, 98.28), (CASE2, 87.20)])
def test_fitting_rates_of_the_papers_pfcs(pfc, fit):
    assert fitting_rate(*GP, *pfc, *GR) == pytest.approx(fit, abs=0.05)


@pytest.mark.slow
def test_case1_conventional_reproduces_eq48():
    r = design("conventional", 6.371, max_iterations=10)
    assert r.status == "converged" and r.iterations <= 10
    assert r.num[0] == 6.371                        # b_{n-1} stays fixed (Step 1a)
    assert np.array(r.num) == pytest.approx(CASE1[0], rel=5e-3)
    assert np.array(r.den) == pytest.approx(CASE1[1], rel=5e-3)
    assert J(CASE1) / r.J == pytest.approx(1.0005, abs=3e-4)     # design notes
    assert r.certificate.holds
    assert np.all(np.diff(r.J_history) <= 1e-12 * r.J_history[0])


@pytest.mark.slow
def test_case2_conventional_reproduces_eq48_on_its_flat_valley():
    r = design("conventional", 10.0, max_iterations=10)
    assert r.status == "converged" and r.num[0] == 10.0
    assert J(CASE2) / r.J == pytest.approx(1.0001, abs=2e-4)     # design notes
    # the valley is flat: b_1, a_2, a_1 within 1.5 %, a_0 within 3 %; the printed
    # b_0 = 54.11 is 8 % from the least-squares 58.58 at the same J
    assert r.num[1] == pytest.approx(CASE2[0][1], rel=0.015)
    assert np.array(r.den[1:3]) == pytest.approx(CASE2[1][1:3], rel=0.015)
    assert r.den[3] == pytest.approx(CASE2[1][3], rel=0.03)
    assert r.fit_percent == pytest.approx(87.20, abs=0.1)
    assert r.certificate.holds


@pytest.mark.slow
def test_descriptor_converges_to_the_optimum(descriptor):
    r = descriptor
    assert r.status == "converged" and r.method == "descriptor"
    assert r.iterations < 60                        # design notes: about 18 with the centre
    assert r.J == pytest.approx(J_OPT, rel=0.01)
    assert np.array(r.num) == pytest.approx(OPT[0], rel=3e-3)
    assert np.array(r.den) == pytest.approx(OPT[1], rel=3e-3)
    assert r.fit_percent >= 98.0
    assert r.J_history[0] == pytest.approx(J(paper_initial_pfc(20.0)))
    assert np.all(np.diff(r.J_history) <= 1e-12 * r.J_history[0])  # Remark 2: monotone
    # it passes the paper's point on the way
    assert min(r.J_history) < J(EQ46)
    assert r.stats.n_solves >= r.iterations and r.stats.solver == "CLARABEL"


@pytest.mark.slow
def test_descriptor_agrees_with_closed_form(descriptor):
    H, g = frequency_data(*GP, *GR, D, PAPER_FREQS_HZ, 3)
    x = least_squares_pfc(H, g)
    assert np.r_[descriptor.den[:0:-1], descriptor.num[::-1]] == pytest.approx(x, rel=1e-4)
    short = PFCDesigner("descriptor", shortcut=True).design(*GP, *GR, *paper_initial_pfc(20.0))
    assert short.method == "closed-form" and short.iterations == 0
    assert short.J == pytest.approx(descriptor.J, rel=1e-6)
    assert short.certificate.holds


def test_aspr_certificate_checked_independently(descriptor):
    c = descriptor.certificate
    assert c.holds and c.relative_degree == 1 and c.leading_coefficient > 0
    assert c.lmi_min_phase_max_eig < 0 and c.lmi_pfc_max_eig < 0 and c.p_min_eig > 0
    # independent: zeros of Gp + Gf from the sum's numerator, poles of Gf
    num = np.polyadd(np.polymul(GP[0], descriptor.den), np.polymul(descriptor.num, GP[1]))
    assert np.all(np.roots(num).real < 0)
    assert np.all(np.roots(descriptor.den).real < 0)
    assert len(num) - 1 == len(GP[1]) - 1 + 3 - 1     # relative degree 1


def test_offset_ratio(descriptor):
    # design notes: y_p settles at 0.838 y_m with the converged PFC, 0.757 with Eq. 46
    assert descriptor.offset_ratio == pytest.approx(0.838, abs=1e-3)
    assert steady_state_offset(*GP, *EQ46) == pytest.approx(0.757, abs=1e-3)


def test_mizumoto_order_7():
    m = mizumoto_pfc(*GP, *GR)
    assert m.order == 7
    s = 2j * np.pi * np.logspace(-2, 2, 50)
    lhs = np.polyval(m.num, s) / np.polyval(m.den, s)
    rhs = np.polyval(GR[0], s) / np.polyval(GR[1], s) - np.polyval(GP[0], s) / np.polyval(GP[1], s)
    assert lhs == pytest.approx(rhs, rel=1e-8)


@pytest.mark.parametrize("pfc, match", [
    ((paper_initial_pfc(20.0)[0], np.polymul([1, -1.0], [1, 2, 100])), "unstable"),
    ((-20.0 * np.array([1, 2, 1.0]), paper_initial_pfc()[1]), "leading"),
    ((20.0 * np.array([1, -2 * 20 * np.pi, (20 * np.pi) ** 2]), paper_initial_pfc()[1]),
     "minimum phase"),
    ((np.array([1.0, 2, 3, 4]), paper_initial_pfc()[1]), "degree"),
])
def test_initial_pfc_refused(pfc, match):
    with pytest.raises((InitialPFCError, ConfigError), match=match):
        PFCDesigner("descriptor").design(*GP, *GR, *pfc, d=D)


def test_refusal_is_typed():
    with pytest.raises(InitialPFCError):
        PFCDesigner("conventional").design(*GP, *GR, paper_initial_pfc()[0],
                                           np.polymul([1, -1.0], [1, 2, 100]), d=D)


def test_iteration_limit_status():
    r = design("descriptor", 20.0, max_iterations=3)
    assert r.status == "iteration_limit" and r.iterations == 3 and len(r.J_history) == 4
    assert r.certificate.holds                      # every iterate is certified


@pytest.mark.slow
def test_any_order_n4():
    b, a = paper_initial_pfc(20.0)
    num, den = np.polymul(b, [1, 30.0]), np.polymul(a, [1, 30.0])
    r = PFCDesigner("descriptor", max_iterations=100).design(*GP, *GR, num, den)
    assert len(r.den) == 5 and len(r.num) == 4
    assert r.certificate.holds and r.fit_percent >= 98.0
    assert r.status == "converged"


@pytest.mark.parametrize("kw, err", [
    (dict(method="lmi"), UnknownNameError), (dict(margin=0.0), ConfigError),
    (dict(max_iterations=0), ConfigError), (dict(omega_scale=float("nan")), ConfigError),
])
def test_bad_settings(kw, err):
    with pytest.raises(err):
        PFCDesigner(**kw)


def test_bad_data():
    with pytest.raises(ConfigError, match="freqs_hz"):
        PFCDesigner().design(*GP, *GR, *paper_initial_pfc(), freqs_hz=[1.0, 2.0])
    with pytest.raises(ConfigError, match="d degree"):
        PFCDesigner().design(*GP, *GR, *paper_initial_pfc(), d=[1.0, 1.0])
    with pytest.raises(ConfigError, match="Hurwitz"):
        PFCDesigner().design(*GP, *GR, *paper_initial_pfc(), d=[1.0, -1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match="f_lo"):
        fitting_rate(*GP, *OPT, *GR, f_lo=10.0, f_hi=1.0)


def test_analytic_centre_of_a_box():
    # {y: y > 0, 1 - y > 0} per coordinate: centre 0.5
    Mi = np.array([[[1.0]]])
    y, it = analytic_centre([(np.zeros((1, 1)), Mi), (np.eye(1), -Mi)], np.array([0.1]))
    assert y == pytest.approx([0.5], abs=1e-6) and it < 30


def test_augmented_numerator_degree():
    na = augmented_numerator(*GP, *paper_initial_pfc(20.0))
    assert len(na) - 1 == 3 + 4 - 1 and na[0] == pytest.approx(20.0)


@pytest.mark.slow
def test_cli_json_and_plot(tmp_path):
    from tuner.cli import main

    png = tmp_path / "pfc.png"
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["design", "pfc", "--plant", "paddle", "--variant", "P2", "--method",
                   "conventional", "--b-lead", "6.371", "--iterations", "10", "--json",
                   "--plot", str(png)])
    assert rc == 0
    out = json.loads(buf.getvalue())
    for key in ("num", "den", "fit_percent", "J", "iterations", "seconds", "aspr", "status"):
        assert key in out
    assert out["aspr"]["holds"] is True and out["status"] == "converged"
    assert out["num"][0] == 6.371
    assert out["sac"]["ref_scale"] == 1.0 and out["sac"]["Gf_b2"] == 6.371
    assert png.stat().st_size > 10000


def test_cli_sac_set_with_offset_compensation():
    from drive_emulator.control.sac import SACParams
    from tuner.cli import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["design", "pfc", "--shortcut", "--compensate-offset", "--json"]) == 0
    out = json.loads(buf.getvalue())
    assert out["sac"]["ref_scale"] == pytest.approx(1 / out["offset_ratio"])
    assert SACParams.from_dict(out["sac"]).ref_scale == out["sac"]["ref_scale"]


def test_cli_refusal_exit_code(capsys):
    from tuner.cli import main

    assert main(["design", "pfc", "--b-lead", "-1", "--json"]) == 2
    assert "leading coefficient" in capsys.readouterr().err


def test_infeasible_is_a_status():
    # a margin the initial PFC cannot meet with P <= I makes Step 4 infeasible
    r = PFCDesigner("descriptor", margin=0.5).design(*GP, *GR, *paper_initial_pfc(20.0))
    assert r.status == "infeasible_start" and r.iterations == 0
    assert r.num == pytest.approx(tuple(paper_initial_pfc(20.0)[0] / 1.0))


def test_crashed_solver_is_an_exception(monkeypatch):
    import cvxpy as cp

    from tuner.design.pfc import PFCSolverError

    def boom(self, *a, **k):
        raise cp.error.SolverError("simulated crash")

    monkeypatch.setattr(cp.Problem, "solve", boom)
    with pytest.raises(PFCSolverError, match="simulated crash"):
        PFCDesigner("conventional").design(*GP, *GR, *paper_initial_pfc(6.371))


def _check_witness(r, gp):
    """Re-evaluate the certifying LMIs from the witness, independently of the designer."""
    w = r.witness
    P = np.array(w.P)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    na = np.polyadd(np.polymul(gp[0], r.den), np.polymul(r.num, gp[1]))[::-1]   # ascending
    m = na.size - 1
    pw = w.omega ** np.arange(m + 1)
    row = np.array(w.row)
    if w.form == "descriptor":
        # row is na(omega sigma) up to a positive factor (Eq. 31)
        ratio = row / (na * pw)
        assert np.all(ratio > 0) and ratio == pytest.approx(ratio[0], rel=1e-9)
        k = m + 1
        E = np.eye(k)
        E[-1, -1] = 0
        A = np.eye(k, k, 1)
        A[-1] = row
        e = np.eye(k)[-1]
        X = P @ E.T + w.s_D * np.outer(e, e)
        L = A @ X + X.T @ A.T                       # Eq. 32
        assert w.s_D < 0                            # design notes: s_D comes out negative
    else:
        assert row == pytest.approx((na * pw)[:m] / (na[m] * pw[m]), rel=1e-9)
        A = np.eye(m, m, 1)
        A[-1] = -row
        L = P @ A + A.T @ P                         # Eq. 16
    assert np.max(np.linalg.eigvalsh(L)) < 0
    Pf = np.array(w.P_f)
    n = len(r.den) - 1
    assert np.array(w.row_f) == pytest.approx(
        np.array(r.den[::-1][:n]) * w.omega ** (np.arange(n) - n))
    Af = np.eye(n, n, 1)
    Af[-1] = -np.array(w.row_f)
    assert np.all(np.linalg.eigvalsh(Pf) > 0)
    assert np.max(np.linalg.eigvalsh(Pf @ Af + Af.T @ Pf)) < 0   # Eq. 29/37


def test_witness_certifies_descriptor(descriptor):
    _check_witness(descriptor, GP)


def test_witness_certifies_conventional():
    _check_witness(design("conventional", 6.371, max_iterations=10), GP)


@pytest.mark.parametrize("method", ["descriptor", "conventional"])
def test_active_constraint_constrained_optimum(method):
    # desired model Gp + 2/(s - 0.5): the unconstrained fit is the unstable PFC
    # 2/(s - 0.5); the iteration must stay certified and reach the boundary optimum
    gp = ([1.0], [1.0, 2.0, 1.0])
    gr = (np.polyadd([1.0, -0.5], [2.0, 4.0, 2.0]), np.polymul([1.0, 2.0, 1.0], [1, -0.5]))
    f = np.logspace(-2, 1, 12)
    H, g = frequency_data(*gp, *gr, [1.0, 1.0], f, 1)
    assert least_squares_pfc(H, g) == pytest.approx([-0.5, 2.0])   # a_0 < 0: unstable
    r = PFCDesigner(method, max_iterations=300, shortcut=True).design(*gp, *gr, [2.0],
                                                                       [1.0, 1.0], freqs_hz=f)
    assert r.method == method                         # closed form refused, iterated
    assert r.certificate.holds and r.status == "converged"
    _check_witness(r, gp)
    if method == "descriptor":
        # boundary optimum: a_0 -> 0 with the best b_0 for it (1-D least squares)
        h, rr = H[:, 1], g
        b0 = -(h @ rr) / (h @ h)
        J_bound = float(np.sum((rr + h * b0) ** 2))
        assert r.J == pytest.approx(J_bound, rel=1e-3) and r.J >= J_bound
