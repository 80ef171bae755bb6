"""Run the ``drive-emulator`` CLI as a child process (demo, benchmarks, tests).

The tuner never imports the emulator: it starts the ``drive-emulator`` executable (the
one installed beside the running Python, else ``python -m drive_emulator.cli``) with a
JSON config file, waits for its ``{"event": "ready"}`` line and stops it with SIGTERM
(SIGKILL after a grace period) when the ``with`` block ends, whatever happened.
"""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Mapping

from protocol.errors import ConfigError, ServotwinTimeoutError


def emulator_command() -> list[str]:
    exe = Path(sys.executable).with_name("drive-emulator")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-m", "drive_emulator.cli"]


class EmulatorProcess:
    """``with EmulatorProcess(config, workdir) as emu: ...`` (``emu.ready`` = the ready
    line as a dict).

    Parameters
    ----------
    config : mapping
        The emulator's JSON config (see ``drive-emulator --help``).
    workdir : path
        Where the config file (and store files named in it) go.
    ready_timeout : float
        Seconds to wait for the ready line.
    """

    def __init__(self, config: Mapping[str, Any], workdir: str | os.PathLike[str],
                 ready_timeout: float = 30.0) -> None:
        self.config = dict(config)
        self.workdir = Path(workdir)
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen[str] | None = None
        self.ready: dict[str, Any] = {}

    def __enter__(self) -> "EmulatorProcess":
        self.workdir.mkdir(parents=True, exist_ok=True)
        cfg = self.workdir / "drives.json"
        cfg.write_text(json.dumps(self.config, indent=1))
        self.proc = subprocess.Popen(emulator_command() + ["--config", str(cfg)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=self.workdir)
        try:
            self.ready = self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_ready(self) -> dict[str, Any]:
        assert self.proc is not None and self.proc.stdout is not None
        deadline = time.monotonic() + self.ready_timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise ConfigError(f"drive-emulator exited with {self.proc.returncode}: "
                                  f"{err.strip()}")
            r, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if r:
                line = self.proc.stdout.readline()
                try:
                    msg = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(msg, dict) and msg.get("event") == "ready":
                    return msg
        raise ServotwinTimeoutError(f"drive-emulator not ready within {self.ready_timeout} s")

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGTERM, wait, SIGKILL if needed; the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(grace)
        for s in (p.stdout, p.stderr):
            if s is not None:
                s.close()
        self.proc = None
        return p.returncode

    def __exit__(self, *exc: Any) -> None:
        self.stop()
