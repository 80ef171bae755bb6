"""``tuner tune DRIVE``: the remote client as a separate process against a running service:
progress, the result table, exit 0/1/2, credentials from a file or the environment."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

TUNER = str(Path(sys.executable).with_name("tuner"))


def tune(endpoint, *args, env=None, timeout=180):
    return subprocess.run([TUNER, "tune", "virtual-5", "--connect", endpoint, *args],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


@pytest.mark.timeout(240)
def test_remote_tune_prints_progress_and_the_result(servotwin_stack):
    st = servotwin_stack
    p = tune(st.router.endpoint, "--method", "lpp-pzc", "--model", "declared", "--no-store")
    assert p.returncode == 0, p.stderr
    assert "ACCEPTED" in p.stdout and "active set" in p.stdout and "[ok]" in p.stdout
    steps = [ln for ln in p.stderr.splitlines() if ln.startswith("[virtual-5]")]
    assert any(" verify:" in ln for ln in steps) and "accepted" in steps[-1]
    # --json: the final job record; a job rejected by its limits exits 1
    p = tune(st.router.endpoint, "--json", "--no-progress", "--tau", "0.008",
             "--max-overshoot", "0", "--max-prediction-error", "0", "--no-store")
    assert p.returncode == 1, p.stderr
    rec = json.loads(p.stdout)
    assert rec["schema"] == "servotwin.job/2" and rec["final"] and rec["state"] == "rejected"
    assert "verification failed" in rec["reason"]


def test_bad_input_exits_2_before_anything_is_sent(servotwin_stack):
    p = tune(servotwin_stack.router.endpoint, "--radius", "1.5")
    assert p.returncode == 2 and "radius" in p.stderr and "in (0, 1]" in p.stderr
    p = tune(servotwin_stack.router.endpoint, "--model", "/no/such/file.json")
    assert p.returncode == 2 and "--model" in p.stderr


def test_a_refused_request_exits_1(servotwin_virtual_drives, servotwin_service,
                                   servotwin_router):
    from drive_emulator.testing import wait_until

    drives = servotwin_virtual_drives("5:lens")
    svc = servotwin_service(drives.bus_config, remote_tuning=False)
    assert wait_until(lambda: svc.monitor.state(5).active_set_id is not None, 10)
    p = tune(servotwin_router.endpoint, "--no-progress")
    assert p.returncode == 1 and "remote tuning is disabled" in p.stderr


def test_credentials_come_from_a_file_or_the_environment(tmp_path):
    """Half a credential is bad input, named; a password file's first line is used."""
    from argparse import Namespace

    from protocol.errors import ConfigError
    from tuner.service.zconfig import credentials_from_args

    pw = tmp_path / "pw"
    pw.write_text("s3cret\nignored\n")
    args = Namespace(zenoh_user="operator", zenoh_password_file=str(pw), zenoh_password=None)
    assert credentials_from_args(args, env={}) == ("operator", "s3cret")
    none = Namespace(zenoh_user=None, zenoh_password_file=None, zenoh_password=None)
    env = {"SERVOTWIN_ZENOH_USER": "monitor", "SERVOTWIN_ZENOH_PASSWORD": "m"}
    assert credentials_from_args(none, env=env) == ("monitor", "m")
    env = {"SERVOTWIN_ZENOH_USER": "monitor", "SERVOTWIN_ZENOH_PASSWORD_FILE": str(pw)}
    assert credentials_from_args(none, env=env) == ("monitor", "s3cret")
    assert credentials_from_args(none, env={}) == (None, None)
    with pytest.raises(ConfigError, match="need a password"):
        credentials_from_args(Namespace(zenoh_user="x", zenoh_password_file=None,
                                        zenoh_password=None), env={})
    with pytest.raises(ConfigError, match="cannot be read"):
        credentials_from_args(Namespace(zenoh_user="x", zenoh_password_file="/nope",
                                        zenoh_password=None), env={})
