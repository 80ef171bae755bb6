"""Commissioning jobs of the ``tune`` queryable: one at a time per drive, progress as data.

:class:`JobBook` is pure bookkeeping (which drive runs which job; refusals with a clear
message); the service runs each job in a worker thread and publishes the
:class:`JobProgress` records under ``servo/@v1/<drive>/jobs/<id>``.
"""
from __future__ import annotations

import itertools
import json
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol

from protocol.errors import ServotwinError
from protocol.keys import job_key
from protocol.schemas import TuneRequest

JOB_SCHEMA = "servotwin.job/1"
RESULT_SCHEMA = "servotwin.tune-result/1"
JOB_STATES = ("accepted", "running", "done", "failed")


class Busy(ServotwinError):
    """The drive already runs a commissioning job (a state of the service, not a bad
    value: ask again when the job is done)."""

    def __init__(self, drive: str, job_id: str) -> None:
        super().__init__(f"drive {drive} is being tuned by job {job_id}; "
                         "wait for it to finish (progress on "
                         f"{job_key(drive, job_id)})")
        self.drive = drive
        self.job_id = job_id


@dataclass(frozen=True)
class JobProgress:
    """One progress record of a job (published on its ``jobs/<id>`` key)."""

    drive: str
    job: str
    state: str                       # accepted, running, done, failed
    step: str = ""                   # e.g. identify, design, commit, verify, store
    message: str = ""
    detail: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> bytes:
        return json.dumps({"schema": JOB_SCHEMA, "drive": self.drive, "job": self.job,
                           "state": self.state, "step": self.step, "message": self.message,
                           "detail": dict(self.detail)}, default=str).encode()


class TuneBackend(Protocol):
    """Runs one commissioning on the bus; returns a JSON-able result record.

    ``progress(step, message, detail)`` may be called from the worker thread.
    """

    def __call__(self, node: int, request: TuneRequest,
                 progress: Callable[[str, str, Mapping[str, Any]], None]
                 ) -> Mapping[str, Any]: ...


class JobBook:
    """Which drive is being tuned by which job (thread safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._running: dict[str, str] = {}
        self._ids = itertools.count(1)

    def new_id(self) -> str:
        return f"j{next(self._ids)}"

    def begin(self, drive: str, job_id: str | None = None) -> str:
        """Reserve ``drive`` for a new job; raise :class:`Busy` if one runs."""
        with self._lock:
            if drive in self._running:
                raise Busy(drive, self._running[drive])
            jid = job_id or self.new_id()
            job_key(drive, jid)           # validates the id
            self._running[drive] = jid
            return jid

    def end(self, drive: str, job_id: str) -> None:
        with self._lock:
            if self._running.get(drive) == job_id:
                del self._running[drive]

    def running(self, drive: str) -> str | None:
        with self._lock:
            return self._running.get(drive)
