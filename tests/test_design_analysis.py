"""Loop simulator, closed-loop poles, step metrics, margins, trajectories."""
import math

import numpy as np
import pytest

from protocol.catalog import get_model
from protocol.errors import ConfigError, DesignError
from tuner.design import analysis as an
from tuner.design.direct import pid_triple_pole
from tuner.design.discrete import zoh
from tuner.design.lpp import design_digital_pid, design_lens
from tuner.design.pzc import digital_pzc


@pytest.fixture(scope="module")
def lens_loop():
    model = get_model("lens")
    d = design_lens(model, 0.006)
    z = digital_pzc(d)
    return model, zoh(model), d, an.lens_controller(d.Kpz, d.az, d.bz, d.cz, z.dz, z.ez)


def test_block_simulation_matches_closed_loop_state_space(lens_loop):
    """The difference-equation loop equals iterating the combined block state matrix."""
    _, plant, _, ctrl = lens_loop
    rng = np.random.default_rng(1)
    r = np.cumsum(rng.normal(size=400))
    res = an.simulate_loop(plant, ctrl, r)
    A, B, C = an.loop_matrix(plant, ctrl)
    x = np.zeros(A.shape[0])
    y = np.empty(r.size)
    for k in range(r.size):
        y[k] = (C @ x)[0]
        x = A @ x + B[:, 0] * r[k]
    np.testing.assert_allclose(res.y[0], y, rtol=1e-9, atol=1e-9 * np.max(np.abs(y)))


def test_closed_loop_poles_contain_assigned_and_determined(lens_loop):
    _, plant, d, ctrl = lens_loop
    cl = an.closed_loop_poles(plant, ctrl)
    assert cl.size == 7
    for p in np.concatenate((d.assigned_poles, d.determined_poles)):
        assert np.min(np.abs(cl - p)) < 1e-6


def test_feedforward_does_not_move_poles(lens_loop):
    _, plant, d, ctrl = lens_loop
    np.testing.assert_allclose(
        np.sort_complex(an.closed_loop_poles(plant, ctrl)),
        np.sort_complex(an.lens_loop_poles(plant, d.Kpz, d.az, d.bz, d.cz)), atol=1e-9)


def test_pid_loop_delay_and_poles():
    d = design_digital_pid(get_model("arm-onemass"), -200)
    plant = zoh(get_model("arm-onemass"))
    ctrl = an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts)
    cl = an.closed_loop_poles(plant, ctrl)
    zp = math.exp(-200 * d.Ts)
    assert np.sum(np.abs(cl - zp) < 1e-3) == 3          # the triple pole (perturbed ~eps^1/3)
    for q in d.determined_poles:
        assert np.min(np.abs(cl - q)) < 1e-8
    r = an.step_reference(4000)
    res = an.simulate_loop(plant, ctrl, r)
    assert res.y[0, :2].tolist() == [0.0, 0.0]          # 1 delay + ZOH: y moves at k = 2
    assert res.y[0, 2] != 0.0
    assert abs(res.y[0, -1] - 1.0) < 1e-6


def test_reference_zeros(lens_loop):
    _, plant, d, ctrl = lens_loop
    z = an.reference_zeros(plant, ctrl)
    assert np.min(np.abs(z - d.assigned_poles[0])) < 1e-9
    assert np.min(np.abs(z - np.roots(plant.num)[0])) < 1e-12


def test_step_metrics_first_order():
    t = np.linspace(0, 10, 100001)
    y = 1 - np.exp(-t)
    m = an.step_metrics(t, y, 1.0)
    assert m.overshoot_pct == 0.0
    assert m.rise_time == pytest.approx(math.log(9), rel=1e-6)
    assert m.settling_time == pytest.approx(math.log(50), abs=2e-4)


def test_step_metrics_second_order():
    zeta, wn = 0.3, 10.0
    t = np.linspace(0, 5, 50001)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                      * np.sin(wd * t))
    m = an.step_metrics(t, y, 1.0)
    assert m.overshoot_pct == pytest.approx(100 * math.exp(-zeta * math.pi /
                                                           math.sqrt(1 - zeta ** 2)), rel=1e-4)
    assert m.peak_time == pytest.approx(math.pi / wd, abs=1e-3)


