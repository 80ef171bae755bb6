"""``tuner router --config FILE``: a site's Zenoh router without zenohd, from the shipped
JSON5 files; endpoints from the flags, the dictionary next to the file; ready and
stopped lines; bad input is one line and exit 2."""
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from drive_emulator.testing import free_port, wait_until
from protocol.errors import ConfigError
from tuner.service.zconfig import endpoints_of, router_config

TUNER = str(Path(sys.executable).with_name("tuner"))
DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"


def test_the_file_gives_the_router_the_flags_give_its_endpoints(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                  # the dictionary is found next to the file
    cfg = router_config(DEPLOY / "site-b" / "router.json5", ["tcp/127.0.0.1:7500"],
                        ["tcp/127.0.0.1:7501"])
    assert json.loads(cfg.get_json("mode")) == "router"
    assert endpoints_of(cfg, "listen") == ["tcp/127.0.0.1:7500"]
    assert endpoints_of(cfg, "connect") == ["tcp/127.0.0.1:7501"]
    dic = json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file"))
    assert dic == str(DEPLOY / "site-b" / "users.txt")
    # without flags the file's own endpoints stand
    cfg = router_config(DEPLOY / "site-b" / "router.json5")
    assert endpoints_of(cfg, "connect") == ["tcp/zenoh:7447"]


@pytest.mark.parametrize("text, match", [
    ("{ mode: ", "cannot be parsed"),
    ('{ transport: { auth: { usrpwd: { user: "a", password: "b", '
     'dictionary_file: "nope.txt" } } } }', "dictionary_file 'nope.txt' is not a file"),
])
def test_bad_router_files_are_named(tmp_path, text, match):
    f = tmp_path / "r.json5"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        router_config(f)


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    for argv, msg in ((["--config", str(tmp_path / "none.json5")], "is not a file"),
                      (["--config", str(DEPLOY / "router.json5"), "--listen", "7447"],
                       "zenoh endpoint (='7447') must look like")):
        p = subprocess.run([TUNER, "router", *argv], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert msg in p.stderr


@pytest.mark.zenoh
def test_site_b_router_process_meshes_with_site_a_and_stops_on_sigterm():
    import zenoh

    ea, eb = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(router_config(DEPLOY / "router.json5", [ea]))
    p = subprocess.Popen([TUNER, "router", "--config", str(DEPLOY / "site-b/router.json5"),
                          "--listen", eb, "--connect", ea, "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(p.stdout.readline())
        assert ready["event"] == "ready" and ready["listen"] == [eb]
        assert ready["connect"] == [ea]
        assert wait_until(lambda: str(ready["zid"]) in
                          {str(z) for z in a.info.routers_zid()}, 15, 0.1)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
        a.close()
    assert p.returncode == 0, err
    stopped = json.loads(out.splitlines()[-1])
    assert stopped["event"] == "stopped" and stopped["routers"] == ["a1a1a1a1a1a1a1a1"]
