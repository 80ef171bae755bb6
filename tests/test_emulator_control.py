"""Controller realisations, the stability check, trajectories, excitation, the recorder,
the paddle's minor PD loop."""
import math

import numpy as np
import pytest

from drive_emulator.control import lpp, pid
from drive_emulator.control.base import closed_loop_poly, get_structure, rest_state
from drive_emulator.control.excitation import ExcitationSpec, excitation_signal
from drive_emulator.control.minor_pd import MinorPD, cascade, pd_realization
from drive_emulator.control.trajectory import Square, Stop, Trapezoid
from drive_emulator.plants import discretize_zoh, plant_model
from drive_emulator.sim import DriveConfig, RecorderState, ServoDrive
from drive_emulator.sim.kernel import check_stability, closed_loop
from drive_emulator.sim.recorder import Recorder
from protocol.errors import ConfigError, DesignError, UnknownNameError
from support import lens_params

LPP6 = dict(Kpz=2.6979, az=-0.8214, bz=-1.9653, cz=0.9662, dz=0.8085, ez=-0.7901)
ZS = np.exp(1j * np.array([0.01, 0.3, 1.0, 2.5])) * np.array([1.0, 0.9, 1.1, 0.7])


def real_tf(real, z, col):
    n = real.n_states
    return real.Cc @ np.linalg.solve(z * np.eye(n) - real.Ac, real.Bc[:, col]) + real.Dc[col] \
        if n else real.Dc[col]


def test_lpp_realisation_is_fig6_with_eq15_feedforward():
    p = LPP6
    real = lpp.build(p, 1e-4)
    for z in ZS:
        Cfb = p["Kpz"] * (z * z + p["bz"] * z + p["cz"]) / ((z - 1) * (z + p["az"]))
        Cff = p["Kpz"] * (p["dz"] * z + p["ez"]) / (z + p["az"])
        assert real_tf(real, z, 1) == pytest.approx(-Cfb, rel=1e-12)          # u / y
        assert real_tf(real, z, 0) == pytest.approx(Cfb - Cff, rel=1e-12)     # u / r
        fb = np.polyval(real.fb_num, z) / np.polyval(real.fb_den, z)
        assert fb == pytest.approx(Cfb, rel=1e-12)


def test_pid_realisation_is_sec42():
    Kp, Ki, Kd, a, b, T = 349.0, 66.7, 0.00496, 0.333, 0.664, 5e-4
    real = pid.build(dict(Kp=Kp, Ki=Ki, Kd=Kd, alpha=a, beta=b), T)
    for z in ZS:
        I = Ki * T * (z + 1) / (2 * (z - 1))
        D = Kd * (z - 1) / (T * z)
        assert real_tf(real, z, 0) == pytest.approx(Kp * (I + (1 - a) + D * (1 - b)), rel=1e-11)
        assert real_tf(real, z, 1) == pytest.approx(-Kp * (I + 1 + D), rel=1e-11)


def test_stability_polynomial_is_the_loop_matrix_spectrum():
    """One shared denominator: the realised loop has exactly the designed poles (Eq. 8),
    no feedforward state of its own."""
    pl = discretize_zoh(plant_model("lens"))
    num, den = pl.tf()
    for Kpz in (2.6979, 20.0, 60.0):
        real = lpp.build(dict(LPP6, Kpz=Kpz), 1e-4)
        assert real.n_states == 2
        gamma = closed_loop_poly(real.fb_num, real.fb_den, num, den, 3)
        A, *_ = closed_loop(pl, real, 3)
        eig = np.sort_complex(np.linalg.eigvals(A))
        roots = np.sort_complex(np.roots(np.trim_zeros(gamma, "f")))
        np.testing.assert_allclose(eig, roots, atol=1e-6)
        r_poly = np.max(np.abs(roots))
        if r_poly < 1:
            assert check_stability(real, pl, 3) == pytest.approx(r_poly)
        else:
            with pytest.raises(DesignError, match="max \\|pole\\|"):
                check_stability(real, pl, 3)
    # Eq. 9: order 7 (plant 2 + delay 3 + controller 2)
    assert np.trim_zeros(gamma, "f").size - 1 == 7


