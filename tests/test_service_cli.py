"""``tuner serve`` configuration: flags over the config file over the defaults; bad
values are one-line errors naming the value; the process prints ready, stops on SIGTERM."""
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from drive_emulator.testing import free_port
from protocol.errors import ConfigError
from tuner.cli import build_parser
from tuner.commands.serve import config_from_args, parse_cycle

TUNER = str(Path(sys.executable).with_name("tuner"))


def cfg(*argv):
    return config_from_args(build_parser().parse_args(["serve", *argv]))


def test_defaults_embedded_router_on_loopback_lockstep_no_remote_tuning():
    c = cfg()
    assert c.bus.interface == "udp_multicast" and c.name == "udp"
    assert c.zenoh.mode == "router" and c.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert c.zenoh.multicast_scouting is False
    assert c.sync.mode == "lockstep" and c.sync.cycle == 1e-3 and c.sync.speed == 1.0
    assert c.enable_remote_tuning is False and c.encoding == "cbor"


def test_flags_override_the_file(tmp_path):
    f = tmp_path / "serve.json"
    f.write_text(json.dumps({"interface": "virtual", "channel": "x", "sync": "realtime",
                             "cycle": "2ms", "enable_remote_tuning": True,
                             "zenoh": {"mode": "client", "connect": ["tcp/10.0.0.1:7447"]}}))
    c = cfg("--config", str(f))
    assert (c.bus.interface, c.bus.channel, c.sync.mode, c.sync.cycle) == \
        ("virtual", "x", "realtime", 2e-3)
    assert c.enable_remote_tuning and c.zenoh.mode == "client"
    assert c.zenoh.connect == ("tcp/10.0.0.1:7447",)
    c = cfg("--config", str(f), "--lockstep", "--speed", "0", "--channel", "y",
            "--connect", "tcp/127.0.0.1:1234")
    assert (c.sync.mode, c.sync.speed, c.bus.channel) == ("lockstep", None, "y")
    assert c.zenoh.connect == ("tcp/127.0.0.1:1234",)


@pytest.mark.parametrize("content, match", [
    ({"bogus": 1}, "'bogus' is unknown"),
    ({"zenoh": {"modes": "x"}}, "zenoh"),
    ({"cycle": "fast"}, "cycle"),
    ({"enable_remote_tuning": "yes"}, "enable_remote_tuning"),
    ({"interface": "udp_multicast", "channel": "10.0.0.1"}, "multicast group"),
    ({"encoding": "xml"}, "encoding"),
    ({"batch_size": 0}, "batch size"),
])
def test_bad_config_files(tmp_path, content, match):
    f = tmp_path / "serve.json"
    f.write_text(json.dumps(content))
    with pytest.raises(ConfigError, match=match):
        cfg("--config", str(f))


def test_not_json(tmp_path):
    f = tmp_path / "serve.json"
    f.write_text("{")
    with pytest.raises(ConfigError, match="not valid JSON"):
        cfg("--config", str(f))


def test_cycle_parsing():
    assert parse_cycle("1ms") == 1e-3 and parse_cycle("500us") == 5e-4
    assert parse_cycle(0.002) == 0.002
    with pytest.raises(ConfigError, match="cycle"):
        cfg("--cycle", "10s")


@pytest.mark.bus
@pytest.mark.zenoh
def test_serve_process_ready_then_stops_on_sigterm():
    port = free_port()
    p = subprocess.Popen([TUNER, "serve", "--interface", "virtual", "--channel",
                          f"cli-{port}", "--listen", f"tcp/127.0.0.1:{port}", "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(p.stdout.readline())
        assert ready["event"] == "ready" and ready["remote_tuning"] is False
        assert ready["zenoh"]["listen"] == [f"tcp/127.0.0.1:{port}"]
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert json.loads(out.splitlines()[-1])["event"] == "stopped"


def test_bad_flag_value_is_one_line():
    p = subprocess.run([TUNER, "serve", "--zenoh-mode", "client"], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 2
    assert p.stderr.strip() == "tuner: error: zenoh mode 'client' needs --connect ENDPOINT"


@pytest.mark.zenoh
def test_no_router_to_connect_to_is_one_line():
    p = subprocess.run([TUNER, "serve", "--interface", "virtual", "--connect",
                        f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True,
                       timeout=30)
    assert p.returncode == 2
    assert p.stderr.startswith("tuner: error: cannot open the Zenoh session (mode client")


@pytest.mark.bus
@pytest.mark.zenoh
def test_ready_line_shows_what_a_zenoh_config_file_listens_on(tmp_path):
    port = free_port()
    zcfg = tmp_path / "zenoh.json5"
    zcfg.write_text(json.dumps({"mode": "router",
                                "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                "scouting": {"multicast": {"enabled": False}}}))
    p = subprocess.Popen([TUNER, "serve", "--interface", "virtual", "--channel",
                          f"cli-{port}", "--zenoh-config", str(zcfg)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(p.stdout.readline())
        assert ready["event"] == "ready"
        assert ready["zenoh"]["mode"] == "router"
        assert ready["zenoh"]["listen"] == [f"tcp/127.0.0.1:{port}"]
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err


def test_journal_from_the_flag_or_the_file(tmp_path):
    f = tmp_path / "serve.json"
    f.write_text(json.dumps({"journal": str(tmp_path / "file-jobs.json")}))
    assert cfg("--config", str(f)).journal == str(tmp_path / "file-jobs.json")
    assert cfg("--config", str(f), "--journal", "flag.json").journal == "flag.json"
    assert cfg().journal is None
