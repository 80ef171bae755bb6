"""``tuner design lpp|pzc|pid|tustin`` and ``tuner demo`` through tuner.cli.main."""
import json

import pytest

from protocol.catalog import get_model
from tuner.cli import main


def run_json(capsys, *argv):
    rc = main(list(argv) + ["--json"])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


def test_lpp_json_keys(capsys):
    r = run_json(capsys, "design", "lpp", "--plant", "lens", "--tau", "0.006")
    assert {"Kpz", "az", "bz", "cz", "assigned_poles", "determined_poles", "tau"} <= set(r)
    assert round(r["Kpz"], 4) == 2.6979
    assert r["tau"] == 0.006
    assert len(r["assigned_poles"]) == 4 and all(len(p) == 2 for p in r["assigned_poles"])
    assert r["determined_poles"][2][1] == 0.0


def test_lpp_stability_bound(capsys):
    r = run_json(capsys, "design", "lpp", "--plant", "lens", "--stability-bound")
    assert round(r["tau_bound"] * 1e3, 4) == 2.2314
    assert "Kpz" not in r
    r = run_json(capsys, "design", "lpp", "--stability-bound", "--radius", "0.9")
    assert r["tau_bound"] > 2.2314e-3 and r["radius"] == 0.9


@pytest.mark.slow
def test_lpp_human_and_plot(capsys, tmp_path):
    png = tmp_path / "locus.png"
    assert main(["design", "lpp", "--tau", "0.004", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "Kpz = 8.3740" in out and "stable" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_pzc_json(capsys, tmp_path):
    png = tmp_path / "steps.png"
    r = run_json(capsys, "design", "pzc", "--plant", "lens", "--tau", "0.006", "--plot",
                 str(png))
    assert {"dz", "ez", "dz_scaled", "ez_scaled", "zeros", "Kpz"} <= set(r)
    assert round(r["dz_scaled"], 4) == 2.1813 and round(r["ez"], 4) == -0.7901
    assert 7 < r["step_without_ff"]["overshoot_pct"] < 9.5
    assert r["step_with_ff"]["overshoot_pct"] < 0.1
    assert png.exists()


def test_pzc_explicit_zeros(capsys):
    r = run_json(capsys, "design", "pzc", "--zeros", "0.95,0.03")
    assert r["zeros"][0] == pytest.approx([0.95, 0.03])


def test_pid_continuous_and_digital(capsys):
    r = run_json(capsys, "design", "pid", "--plant", "arm-onemass", "--pole", "-200")
    assert {"Kp", "Ki", "Kd", "alpha", "beta"} <= set(r)
    assert round(r["Kd"], 5) == 0.00496 and r["digital"] is False
    r = run_json(capsys, "design", "pid", "--plant", "arm-onemass", "--pole", "-200",
                 "--zeros", "-2.76,101.18")
    assert round(r["beta"], 3) == -0.312
    r = run_json(capsys, "design", "pid", "--plant", "arm-onemass", "--pole", "-200",
                 "--digital", "--ts", "0.0005", "--delay", "1", "--zeros=-2.49,98.60")
    assert round(r["alpha"], 4) == 0.9838 and round(r["beta"], 4) == -0.1100
    assert r["Ts"] == 0.0005 and r["delay_samples"] == 1


@pytest.mark.slow
def test_pid_cancel_on_arm_with_plot(capsys, tmp_path):
    png = tmp_path / "arm.png"
    r = run_json(capsys, "design", "pid", "--digital", "--cancel-on", "arm-exact",
                 "--pole", "-200", "--plot", str(png))
    assert r["oscillating_pole"] == pytest.approx([-2.49, 98.60], abs=0.005)
    rv = r["residual_vibration"]
    assert rv["pzc"] < rv["multiple"] / 3
    assert png.exists()


def test_tustin_json(capsys):
    r = run_json(capsys, "design", "tustin", "--plant", "lens", "--tau", "0.006")
    assert round(r["Kpz"], 4) == 2.4181 and round(r["ez_scaled"], 4) == -1.8765
    assert len(r["closed_loop_poles"]) == 7
    assert r["step_tustin_with_ff"]["overshoot_pct"] > r["step_lpp_with_ff"]["overshoot_pct"]


def test_plant_file(capsys, tmp_path):
    f = tmp_path / "lens.json"
    f.write_text(get_model("lens").to_json())
    r = run_json(capsys, "design", "lpp", "--plant-file", str(f), "--tau", "0.006")
    assert round(r["az"], 4) == -0.8214


BAD = [
    (["design", "lpp", "--tau", "0"], "tau (=0.0)"),
    (["design", "lpp", "--tau", "-0.006"], "tau (=-0.006)"),
    (["design", "lpp", "--tau", "nan"], "tau (=nan)"),
    (["design", "lpp", "--tau", "inf"], "tau (=inf)"),
    (["design", "pzc", "--tau", "0"], "tau"),
    (["design", "tustin", "--tau", "-1"], "tau"),
    (["design", "lpp", "--gamma", "2.5,2,2,2"], "4 free parameters"),
    (["design", "lpp", "--gamma", "2.5,x"], "--gamma"),
    (["design", "lpp", "--gamma", "0.5,2,2"], "gamma_1"),
    (["design", "lpp", "--plant", "nope"], "unknown plant 'nope'"),
    (["design", "pid", "--plant", "nope"], "unknown plant"),
    (["design", "lpp", "--stability-bound", "--radius", "1.5"], "radius (=1.5)"),
    (["design", "pid", "--plant", "arm"], "Gp/(s(T0 s+1))"),
    (["design", "pid", "--pole", "nan"], "pole"),
    (["design", "pid", "--zeros", "a,b"], "--zeros"),
    (["design", "pid", "--zeros", "0,0"], "s = 0"),
    (["design", "pid", "--digital", "--ts", "0"], "Ts (=0.0)"),
    (["design", "pid", "--digital", "--delay", "-1"], "delay (=-1)"),
    (["design", "pzc", "--zeros", "1,0"], "z = 1"),
    (["design", "pid", "--ts", "0.001"], "add --digital"),
    (["design", "pid", "--zeros", "-1,1", "--cancel-on", "arm"], "give one of them"),
    (["design", "pid", "--cancel-on", "nope"], "unknown plant 'nope'"),
    (["design", "lpp", "--tau", "0.006", "--radius", "0.9"], "give one of them"),
]


@pytest.mark.parametrize("argv, match", BAD)
def test_bad_input_one_line(capsys, argv, match):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tuner: error: ")
    assert match in err


@pytest.mark.parametrize("content, match", [
    ("{", "not valid JSON"),
    ('{"name": "x", "Ts": 1e-4, "num": [1], "den": [1, 1], "bogus": 1}', "unknown"),
    ('{"name": "x", "Ts": -1, "num": [1], "den": [1, 1]}', "Ts"),
])
def test_malformed_plant_file(capsys, tmp_path, content, match):
    f = tmp_path / "p.json"
    f.write_text(content)
    assert main(["design", "lpp", "--plant-file", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_missing_plant_file(capsys, tmp_path):
    assert main(["design", "lpp", "--plant-file", str(tmp_path / "none.json")]) == 2
    assert "cannot be read" in capsys.readouterr().err


def test_debug_shows_traceback():
    from protocol.errors import ConfigError

    with pytest.raises(ConfigError, match="tau"):
        main(["--debug", "design", "lpp", "--tau", "0"])


@pytest.mark.slow
def html_figures(path):
    """The figures inlined in a report's index.html (and the library with them)."""
    text = path.read_text()
    assert "uPlot" in text and "<script src=" not in text      # opens from disk
    return json.loads(text.split("const FIGURES = ", 1)[1].split(";</script>", 1)[0]
                      .replace("<\\/", "</"))


def test_demo_writes_report(capsys, tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--report", str(out), "--json", "--design-only"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert round(r["lens_lpp"]["tau_bound"] * 1e3, 4) == 2.2314
    assert r["lens_pzc"]["step_with_ff"]["overshoot_pct"] < 0.1
    for name in ("lens_locus.png", "lens_step_pzc.png", "lens_tustin_vs_lpp.png",
                 "lens_poles_zeros.png", "arm_continuous.png", "arm_digital.png",
                 "summary.md", "result.json"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "result.json").read_text())["schema"] == \
        "servotwin.demo.design/1"
    # index.html: the same plots, from the figures' own data, the library inlined
    figs = html_figures(out / "index.html")
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert sorted(f["png"] for f in figs) == pngs
    step = next(f for f in figs if f["png"] == "lens_step_pzc.png")["axes"][0]
    assert {s["label"] for s in step["series"]} >= {"with feedforward (PZC)"}
    rv = r["arm_pid_digital"]["residual_vibration"]
    assert rv["pzc"] < rv["multiple"] / 3


@pytest.mark.bus
@pytest.mark.slow
def test_full_demo_commissions_both_drives_over_can(capsys, tmp_path):
    """`make demo` end to end (drive-emulator subprocess, udp_multicast, lockstep), on a
    port of its own so that it never hears another test's bus."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    out = tmp_path / "demo"
    assert main(["demo", "--report", str(out), "--json", "--port", str(port)]) == 0
    r = json.loads(capsys.readouterr().out)
    lens, arm = sorted(r["commissioning"], key=lambda c: c["node_id"])
    assert lens["status"] == arm["status"] == "accepted"
    assert lens["model_source"] == "identify"
    assert abs(lens["identification"]["resonances_hz"][0] / 60.0 - 1) < 0.02
    assert lens["before"]["metrics"]["overshoot_pct"] > 7.0
    assert lens["after"]["metrics"]["overshoot_pct"] < 0.5
    vib = [c["metrics"]["residual_vibration"] for c in (arm["before"], arm["after"])]
    assert vib[0] / vib[1] >= 5.0
    for name in ("commission.json", "node5_response.png", "node6_response.png"):
        assert (out / name).stat().st_size > 0
    assert sorted(f["png"] for f in html_figures(out / "index.html")) == \
        sorted(p.name for p in out.glob("*.png"))
    md = (out / "summary.md").read_text()       # both parts, each once
    assert md.count("# servotwin commissioning report") == 1
    assert md.count("Drive 5: accepted") == 1 and "stability bound" in md


@pytest.mark.slow
def test_readme_design_examples_run(capsys, tmp_path, monkeypatch):
    """Every command of the README's 'Design on a model' block runs as written."""
    import pathlib
    import shlex

    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    block = text.split("## Design on a model (no bus)", 1)[1].split("```sh", 1)[1]
    block = block.split("```", 1)[0]
    lines = [ln.split("#", 1)[0].strip() for ln in block.splitlines()]
    cmds = [shlex.split(ln) for ln in lines if ln]
    assert len(cmds) >= 8 and all(c[:2] == ["tuner", "design"] for c in cmds)
    monkeypatch.chdir(tmp_path)                     # --plot steps.png lands here
    for c in cmds:
        assert main(c[1:]) == 0, c
        capsys.readouterr()
    assert (tmp_path / "steps.png").stat().st_size > 0