def test_an_unstable_controller_pole_is_a_closed_loop_pole():
    """A design whose controller pole -az is outside the unit circle (|az| > 1) with a
    stable designed loop: the realisation has no free-running feedforward filter, its
    loop matrix has exactly the designed closed-loop poles."""
    pl = discretize_zoh(plant_model("lens"))
    p = dict(Kpz=2.0, az=-1.05, bz=-1.9653, cz=0.9662, dz=0.8, ez=-0.79)
    real = lpp.build(p, 1e-4)
    eig = np.sort_complex(np.linalg.eigvals(closed_loop(pl, real, 3)[0]))
    gamma = closed_loop_poly(real.fb_num, real.fb_den, *pl.tf(), 3)
    np.testing.assert_allclose(eig, np.sort_complex(np.roots(gamma)), atol=1e-6)
    assert np.min(np.abs(eig - 1.05)) > 1e-3       # -az is not a pole of the loop


def test_structures_registry_and_what_is_realisable():
    assert get_structure("lpp").param_names == lpp.PARAM_NAMES
    with pytest.raises(UnknownNameError, match="nope"):
        get_structure("nope")
    with pytest.raises(ConfigError, match="cz"):
        lpp.validate(dict(LPP6, cz=float("nan")), 1e-4)
    with pytest.raises(ConfigError, match="Kd"):
        pid.validate(dict(Kp=1.0, Ki=1.0, Kd=float("inf"), alpha=0.0, beta=0.0), 1e-3)
    # no range: a negative Kpz, Kd or a double integrator (az = -1) is a realisable law;
    # whether a drive takes it is the stability of the loop it makes
    lpp.validate(dict(LPP6, Kpz=-1.0, az=-1.0), 1e-4)
    pid.validate(dict(Kp=-1.0, Ki=-1.0, Kd=-1.0, alpha=0.0, beta=0.0), 1e-3)
    p = dict(LPP6, az=-1.0)
    real = lpp.build(p, 1e-4)
    assert real.hold.tolist() == [1.0, 1.0]
    for z in ZS:
        Cfb = p["Kpz"] * (z * z + p["bz"] * z + p["cz"]) / (z - 1) ** 2
        assert real_tf(real, z, 1) == pytest.approx(-Cfb, rel=1e-10)


def test_rest_state_holds_the_command_with_the_filters_at_rest():
    real = lpp.build(LPP6, 1e-4)
    w = np.array([0.7, 0.69, 0.0])
    x = rest_state(real, w, 0.3)
    assert real.Cc @ x + real.Dc @ w == pytest.approx(0.3)
    free = real.hold == 0
    np.testing.assert_allclose(((np.eye(2) - real.Ac) @ x)[free], (real.Bc @ w)[free],
                               atol=1e-12)


# ------------------------------------------------------------------ trajectories
@pytest.mark.parametrize("dist, v, a", [(1.0, 4.0, 40.0), (-0.1, 4.0, 40.0), (3.0, 1.0, 100.0)])
def test_trapezoid_profile(dist, v, a):
    tr = Trapezoid(0.5, dist, v, a)
    t = np.linspace(0, tr.duration + 0.1, 20001)
    x = tr.position(t)
    vel = tr.velocity(t)
    assert x[0] == 0.5 and x[-1] == pytest.approx(0.5 + dist)
    assert np.max(np.abs(vel)) <= v + 1e-12
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(vel))) / dt <= a * (1 + 1e-6)
    np.testing.assert_allclose(np.gradient(x, dt)[1:-1], vel[1:-1], atol=a * dt * 2)
    if abs(dist) < v * v / a:                    # triangular
        assert tr.duration == pytest.approx(2 * math.sqrt(abs(dist) / a))
    with pytest.raises(ConfigError, match="v_max"):
        Trapezoid(0.0, 1.0, 0.0, 1.0)
    with pytest.raises(ConfigError, match="a_max"):
        Trapezoid(0.0, 1.0, 1.0, float("nan"))


