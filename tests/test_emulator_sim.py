"""The stepper against an independent reference, fast path vs per-sample path,
saturation / anti-windup, noise, quantisation, determinism, parameter swaps, modes."""
import math

import numpy as np
import pytest
from scipy import signal

from drive_emulator.control.trajectory import Square
from drive_emulator.sim import DriveConfig, ServoDrive
from protocol.catalog import get_model
from protocol.errors import ConfigError, DesignError, UnknownNameError

# Urakawa Table 1, tau = 6 ms; FF normalised (docs/design-notes.md: the printed dz, ez
# are Kpz*dz, Kpz*ez)
LPP6 = dict(Kpz=2.6979, az=-0.8214, bz=-1.9653, cz=0.9662, dz=0.8085, ez=-0.7901)
LPP6_NOFF = dict(LPP6, dz=0.0, ez=0.0)
GP, T0, P = 71.07, 0.2067, 200.0


def arm_pid(alpha=1.0 / 3.0, beta=0.664):
    Kp = 3 * P ** 2 * T0 / GP
    return dict(Kp=Kp, Ki=P / 3, Kd=(3 * P * T0 - 1) / (Kp * GP), alpha=alpha, beta=beta)


# ----------------------------------------------------------------------- reference
def reference_loop(model, structure, params, r, delay, Ts, limit=None, exc=None,
                   noise=None):
    """Independent block-wise reference: ZOH by cont2discrete, a delay list, the
    controller's difference equations in direct form (with ``limit``: the output is
    clipped and the integrator winds up, i.e. no anti-windup)."""
    A, B, C, D = model.ss()
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), Ts, method="zoh")
    x = np.zeros(Ad.shape[0])
    line = [0.0] * delay
    n = len(r)
    exc = np.zeros(n) if exc is None else exc
    noise = np.zeros(n) if noise is None else noise
    y_out, u_out, ym_out = np.zeros((n, Cd.shape[0])), np.zeros(n), np.zeros(n)
    hist = {"u": [0.0, 0.0], "e": [0.0, 0.0], "r": [0.0, 0.0], "y": [0.0], "I": 0.0}
    for k in range(n):
        y = Cd @ x
        ym = y[0] + noise[k]
        e = r[k] - ym
        if structure == "lpp":
            p = params
            # (z-1)(z+az) u = Kpz (z^2+bz z+cz) e - Kpz (dz z+ez)(z-1) r
            u = (1 - p["az"]) * hist["u"][0] + p["az"] * hist["u"][1] \
                + p["Kpz"] * (e + p["bz"] * hist["e"][0] + p["cz"] * hist["e"][1]) \
                - p["Kpz"] * (p["dz"] * r[k] + (p["ez"] - p["dz"]) * hist["r"][0]
                              - p["ez"] * hist["r"][1])
        else:
            p = params
            e1 = hist["r"][0] - hist["y"][0]
            hist["I"] += p["Ki"] * Ts / 2 * (e + e1)
            s_now = (1 - p["beta"]) * r[k] - ym
            s_prev = (1 - p["beta"]) * hist["r"][0] - hist["y"][0]
            u = p["Kp"] * (hist["I"] + (1 - p["alpha"]) * r[k] - ym
                           + p["Kd"] / Ts * (s_now - s_prev))
        hist["u"] = [u, hist["u"][0]]
        hist["e"] = [e, hist["e"][0]]
        hist["r"] = [r[k], hist["r"][0]]
        hist["y"] = [ym]
        cmd = u + exc[k]
        if limit is not None:       # output clipped, integrator winds up
            cmd = min(max(cmd, -limit), limit)
        line.append(cmd)
        up = line.pop(0)
        x = Ad @ x + Bd[:, 0] * up
        y_out[k], u_out[k], ym_out[k] = y, cmd, ym
    return y_out, u_out, ym_out


def run(cfg, n, target=1.0, move=None):
    d = ServoDrive(cfg)
    d.enable()
    if move is None:
        d.step(target)
    else:
        d.start_move(*move)
    return d, d.advance(n)


@pytest.mark.parametrize("fast", [True, False])
def test_lens_loop_matches_independent_reference(fast):
    n = 3000
    d, s = run(DriveConfig(plant="lens", structure="lpp", params=LPP6, fast_path=fast), n)
    y, u, _ = reference_loop(get_model("lens"), "lpp", LPP6, np.ones(n), 3, 1e-4)
    assert np.max(np.abs(s["lens_position"] - y[:, 0])) < 1e-9
    assert np.max(np.abs(s["command"] - u)) < 1e-9 * np.max(np.abs(u))
    np.testing.assert_array_equal(s["position"], s["lens_position"])
    np.testing.assert_allclose(s["error"], s["reference"] - s["position"])
    # the delay line: plant input = command 3 samples earlier
    np.testing.assert_allclose(s["plant_input"][3:], s["command"][:-3], rtol=0, atol=1e-12)


