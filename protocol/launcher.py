"""The ``drive-emulator`` CLI as a child process: the one launcher of the demo, the
benchmarks, the pytest plugin and the tests.

The tuner never imports the emulator (nor the emulator the tuner): both start the
``drive-emulator`` executable (the one installed beside the running Python, else
``python -m drive_emulator.cli``), with command-line arguments or a JSON config file,
wait for its ``{"event": "ready", ...}`` line and end it with a signal (SIGKILL after a
grace period). No bus and no session here: a child process, its ready line, its end.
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
from typing import Any, Mapping, Sequence

from protocol.bus import BusConfig
from protocol.errors import ConfigError, ProtocolError, ServotwinTimeoutError


def emulator_command() -> list[str]:
    """The command that runs the ``drive-emulator`` CLI of this Python environment."""
    exe = Path(sys.executable).with_name("drive-emulator")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-m", "drive_emulator.cli"]


class EmulatorProcess:
    """``drive-emulator`` in a child process; ``with EmulatorProcess(...) as emu:`` starts
    it and stops it whatever happened (``emu.ready`` = the ready line as a dict).

    Parameters
    ----------
    args : sequence of str
        Command-line arguments (``--node 5:lens --channel ...``).
    config : mapping, optional
        A JSON config (see ``drive-emulator --help``), written to ``workdir/drives.json``
        and passed as ``--config``.
    workdir : path, optional
        Working directory of the process (where the config file and store files named in
        it go); default the current one.
    bus_config : BusConfig, optional
        The bus the emulator runs on, for the caller's own use.
    ready_timeout : float
        Seconds to wait for the ready line.
    """

    def __init__(self, args: Sequence[str] = (), *, config: Mapping[str, Any] | None = None,
                 workdir: str | os.PathLike[str] | None = None,
                 bus_config: BusConfig | None = None, ready_timeout: float = 30.0) -> None:
        self.args = list(args)
        self.config = None if config is None else dict(config)
        self.workdir = None if workdir is None else Path(workdir)
        self.bus_config = bus_config
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen[str] | None = None
        self.ready: dict[str, Any] = {}

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self) -> "EmulatorProcess":
        """Start the process and wait for its ready line.

        Raises
        ------
        ConfigError
            The emulator refused its arguments (exit status 2).
        ProtocolError
            It exited otherwise before it was ready.
        ServotwinTimeoutError
            No ready line within ``ready_timeout``.
        """
        args = list(self.args)
        if self.config is not None:
            wd = self.workdir or Path.cwd()
            wd.mkdir(parents=True, exist_ok=True)
            cfg = wd / "drives.json"
            cfg.write_text(json.dumps(self.config, indent=1))
            args += ["--config", str(cfg)]
        self.proc = subprocess.Popen(emulator_command() + args, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, cwd=self.workdir)
        try:
            self.ready = self._wait_ready()
        except BaseException:
            self.kill()
            raise
        return self

    def _wait_ready(self) -> dict[str, Any]:
        p = self.proc
        assert p is not None and p.stdout is not None
        deadline = time.monotonic() + self.ready_timeout
        while time.monotonic() < deadline:
            r, _, _ = select.select([p.stdout], [], [], 0.2)
            if r:
                line = p.stdout.readline()
                if line:
                    try:
                        msg = json.loads(line)
                    except json.JSONDecodeError:
                        continue
                    if isinstance(msg, dict) and msg.get("event") == "ready":
                        return msg
                    continue
            if p.poll() is not None:
                err = (p.stderr.read() if p.stderr else "").strip()
                kind = ConfigError if p.returncode == 2 else ProtocolError
                raise kind(f"drive-emulator exited with {p.returncode}: {err}")
        raise ServotwinTimeoutError(f"drive-emulator not ready within {self.ready_timeout} s")

    def kill(self) -> None:
        """SIGKILL: the drives vanish without a word (no NMT, no more heartbeats)."""
        self.stop(signal.SIGKILL)

    def stop(self, sig: int = signal.SIGTERM, grace: float = 5.0) -> int | None:
        """Send ``sig``, wait ``grace`` [s], SIGKILL if still running; the exit status
        (``None`` when it never started). The pipes are closed."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(grace)
        for f in (p.stdout, p.stderr):
            if f is not None:
                f.close()
        return p.returncode

    def restart(self) -> "EmulatorProcess":
        """Stop (SIGTERM) and start again with the same arguments."""
        self.stop()
        return self.start()

    def __enter__(self) -> "EmulatorProcess":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