def test_square_and_stop():
    sq = Square(1.0, 0.5, 2.0, cycles=1)
    assert sq.position(np.array([0.0, 0.99, 1.0, 1.99, 2.0])).tolist() == [1.5, 1.5, 0.5, 0.5, 1.0]
    st = Stop(0.0, 2.0, 10.0)
    assert st.duration == pytest.approx(0.2)
    assert st.position(np.array([1.0]))[0] == pytest.approx(0.2)
    with pytest.raises(ConfigError, match="period"):
        Square(0.0, 1.0, -1.0)


# ------------------------------------------------------------------ excitation
def test_chirps():
    Ts = 1e-4
    lin = excitation_signal(ExcitationSpec(kind="chirp", f0=10, f1=1000, amplitude=0.3,
                                           duration_s=1.0), Ts)
    assert lin.size == 10000 and np.max(np.abs(lin)) <= 0.3 + 1e-12
    # instantaneous frequency from zero crossings: rises linearly
    zc = np.flatnonzero(np.diff(np.signbit(lin)))
    f_mid = 1.0 / (2 * np.median(np.diff(zc[(zc > 4900) & (zc < 5100)])) * Ts)
    assert f_mid == pytest.approx(505.0, rel=0.05)
    log = excitation_signal(ExcitationSpec(kind="chirp", sweep="log", f0=10, f1=1000,
                                           amplitude=1.0, duration_s=1.0), Ts)
    zc = np.flatnonzero(np.diff(np.signbit(log)))
    f_mid = 1.0 / (2 * np.median(np.diff(zc[(zc > 4800) & (zc < 5200)])) * Ts)
    assert f_mid == pytest.approx(100.0, rel=0.05)          # geometric mean at half time


@pytest.mark.parametrize("phases", ["random", "schroeder"])
def test_multisine_band_amplitude_and_seed(phases):
    Ts = 1e-3
    spec = ExcitationSpec(kind="multisine", f0=5.0, f1=50.0, amplitude=0.2, duration_s=2.0,
                          period_s=1.0, phases=phases, seed=4)
    x = excitation_signal(spec, Ts)
    assert np.max(np.abs(x)) == pytest.approx(0.2)
    np.testing.assert_allclose(x[:1000], x[1000:])          # periodic
    X = np.abs(np.fft.rfft(x[:1000]))
    lines = np.flatnonzero(X > 1e-9 * X.max())
    assert lines.min() == 5 and lines.max() == 50 and lines.size == 46
    again = excitation_signal(spec, Ts)
    np.testing.assert_array_equal(x, again)
    other = excitation_signal(ExcitationSpec(**{**spec.__dict__, "seed": 5}), Ts)
    assert (np.max(np.abs(x - other)) > 1e-3) == (phases == "random")


def test_schroeder_has_a_lower_crest_factor_than_equal_phases():
    Ts = 1e-3
    s = excitation_signal(ExcitationSpec(kind="multisine", f0=1, f1=200, amplitude=1.0,
                                         duration_s=1.0, phases="schroeder"), Ts)
    crest = 1.0 / np.sqrt(np.mean(s ** 2))
    assert crest < 2.0          # all-cosine in phase would be ~ sqrt(2 * 200) = 20


@pytest.mark.parametrize("kw, match", [
    (dict(kind="noise"), "kind"), (dict(point="speed"), "point"),
    (dict(f0=10.0, f1=5.0), "f0"), (dict(f1=6000.0), "Nyquist"),
    (dict(amplitude=-1.0), "amplitude"), (dict(duration_s=0.0), "duration_s"),
    (dict(kind="chirp", sweep="log", f0=0.0), "f0"), (dict(amplitude=float("nan")), "amplitude"),
])
def test_bad_excitation_is_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        excitation_signal(ExcitationSpec(**kw), 1e-4)