@pytest.mark.parametrize("fast", [True, False])
def test_arm_pid_loop_matches_independent_reference(fast):
    n = 2000
    p = arm_pid()
    d, s = run(DriveConfig(plant="arm", structure="pid", params=p, fast_path=fast), n,
               move=(1.0, 4.0, 40.0))
    r = s["reference"]
    y, u, _ = reference_loop(get_model("arm"), "pid", p, r, 1, 5e-4)
    assert np.max(np.abs(s["motor_angle"] - y[:, 0])) < 1e-9
    assert np.max(np.abs(s["arm_angle"] - y[:, 1])) < 1e-9
    assert np.max(np.abs(s["command"] - u)) < 1e-9 * np.max(np.abs(u))


def test_fast_and_per_sample_paths_agree_with_excitation_noise_disturbance():
    out = []
    for fast in (True, False):
        d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6,
                                   noise_std=1e-3, seed=7, fast_path=fast))
        d.enable()
        d.excitation.configure(kind="multisine", f0=5, f1=300, amplitude=0.05,
                               duration_s=0.2, point="torque", seed=3)
        d.excitation.start()
        d.set_disturbance(0.02)
        a = d.advance(1500)
        d.step(2.0)
        b = d.advance(2500)
        out.append({k: np.r_[a[k], b[k]] for k in a})
    for k in out[0]:
        scale = max(1.0, np.max(np.abs(out[0][k])))
        assert np.max(np.abs(out[0][k] - out[1][k])) < 1e-9 * scale, k


def test_noise_is_deterministic_for_a_seed_and_chunking_does_not_matter():
    def go(seed, chunks):
        d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6,
                                   noise_std=0.01, seed=seed))
        d.enable()
        d.step(1.0)
        return np.concatenate([d.advance(c)["position"] for c in chunks])

    a = go(1, [1000])
    np.testing.assert_array_equal(a, go(1, [1000]))
    np.testing.assert_allclose(a, go(1, [1, 299, 700]), rtol=0, atol=1e-12)
    assert np.max(np.abs(a - go(2, [1000]))) > 1e-3


def test_noise_statistics_and_reference_loop_with_noise():
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6, noise_std=0.01,
                               seed=5))
    d.enable()
    d.step(1.0)
    s = d.advance(20000)
    e = s["position"] - s["lens_position"]
    assert abs(np.std(e) - 0.01) < 0.0005 and abs(np.mean(e)) < 0.0005
    y, _, _ = reference_loop(get_model("lens"), "lpp", LPP6, np.ones(20000), 3, 1e-4,
                             noise=e)
    assert np.max(np.abs(s["lens_position"] - y[:, 0])) < 1e-9


def test_encoder_quantisation():
    res = 0.01
    d, s = run(DriveConfig(plant="lens", structure="lpp", params=LPP6,
                           encoder_resolution=res), 5000)
    q = s["position"] / res
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)
    assert np.max(np.abs(s["position"] - s["lens_position"])) <= res / 2 + 1e-12
    assert abs(s["lens_position"][-1] - 1.0) < res
    arm = ServoDrive(DriveConfig(plant="arm", structure="pid", params=arm_pid(),
                                 encoder_counts_per_rev=1000))
    arm.enable()
    arm.start_move(1.0, 4.0, 40.0)
    sa = arm.advance(1000)
    c = sa["position"] / (2 * math.pi / 1000)
    np.testing.assert_allclose(c, np.round(c), atol=1e-9)


def awu_reference(params, r, limit, n):
    """The anti-windup law of drive_emulator.control.lpp written out: partial fractions
    1 + K_I/(z-1) + K_F/(z+az), the integrator I held in saturated samples."""
    from drive_emulator.plants import discretize_zoh, plant_model

    pl = discretize_zoh(plant_model("lens"))
    Ad, Bd, Cd = pl.Ad, pl.Bd[:, 0], pl.Cd[0]
    Kpz, az, bz, cz, dz, ez = (params[k] for k in ("Kpz", "az", "bz", "cz", "dz", "ez"))
    KI = (1 + bz + cz) / (1 + az)
    KF = (az * az - bz * az + cz) / -(1 + az)
    x = np.zeros(2)
    I = F = G = 0.0
    line = [0.0, 0.0, 0.0]
    ys = np.zeros(n)
    us = np.zeros(n)
    for k in range(n):
        y = Cd @ x
        e = r - y
        u = Kpz * (e + KI * I + KF * F) - Kpz * (dz * r + (ez - dz * az) * G)
        cmd = min(max(u, -limit), limit)
        if cmd == u:
            I += e
        F = -az * F + e
        G = -az * G + r
        line.append(cmd)
        x = Ad @ x + Bd * line.pop(0)
        ys[k], us[k] = y, cmd
    return ys, us


