"""Your own axis in the emulator: plant files, a true plant that differs from the declared
one (--true-plant, --perturb), the params contract on the command line and in the
config file, and one-line errors with exit 2."""
import json

import numpy as np
import pytest

from drive_emulator.cli import build_node, build_parser, config_from_args, main
from drive_emulator.plants.perturb import Perturbation
from drive_emulator.sim.drive import DriveConfig, ServoDrive
from protocol import codecs
from protocol.catalog import get_model
from protocol.errors import ConfigError
from protocol.paramset import ParamSet
from protocol.plant import PlantModel

AXIS = {"schema": "servotwin.plant/1", "name": "my-axis", "num": [2400.0],
        "den": [1.0, 30.0, 0.0], "Ts": 0.0005, "delay_samples": 1, "input_unit": "A",
        "output_units": ["rad"], "output_names": ["motor_angle"]}
AXIS_PID = {"Kp": 2.0, "Ki": 5.0, "Kd": 0.02, "alpha": 0.0, "beta": 0.0}


@pytest.fixture
def axis_file(tmp_path):
    p = tmp_path / "axis.json"
    p.write_text(json.dumps(AXIS))
    return p


def node_of(*argv):
    cfg = config_from_args(build_parser().parse_args(list(argv)))
    return cfg, build_node(cfg.nodes[0], None, False)


# ------------------------------------------------------------------ perturbation
def test_perturbation_of_a_transfer_function():
    lens = get_model("lens")
    w, zeta = 2 * np.pi * 60.0, 0.25
    t = Perturbation.parse("gain=1.2,freq=0.9,damping=0.5,delay=+1").apply(lens)
    w2 = 0.9 * w
    assert t.num == pytest.approx((1.2 * 3.8e5,))
    assert t.den == pytest.approx((1.0, 2 * 0.5 * zeta * w2, w2 * w2))
    assert t.delay_samples == lens.delay_samples + 1
    assert Perturbation.parse("").apply(lens) is lens
    assert str(Perturbation.parse("delay=+1, gain=1.2")) == \
        "gain=1.2,freq=1,damping=1,delay=+1"


def test_perturbation_of_a_two_output_state_space():
    from drive_emulator.plants.discrete import plant_model

    arm = plant_model("arm")
    t = Perturbation(freq=0.9, damping=0.5).apply(arm)
    assert t.n_outputs == 2 and t.output_names == arm.output_names
    for i in range(2):
        p0, p1 = np.roots(arm.tf(i)[1]), np.roots(t.tf(i)[1])
        pair0, pair1 = p0[np.argmax(p0.imag)], p1[np.argmax(p1.imag)]
        assert abs(pair1) == pytest.approx(0.9 * abs(pair0), rel=1e-6)
        assert -pair1.real / abs(pair1) == pytest.approx(-0.5 * pair0.real / abs(pair0),
                                                         rel=1e-6)
    # the arm's anti-resonance (a zero pair of the motor angle) moves the same way
    z0, z1 = np.roots(arm.tf(0)[0]), np.roots(t.tf(0)[0])
    assert abs(z1[0]) == pytest.approx(0.9 * abs(z0[0]), rel=1e-6)


@pytest.mark.parametrize("text, match", [
    ("gain=0", "gain"), ("freq=-1", "freq"), ("damping=nan", "damping"),
    ("delay=0.5", "delay"), ("foo=1", "KEY=VALUE"), ("gain", "KEY=VALUE"),
    ("gain=1,gain=2", "twice"),
])
def test_bad_perturbations(text, match):
    with pytest.raises(ConfigError, match=match):
        Perturbation.parse(text)


# ---------------------------------------------------- true plant vs declared model
def test_the_drive_declares_the_nominal_model_and_simulates_the_true_one():
    lens = get_model("lens")
    pert = Perturbation(gain=1.2, freq=0.9, damping=0.5, delay=1)
    d = ServoDrive(DriveConfig(plant=lens, perturbation=pert))
    assert d.nominal_model == lens.with_timing(lens.Ts, lens.delay_samples)
    assert (d.delay_samples, d.sim_delay_samples) == (3, 4)
    true = pert.apply(lens)
    # the simulated loop is the true plant with its 4-sample delay
    ref = ServoDrive(DriveConfig(plant=true))
    assert ref.delay_samples == 4
    params = {"Kpz": 2.6979, "az": -0.8214, "bz": -1.9653, "cz": 0.9662, "dz": 0.0,
              "ez": 0.0}
    for drive in (d, ref):
        drive.apply_params(params)
        drive.enable()
        drive.step(1.0)
    np.testing.assert_allclose(d.advance(2000)["position"], ref.advance(2000)["position"],
                               atol=1e-12)