def test_excitation_at_reference_and_torque_in_the_drive():
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6))
    d.enable()
    d.excitation.configure(kind="chirp", f0=1, f1=100, amplitude=0.5, duration_s=0.01,
                           point="reference")
    d.advance(10)
    k = d.excitation.start()
    assert k == 10 and d.excitation.active
    s = d.advance(200)
    np.testing.assert_array_equal(s["reference"], s["excitation"])
    assert np.all(s["excitation"][100:] == 0.0) and not d.excitation.active
    d.excitation.configure(kind="multisine", f0=10, f1=500, amplitude=0.1, duration_s=0.05,
                           point="torque")
    d.excitation.start()
    s = d.advance(100)
    np.testing.assert_array_equal(s["reference"], 0.0)
    assert np.max(np.abs(s["excitation"])) == pytest.approx(0.1)
    d.excitation.stop()
    assert np.all(d.advance(10)["excitation"] == 0.0)


# ------------------------------------------------------------------ recorder
def feed_counting(rec, k0, n):
    rec.feed(k0, {"a": np.arange(k0, k0 + n, dtype=float), "b": -np.arange(k0, k0 + n,
                                                                         dtype=float)})


def test_recorder_trigger_now_decimation_and_done():
    r = Recorder(("a", "b"))
    r.configure(["a"], length=10, decimation=3)
    assert r.state == RecorderState.IDLE
    feed_counting(r, 0, 5)
    assert r.count == 0
    r.arm(5)
    assert r.state == RecorderState.TRIGGERED
    feed_counting(r, 5, 7)
    feed_counting(r, 12, 100)
    assert r.state == RecorderState.DONE
    d = r.data()
    assert d["a"].tolist() == [5.0 + 3 * i for i in range(10)]
    assert d["sample_index"].tolist() == d["a"].astype(int).tolist()
    feed_counting(r, 112, 10)          # done: nothing more stored
    assert r.data()["a"][-1] == 32.0


def test_recorder_pre_trigger_and_ring_wrap():
    r = Recorder(("a", "b"))
    r.configure(["a", "b"], length=8, trigger="move", pre_trigger=3)
    r.arm(0)
    feed_counting(r, 0, 25)            # ring wraps several times while armed
    assert r.state == RecorderState.ARMED and r.count == 8
    r.notify("excitation", 25)         # not our trigger
    assert r.state == RecorderState.ARMED
    r.notify("move", 25)
    assert r.state == RecorderState.TRIGGERED and r.trigger_index == 25
    feed_counting(r, 25, 2)
    feed_counting(r, 27, 10)
    assert r.state == RecorderState.DONE
    d = r.data()
    assert d["a"].tolist() == list(range(22, 30))        # 3 before the trigger, 5 after
    assert d["b"].tolist() == [-v for v in range(22, 30)]
    assert d["sample_index"].tolist() == list(range(22, 30))


def test_recorder_in_the_drive_triggers_on_move_and_excitation():
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6))
    d.enable()
    d.recorder.configure(["reference", "lens_position"], length=100, trigger="move",
                         pre_trigger=10)
    d.arm_recorder()
    d.advance(50)
    d.set_position_setpoint(0.0)                 # CSP setpoint: no trigger
    assert d.recorder.state == RecorderState.ARMED
    d.step(1.0)
    s = d.advance(200)
    assert d.recorder.state == RecorderState.DONE
    rec = d.recorder.data()
    assert rec["sample_index"][0] == 40 and rec["sample_index"][10] == 50
    np.testing.assert_array_equal(rec["reference"][10:], 1.0)
    np.testing.assert_array_equal(rec["lens_position"][10:], s["lens_position"][:90])
    d.recorder.configure(["excitation"], length=20, trigger="excitation")
    d.arm_recorder()
    d.excitation.configure(kind="chirp", f0=10, f1=100, amplitude=0.1, duration_s=0.1)
    d.advance(5)
    d.excitation.start()
    s = d.advance(30)
    np.testing.assert_array_equal(d.recorder.data()["excitation"], s["excitation"][:20])
    with pytest.raises(UnknownNameError, match="nope"):
        d.recorder.configure(["nope"], length=10)
    with pytest.raises(ConfigError, match="pre_trigger"):
        d.recorder.configure(["position"], length=10, pre_trigger=10)
    with pytest.raises(ConfigError, match="length"):
        d.recorder.configure(["position"], length=0)