def test_step_metrics_bad_input():
    with pytest.raises(ConfigError):
        an.step_metrics([0, 1], [0, 0])
    with pytest.raises(ConfigError):
        an.step_metrics([0, 1, 2], [0, 1])


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:stability_margins")
def test_margins_match_python_control(lens_loop):
    control = pytest.importorskip("control")
    _, plant, d, _ = lens_loop
    ctrl = an.lens_controller(d.Kpz, d.az, d.bz, d.cz)
    m = an.margins(plant, ctrl)
    L = (control.tf(ctrl.num_y, ctrl.den, plant.Ts) * control.tf(plant.num, plant.den,
                                                                     plant.Ts)
         * control.tf([1], [1] + [0] * plant.delay, plant.Ts))
    gm, pm, wcg, wcp = control.margin(L)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=0.02)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert m.phase_crossover_hz == pytest.approx(wcg / (2 * math.pi), rel=1e-3)
    assert m.gain_crossover_hz == pytest.approx(wcp / (2 * math.pi), rel=1e-3)


def test_trapezoid_and_triangle():
    pos, vel = an.trapezoid(0.5, 5.0, 100.0, 1e-4, t_end=0.3)
    assert pos[0] == 0.0 and pos[-1] == pytest.approx(0.5)
    assert np.max(vel) == pytest.approx(5.0)
    assert np.sum(vel) * 1e-4 == pytest.approx(0.5, rel=1e-3)
    assert np.all(np.diff(pos) >= -1e-15)
    pos, vel = an.trapezoid(-0.01, 5.0, 100.0, 1e-4)       # triangle, negative
    assert pos[-1] == pytest.approx(-0.01)
    assert np.min(vel) == pytest.approx(-math.sqrt(0.01 * 100.0), rel=1e-3)
    with pytest.raises(ConfigError, match="v_max"):
        an.trapezoid(1.0, 0.0, 1.0, 1e-3)


def test_continuous_pid_loop_poles_and_pzc_on_the_arm():
    d = pid_triple_pole(71.07, 0.2067, 200)
    one = get_model("arm-onemass")
    np.testing.assert_allclose(an.continuous_pid_poles(one, d.Kp, d.Ki, d.Kd),
                               [-200] * 3, atol=0.05)
    arm = get_model("arm")
    osc = an.oscillating_pair(an.continuous_pid_poles(arm, d.Kp, d.Ki, d.Kd))
    from tuner.design.direct import with_zeros

    pz = with_zeros(d, osc)
    r, v = an.trapezoid(0.5, 5.0, 100.0, 1e-4, t_end=0.6)
    res_m = an.simulate_continuous_pid(arm, d.Kp, d.Ki, d.Kd, d.alpha, d.beta, r, v, 1e-4)
    res_p = an.simulate_continuous_pid(arm, pz.Kp, pz.Ki, pz.Kd, pz.alpha, pz.beta, r, v,
                                       1e-4)
    rv_m = an.residual_vibration(res_m.t, res_m.y[1], 0.5, 0.17)
    rv_p = an.residual_vibration(res_p.t, res_p.y[1], 0.5, 0.17)
    assert rv_p < rv_m / 5                                # vibration suppressed by PZC


def test_continuous_pid_needs_cb_zero():
    from protocol.plant import PlantModel

    m = PlantModel(name="x", Ts=1e-3, num=[1.0, 1.0], den=[1.0, 2.0, 1.0])
    with pytest.raises(DesignError, match="C B"):
        an.continuous_pid_loop(m, 1.0, 1.0, 1.0, 0.0, 0.0)


def test_controller_validation():
    with pytest.raises(ConfigError, match="causal"):
        an.DiscreteController(num_r=[1.0, 0, 0, 0], num_y=[1.0], den=[1.0, -1.0])
    with pytest.raises(ConfigError, match="finite"):
        an.DiscreteController(num_r=[float("nan")], num_y=[1.0], den=[1.0, -1.0])


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_simulation_matches_state_matrix_for_any_delay(delay):
    model = get_model("arm")
    d = design_digital_pid(get_model("arm-onemass"), -150, delay=delay)
    plant = zoh(model, d.Ts, delay)
    ctrl = an.pid_controller(d.Kp, d.Ki, d.Kd, d.alpha, d.beta, d.Ts)
    r, _ = an.trapezoid(0.2, 2.0, 50.0, d.Ts, t_end=0.3)
    res = an.simulate_loop(plant, ctrl, r)
    A, B, C = an.loop_matrix(plant, ctrl)
    assert A.shape[0] == 4 + delay + 2
    x = np.zeros(A.shape[0])
    y = np.empty((2, r.size))
    for k in range(r.size):
        y[:, k] = C @ x
        x = A @ x + B[:, 0] * r[k]
    np.testing.assert_allclose(res.y, y, rtol=1e-9, atol=1e-12)