def test_commit_time_stability_check_uses_the_declared_model():
    """A set unstable on the true plant but stable on the declared model is accepted:
    the drive only knows its declaration (that is what a model error is)."""
    from tuner.design.lpp import design_lens

    lens = get_model("lens")
    d = design_lens(lens, 0.0026)        # just right of the stability bound (2.23 ms)
    params = {"Kpz": d.Kpz, "az": d.az, "bz": d.bz, "cz": d.cz, "dz": 0.0, "ez": 0.0}
    drive = ServoDrive(DriveConfig(plant=lens, perturbation=Perturbation(delay=5)))
    drive.apply_params(params)           # no DesignError: stable on the declaration
    with pytest.raises(Exception, match="unstable"):
        ServoDrive(DriveConfig(plant=Perturbation(delay=5).apply(lens))).apply_params(params)


def test_true_and_declared_units_must_agree():
    lens = get_model("lens")
    other = PlantModel.from_dict({**AXIS, "output_units": ["um"], "input_unit": "V"})
    with pytest.raises(ConfigError, match="input_unit"):
        ServoDrive(DriveConfig(plant=other, nominal=lens))


# -------------------------------------------------------------- emulator config
def test_plant_file_on_the_command_line(axis_file, tmp_path):
    cfg, node = node_of("--node", f"5:{axis_file}", "--structure", "pid")
    assert node.values[(0x2000, 1)] == "my-axis"
    assert codecs.decode_plant_model(node.read_entry(node.od.entry(0x2002, 0))).num == \
        (2400.0,)
    assert node.drive.core.cycle_ratio == 2                      # 1 ms / 0.5 ms
    assert node.config.increments_per_unit == 1e5                # rad


def test_perturb_and_true_plant_flags(axis_file, tmp_path):
    cfg, node = node_of("--node", f"5:{axis_file}", "--perturb",
                        "gain=1.2,freq=0.9,damping=0.5,delay=+1")
    core = node.drive.core
    assert core.plant_model.num == pytest.approx((2880.0,))
    assert core.plant_model.den == pytest.approx((1.0, 27.0, 0.0))
    assert core.nominal_model.num == (2400.0,) and core.sim_delay_samples == 2
    truth = tmp_path / "measured.json"
    truth.write_text(json.dumps({**AXIS, "name": "measured", "num": [2000.0]}))
    cfg, node = node_of("--node", f"5:{axis_file}", "--true-plant", str(truth))
    assert node.drive.core.plant_model.name == "measured"
    assert node.values[(0x2000, 1)] == "my-axis"                 # declared stays
    lens_truth = tmp_path / "lens-measured.json"
    lens_truth.write_text(get_model("lens", zeta=0.1).to_json())
    cfg, node = node_of("--node", "6:lens", "--true-plant", str(lens_truth))
    assert node.values[(0x2000, 1)] == "lens"
    assert node.drive.core.plant_model.params["zeta"] == 0.1
    with pytest.raises(ConfigError, match="output_units"):
        node_of("--node", "6:lens", "--true-plant", str(truth))


def test_config_file_with_plant_files_perturbation_and_an_inline_set(tmp_path, axis_file):
    ps = ParamSet.from_mapping("pid", AXIS_PID, {"method": "hand"})
    (tmp_path / "set.json").write_text(ps.to_json())
    cfg_file = tmp_path / "sub" / "drives.json"
    cfg_file.parent.mkdir()
    cfg_file.write_text(json.dumps({"nodes": [
        {"id": 5, "plant": "../axis.json", "params": "../set.json",
         "perturb": {"gain": 1.2, "delay": 1}},
        {"id": 6, "plant": "lens", "perturb": "freq=0.9"},
        {"id": 7, "plant": "../axis.json", "params": ps.to_dict()}]}))
    cfg = config_from_args(build_parser().parse_args(["--config", str(cfg_file)]))
    a, b, c = cfg.nodes
    assert a.structure == "pid" and a.params == AXIS_PID and a.perturb.gain == 1.2
    assert b.structure == "lpp" and b.perturb.freq == 0.9 and b.model is None
    assert c.params == AXIS_PID
    node = build_node(a, None, False)
    assert node.values[(0x2104, 1)] == 2.0 and node.values[(0x2010, 8)] == "pid"


def test_the_repository_drives_config_loads():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "deploy" / "drives.json"
    cfg = config_from_args(build_parser().parse_args(["--config", str(path)]))
    for spec in cfg.nodes:
        build_node(spec, None, False)