@pytest.mark.parametrize("fast", [True, False])
def test_saturation_and_anti_windup(fast):
    n, lim, target = 6000, 0.8, 2.0      # steady command 0.75, first command 5.4
    d, s = run(DriveConfig(plant="lens", structure="lpp", params=LPP6_NOFF, torque_limit=lim,
                           fast_path=fast), n, target=target)
    assert np.max(np.abs(s["command"])) <= lim + 1e-15
    assert np.sum(np.abs(s["command"]) == lim) > 10          # it did saturate
    y, u = awu_reference(LPP6_NOFF, target, lim, n)
    assert np.max(np.abs(s["lens_position"] - y)) < 1e-9 * target
    assert np.max(np.abs(s["command"] - u)) < 1e-9
    # anti-windup matters: clipping only the output (integrator winds up) overshoots more
    yw2, _, _ = reference_loop(get_model("lens"), "lpp", LPP6_NOFF, np.full(n, target), 3,
                               1e-4, limit=lim)
    y_wind = yw2[:, 0]
    os_awu = (y.max() - target) / target
    os_wind = (y_wind.max() - target) / target
    assert os_wind > 2 * os_awu + 0.01, (os_awu, os_wind)
    assert abs(s["lens_position"][-1] - target) < 1e-6


@pytest.mark.parametrize("fast", [True, False])
def test_pid_anti_windup_keeps_the_integrator_at_the_limit(fast):
    lim = 2.0
    d = ServoDrive(DriveConfig(plant="arm", structure="pid", params=arm_pid(),
                               torque_limit=lim, fast_path=fast))
    d.enable()
    d.step(3.0)
    s = d.advance(4000)
    assert np.max(np.abs(s["command"])) <= lim
    assert np.sum(s["command"] == lim) > 20
    assert abs(s["motor_angle"][-1] - 3.0) < 1e-3
    # without anti-windup (integrator winds up while clipped) the overshoot is larger
    yw, _, _ = reference_loop(get_model("arm"), "pid", arm_pid(), np.full(4000, 3.0), 1,
                              5e-4, limit=lim)
    os_awu = s["motor_angle"].max() - 3.0
    os_wind = yw[:, 0].max() - 3.0
    assert os_wind > 2 * max(os_awu, 0.0) + 0.01, (os_awu, os_wind)


def test_load_disturbance_is_rejected_by_the_integrator():
    d = ServoDrive(DriveConfig(plant="arm", structure="pid", params=arm_pid()))
    d.enable()
    d.set_position_setpoint(0.0)
    d.set_disturbance(0.5)
    s = d.advance(20000)
    assert np.max(np.abs(s["motor_angle"])) > 1e-4
    assert abs(s["motor_angle"][-1]) < 1e-6
    assert s["command"][-1] == pytest.approx(-0.5, rel=1e-4)
    with pytest.raises(ConfigError, match="disturbance"):
        d.set_disturbance(float("nan"))


# ----------------------------------------------------------------------- parameters
def test_bad_parameter_sets_are_refused_and_nothing_is_half_applied():
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6))
    d.enable()
    d.step(1.0)
    before = d.advance(100)
    cases = [
        (dict(LPP6, bz=float("nan")), ConfigError, "bz"),
        (dict(LPP6, Kpz=float("inf")), ConfigError, "Kpz"),
        # no ranges: these are refused because the loop they make is unstable
        (dict(LPP6, Kpz=-1.0), DesignError, "unstable"),
        (dict(LPP6, az=1e6), DesignError, "unstable"),
        ({k: v for k, v in LPP6.items() if k != "cz"}, ConfigError, "cz"),
        (dict(LPP6, Kp=1.0), UnknownNameError, "Kp"),
        # Table 1, tau = 2.2 ms: q3 = -1.2242 outside the unit circle
        (dict(Kpz=104.5798, az=1.2349, bz=-1.8977, cz=0.9021, dz=0.0, ez=0.0), DesignError,
         r"max \|pole\| = 1\.22"),
        (dict(LPP6, Kpz=60.0), DesignError, "unstable"),
    ]
    for params, exc, match in cases:
        with pytest.raises(exc, match=match):
            d.apply_params(params)
        assert d.active_params == LPP6
    with pytest.raises(UnknownNameError, match="nope"):
        d.apply_params(LPP6, structure="nope")
    with pytest.raises(ConfigError, match="alpha"):
        d.apply_params(dict(arm_pid(), alpha=float("nan")), structure="pid")
    assert d.structure == "lpp"
    # the loop runs on, unchanged: same as an undisturbed drive
    ref = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6))
    ref.enable()
    ref.step(1.0)
    ref.advance(100)
    np.testing.assert_array_equal(d.advance(500)["position"], ref.advance(500)["position"])
    assert before["position"].size == 100