# ------------------------------------------------------------------ paddle minor PD
def test_minor_pd_realisation_and_cascade():
    Ts, pdp = 2e-3, MinorPD(3.5, 1.0, 1e-3)
    pdr = pd_realization(pdp, Ts)
    for z in ZS:
        F = (2 / Ts) * (z - 1) / (z + 1)
        D = F / (pdp.tau * F + 1)                      # Tustin of s/(tau s + 1)
        assert real_tf(pdr, z, 2) == pytest.approx(3.5)
        assert real_tf(pdr, z, 1) == pytest.approx(-(3.5 + 1.0 * D), rel=1e-12)
    outer = pid.build(dict(Kp=2.0, Ki=0.5, Kd=0.1, alpha=0.0, beta=0.0), Ts)
    cas = cascade(outer, pdp, Ts)
    for z in ZS:
        Co = -real_tf(outer, z, 1)
        F = (2 / Ts) * (z - 1) / (z + 1)
        D = F / (pdp.tau * F + 1)
        assert real_tf(cas, z, 1) == pytest.approx(-(3.5 * Co + 3.5 + D), rel=1e-9)
        fb = np.polyval(cas.fb_num, z) / np.polyval(cas.fb_den, z)
        assert fb == pytest.approx(3.5 * Co + 3.5 + D, rel=1e-8)
    with pytest.raises(ConfigError, match="tau"):
        MinorPD(3.5, 1.0, 0.0)


def test_paddle_drive_with_minor_pd_tracks_like_the_catalog_pd_model():
    """u_p step through the drive's discrete minor PD on the torque plant, against the
    catalog's continuous PD model (paddle-pd) run open loop: close at 2 ms."""
    from scipy import signal

    from protocol.catalog import get_model

    # outer loop: unity pass-through is not a structure; use a slow PI on the PD plant
    p = dict(Kp=0.5, Ki=0.5, Kd=0.0, alpha=0.0, beta=0.0)
    d = ServoDrive(DriveConfig(plant="paddle", variant="P2", structure="pid", params=p,
                               minor_pd=True))
    assert d.nominal_model.input_unit == "rad"
    d.enable()
    d.step(1.0)
    s = d.advance(15000)                                # 30 s
    assert abs(s["theta_1"][-1] - 1.0) < 1e-2
    # the same outer PI around the continuous PD model (paddle-pd), discretised
    ref = ServoDrive(DriveConfig(plant="paddle-pd", variant="P2", structure="pid", params=p))
    ref.enable()
    ref.step(1.0)
    s2 = ref.advance(15000)
    assert np.max(np.abs(s["theta_1"] - s2["theta_1"])) < 0.03
    m = get_model("paddle", "P2")
    assert signal.ss2tf(*m.ss())[0].shape[1] == 5


def test_common_factors_are_cancelled_minimal_realisation():
    """A PID without integral action has no state at z = 1 (nothing would drive it, and
    the loop matrix would carry a pole on the unit circle): the realisation is minimal."""
    T = 5e-4
    p = dict(Kp=0.3, Ki=0.0, Kd=0.1, alpha=0.0, beta=0.0)
    real = pid.build(p, T)
    assert real.n_states == 1 and real.hold.tolist() == [0.0]
    for z in ZS:
        D = p["Kd"] * (z - 1) / (T * z)
        assert real_tf(real, z, 1) == pytest.approx(-p["Kp"] * (1 + D), rel=1e-11)
    assert pid.build(dict(p, Kd=0.0), T).n_states == 0
    d = ServoDrive(DriveConfig(plant="arm", structure="pid", params=p))
    d.enable()
    assert d.state_vector().size == d.plant.n_states + d.delay_samples + 1


@pytest.mark.parametrize("scale", [1e-100, 1.0, 1e100])
def test_common_factor_test_is_relative_to_the_gain(scale):
    """Whether a pole cancels depends on the law's shape, not on its units: an LPP of a
    plant 1e100 times as stiff (gains 1e-100 times as large) keeps both of its states."""
    base = lens_params()
    p = dict(base, Kpz=base["Kpz"] * scale)
    assert lpp.build(p, 1e-4).n_states == lpp.build(base, 1e-4).n_states == 2