@pytest.mark.parametrize("doc, field", [
    ({**AXIS, "schema": "servotwin.plant/2"}, "schema"),
    ({**AXIS, "Ts": 0}, "Ts"),
    ({**AXIS, "Ts": -1e-3}, "Ts"),
    ({**AXIS, "den": [1.0, "x", 0.0]}, "den"),
    ({**AXIS, "num": [1e300 * 1e300]}, "num"),
    ({**AXIS, "num": [1.0, 2.0, 3.0, 4.0]}, "proper"),
    ({**AXIS, "den": [1.0] * 14}, "order 13"),
    ({**AXIS, "output_units": [""]}, "output_units"),
    ({**AXIS, "input_unit": ""}, "input_unit"),
    ({**AXIS, "input_unit": 3}, "input_unit"),
    ({**AXIS, "colour": "red"}, "colour"),
])
def test_bad_plant_files_exit_2_with_one_line_naming_the_field(tmp_path, capsys, doc, field):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc).replace("Infinity", "1e999"))
    assert main(["--node", f"5:{p}", "--interface", "virtual"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "bad.json" in err, err


@pytest.mark.parametrize("argv, text", [
    (["--node", "5:nope"], "unknown plant 'nope'"),
    (["--node", "5:missing.json"], "cannot be read"),
    (["--node", "5", "--perturb", "gain=-1"], "perturbation gain"),
    (["--node", "5", "--true-plant", "missing.json"], "true plant file"),
    (["--node", "5", "--params", "missing.json"], "params file"),
])
def test_bad_emulator_arguments_exit_2(capsys, argv, text):
    assert main(argv + ["--interface", "virtual"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and text in err, err


def test_a_params_set_of_another_structure_exits_2(tmp_path, capsys):
    p = tmp_path / "set.json"
    p.write_text(ParamSet.from_mapping("pid", AXIS_PID).to_json())
    assert main(["--node", "5:lens", "--structure", "lpp", "--params", str(p),
                 "--interface", "virtual"]) == 2
    assert "'pid' set" in capsys.readouterr().err
    # a design result (the set under "params") is taken whole
    p.write_text(json.dumps({"Kp": 1.0, "params": ParamSet.from_mapping(
        "pid", AXIS_PID).to_dict()}))
    cfg = config_from_args(build_parser().parse_args(["--node", "5:arm", "--params", str(p)]))
    assert cfg.nodes[0].structure == "pid"


# ------------------------------------------------------------------ axis switches
def test_axis_switches_on_the_command_line_and_in_the_config_file(tmp_path):
    from drive_emulator.sim.switches import AxisSwitches

    cfg, node = node_of("--node", "6:arm-onemass", "--limit-switches=-0.5,0.8",
                        "--index-pulse", "0.1,0.3")
    sw = node.config.switches
    assert sw == AxisSwitches(negative=-0.5, positive=0.8, index=0.1, period=0.3)
    assert [sw.inputs(x) for x in (-0.6, -0.5, 0.0, 0.8, 0.9)] == [1, 1, 0, 2, 2]
    assert sw.next_index(-0.5, 1) == pytest.approx(-0.2)      # every 0.3 from 0.1
    assert sw.next_index(0.8, -1) == pytest.approx(0.7)
    assert sw.next_index(0.1, 1) == pytest.approx(0.4)        # strictly beyond
    cfg, node = node_of("--node", "6:arm-onemass", "--limit-switches", ",0.8",
                        "--index-pulse", "0.1")
    sw = node.config.switches
    assert (sw.negative, sw.positive, sw.index, sw.period) == (None, 0.8, 0.1, None)
    assert sw.next_index(0.0, 1) == 0.1 and sw.next_index(0.2, 1) is None
    f = tmp_path / "drives.json"
    f.write_text(json.dumps({"limit_switches": [-1.0, 1.0], "nodes": [
        {"id": 5, "plant": "arm-onemass", "index_pulse": [0.0, 0.5]},
        {"id": 6, "plant": "arm-onemass", "limit_switches": [None, 2.0]}]}))
    cfg = config_from_args(build_parser().parse_args(["--config", str(f)]))
    a, b = (build_node(s, None, False).config.switches for s in cfg.nodes)
    assert a == AxisSwitches(negative=-1.0, positive=1.0, index=0.0, period=0.5)
    assert b == AxisSwitches(positive=2.0)


@pytest.mark.parametrize("argv, text", [
    (["--limit-switches", "0.8,-0.5"], "negative limit switch (=0.8) must be below"),
    (["--limit-switches", "x,1"], "'x' is not a number"),
    (["--limit-switches", "1"], "must be two numbers"),
    (["--index-pulse", "0.1,-1"], "index pulse period (=-1) must be > 0"),
    (["--index-pulse", "0.1,0,2"], "must be two numbers"),
])
def test_bad_axis_switches_exit_2(capsys, argv, text):
    assert main(["--node", "6:arm-onemass"] + argv + ["--interface", "virtual"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and text in err, err