def test_parameter_swap_between_two_samples_acts_from_the_next():
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6_NOFF))
    d.enable()
    d.step(1.0)
    a = d.advance(700)
    d.apply_params(LPP6)
    assert d.active_params == LPP6          # no staged copy in the core: swapped at once
    b = d.advance(1300)
    # reference: the per-sample path with the same swap
    e = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6_NOFF,
                               fast_path=False))
    e.enable()
    e.step(1.0)
    a2 = e.advance(700)
    e.apply_params(LPP6)
    b2 = e.advance(1300)
    np.testing.assert_allclose(np.r_[a["position"], b["position"]],
                               np.r_[a2["position"], b2["position"]], atol=1e-12)
    # the new set takes over bumplessly: the command continues, and from rest the loop
    # is the new set's loop at rest (the old set's states are not reused as numbers in
    # the new set's coordinates)
    assert abs(b["command"][0] - a["command"][-1]) < 1e-6 * abs(a["command"][-1])
    assert abs(b["position"][-1] - 1.0) < 1e-3


def test_a_set_taken_over_at_rest_away_from_zero_is_the_designed_loop():
    """At rest at x0 = 0.7 under one set, commit another (with feedforward) and move:
    the response is the new set's loop started at rest at x0, exactly."""
    d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6_NOFF))
    d.enable()
    d.step(0.7)
    d.advance(20000)
    d.apply_params(LPP6)
    d.advance(5)
    d.step(1.0)
    y = d.advance(600)["lens_position"]
    e = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=LPP6))
    e.enable()
    e.step(0.3)
    y_ref = e.advance(600)["lens_position"] + 0.7
    np.testing.assert_allclose(y, y_ref, atol=1e-9)


def test_validate_params_and_names():
    d = ServoDrive(DriveConfig(plant="arm", structure="pid"))
    assert d.param_names() == ("Kp", "Ki", "Kd", "alpha", "beta")
    assert d.param_names("lpp") == ("Kpz", "az", "bz", "cz", "dz", "ez")
    d.validate_params(arm_pid())
    assert d.active_params is None
    with pytest.raises(ConfigError, match="no controller parameter set"):
        d.enable()
    with pytest.raises(DesignError, match="unstable"):
        d.validate_params(dict(arm_pid(), Kp=1e5))


# ----------------------------------------------------------------------- modes
def test_disabled_drive_commands_zero_and_reference_tracks_actual():
    d = ServoDrive(DriveConfig(plant="arm", structure="pid", params=arm_pid()))
    d.set_disturbance(0.01)
    s = d.advance(400)
    assert not d.enabled
    np.testing.assert_array_equal(s["command"], 0.0)
    np.testing.assert_array_equal(s["reference"], s["position"])
    np.testing.assert_array_equal(s["error"], 0.0)
    assert s["motor_angle"][-1] > 0.0                 # the disturbance moves it open loop
    d.set_disturbance(0.0)
    d.enable()
    assert d.reference == pytest.approx(s["position"][-1])
    c = d.advance_cycle()
    assert c.sample_index == 410 and c.command != 0.0
    d.disable()
    assert d.advance(5)["command"].tolist() == [0.0] * 5


def test_move_profile_quick_stop_and_cycles():
    d = ServoDrive(DriveConfig(plant="arm", structure="pid", params=arm_pid(),
                               cycle_ratio=2))
    d.enable()
    d.start_move(2.0, 4.0, 40.0)
    assert not d.move_done
    s = d.advance(300)                                # 0.15 s: accelerating, then cruising
    v = np.diff(s["reference"]) / 5e-4
    assert np.max(v) <= 4.0 + 1e-9 and np.max(np.abs(np.diff(v))) / 5e-4 <= 40.0 + 1e-6
    d.quick_stop(100.0)
    s2 = d.advance(200)
    v2 = np.diff(s2["reference"]) / 5e-4
    assert abs(v2[-1]) < 1e-9 and d.move_done
    assert s2["reference"][-1] < 2.0
    c = d.advance_cycle()
    assert c.sample_index == 502
    d.start_trajectory(Square(center=0.0, amplitude=0.1, period=0.02, cycles=2))
    s3 = d.advance(100)
    assert set(np.round(s3["reference"][:80], 12)) == {0.1, -0.1}
    assert s3["reference"][-1] == 0.0 and d.move_done


# ----------------------------------------------------------------------- property
from hypothesis import given, settings, strategies as st  # noqa: E402


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(chunks=st.lists(st.integers(1, 700), min_size=1, max_size=6),
       limit=st.one_of(st.none(), st.floats(0.5, 3.0)),
       target=st.floats(-3.0, 3.0), kpz_scale=st.floats(0.5, 1.5),
       noise=st.sampled_from([0.0, 1e-3]))
def test_fast_path_equals_per_sample_path(chunks, limit, target, kpz_scale, noise):
    p = dict(LPP6, Kpz=LPP6["Kpz"] * kpz_scale)
    outs = []
    for fast in (True, False):
        d = ServoDrive(DriveConfig(plant="lens", structure="lpp", params=p, torque_limit=limit,
                                   noise_std=noise, seed=3, fast_path=fast))
        d.enable()
        d.step(target)
        outs.append(np.concatenate([np.column_stack([v for v in d.advance(c).values()])
                                    for c in chunks]))
    scale = max(1.0, float(np.max(np.abs(outs[1]))))
    assert np.max(np.abs(outs[0] - outs[1])) < 1e-9 * scale


@pytest.mark.parametrize("structure", ["pid", "lpp"])
def test_enable_away_from_zero_is_bumpless(structure):
    """Re-enabling an arm left at 0.5 rad: the first commands are ~0 (no kick), where a
    zeroed controller memory would give -Kp x0 (alpha + Kd beta / T) for the PID."""
    from tuner.design.lpp import design_digital_pid

    model = get_model("arm")
    if structure == "pid":
        d = design_digital_pid(get_model("arm-onemass"), -200.0)
        params = {"Kp": d.Kp, "Ki": d.Ki, "Kd": d.Kd, "alpha": d.alpha, "beta": d.beta}
    else:
        # a slow LPP set on the one-mass model is stable on the arm too
        from tuner.design.lpp import design_lens
        from tuner.design.pzc import digital_pzc
        lens = design_lens(get_model("arm-onemass"), 0.05)
        z = digital_pzc(lens)
        params = {"Kpz": lens.Kpz, "az": lens.az, "bz": lens.bz, "cz": lens.cz,
                  "dz": z.dz, "ez": z.ez}
    drive = ServoDrive(DriveConfig(plant="arm", structure=structure, params=params))
    drive.enable()
    drive.start_move(0.5, 5.0, 100.0)
    drive.advance(int(2.0 / model.Ts))
    x0 = drive.position_actual
    assert abs(x0 - 0.5) < 1e-3
    drive.disable()
    drive.enable()
    u = drive.advance(20)["command"]
    # the arm still creeps a little after the move: the loop answers that, nothing more
    gain = abs(params.get("Kp", params.get("Kpz")))
    assert np.max(np.abs(u)) < 1e-3 * gain * abs(x0)
    if structure == "pid":
        kick = params["Kp"] * x0 * (params["alpha"] + params["Kd"] * params["beta"] / model.Ts)
        assert kick > 10.0           # what a zeroed memory would have commanded


def test_a_plant_output_named_position_does_not_hide_the_feedback():
    """A user plant whose output is called "position": the drive's feedback signal (and
    position actual) keeps the encoder noise, the true output is ``plant_position``."""
    from protocol.plant import PlantModel
    m = PlantModel(name="p", Ts=1e-4, delay_samples=1, num=(4e5,), den=(1.0, 80.0, 4e5),
                   input_unit="A", output_units=("um",), output_names=("position",))
    d = ServoDrive(DriveConfig(plant=m, structure="lpp", params=LPP6, noise_std=0.01,
                               seed=3))
    assert d.signal_names.count("position") == 1 and "plant_position" in d.signal_names
    d.enable()
    s = d.advance(5000)
    e = s["position"] - s["plant_position"]
    assert abs(np.std(e) - 0.01) < 0.001
    assert d.position_actual == s["position"][-1]
