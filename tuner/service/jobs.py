"""Commissioning jobs of the ``tune`` queryable: one at a time per drive, progress as data.

:class:`JobBook` is pure bookkeeping (which drive runs which job; refusals naming the
running job); :func:`fraction` maps a workflow step onto the fraction of a job done.
The service runs each job in its own thread and publishes its
:class:`~protocol.schemas.JobRecord` records under ``servo/@v1/<drive>/jobs/<id>``.

Progress channel (backend -> service): ``progress(step, message, detail)``; ``detail``
may carry ``fraction`` (of the whole job, [0, 1]), ``sim_s`` (simulated seconds since
the job started) and ``wall_s``; what it does not carry the service fills in (fraction
from the step, wall time from its clock).
"""
from __future__ import annotations

import itertools
import threading
from typing import Any, Callable, Mapping, Protocol

from protocol.errors import ServotwinError
from protocol.keys import job_key
from protocol.schemas import TuneRequest

#: the workflow's steps in order and their share of a typical job's time
STEPS: tuple[tuple[str, float], ...] = (
    ("discover", 0.02), ("model", 0.25), ("design", 0.08), ("predict", 0.05),
    ("noise", 0.03), ("baseline", 0.2), ("write", 0.03), ("verify", 0.3),
    ("accept", 0.05), ("rollback", 0.02))


def fraction(step: str, done: bool) -> float | None:
    """The fraction of a job done when ``step`` starts (or is done); None for a step
    the table does not know."""
    acc = 0.0
    total = sum(w for _, w in STEPS)
    for name, w in STEPS:
        if name == step:
            return min(1.0, (acc + (w if done else 0.0)) / total)
        acc += w
    return None


class JobProgress:
    """The fraction of a whole job from the workflow's detailed progress (pure).

    The master's ``on_progress(step, what, detail)`` gives the fraction of one wait for
    cycles within ``step``; a step may wait several times, so the job's fraction is that
    wait's share of the step's slice of :data:`STEPS`, never below what was already
    reported (a progress bar does not go back)."""

    def __init__(self) -> None:
        self.last = 0.0

    def update(self, step: str, within: float | None, done: bool = False) -> float | None:
        """The job's fraction after ``within`` (of the current wait, in [0, 1], None: not
        known) of ``step``; ``done``: the step ended. None for a step not in the table."""
        lo, hi = fraction(step, False), fraction(step, True)
        if lo is None or hi is None:
            return None
        if done:
            f = hi
        elif within is None:
            f = lo
        else:
            f = lo + min(1.0, max(0.0, float(within))) * (hi - lo)
        self.last = max(self.last, f)
        return self.last


class Busy(ServotwinError):
    """The drive already runs a commissioning job (a state of the service, not a bad
    value: ask again when the job is done)."""

    def __init__(self, drive: str, job_id: str) -> None:
        super().__init__(f"drive {drive} is being tuned by job {job_id}; "
                         "wait for it to finish (progress on "
                         f"{job_key(drive, job_id)})")
        self.drive = drive
        self.job_id = job_id


class TuneBackend(Protocol):
    """Runs one commissioning on the bus; returns a JSON-able result record.

    ``progress(step, message, detail)`` may be called from the worker thread.
    """

    def __call__(self, node: int, request: TuneRequest,
                 progress: Callable[[str, str, Mapping[str, Any]], None]
                 ) -> Mapping[str, Any]: ...


class JobBook:
    """Which drive is being tuned by which job (thread safe)."""

    def __init__(self, prefix: str = "") -> None:
        self._lock = threading.Lock()
        self._running: dict[str, str] = {}
        self._ids = itertools.count(1)
        self.prefix = prefix              # the epoch's: ids stay unique across restarts

    def new_id(self) -> str:
        n = next(self._ids)
        return f"j{n}_{self.prefix}" if self.prefix else f"j{n}"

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

    def all_running(self) -> dict[str, str]:
        with self._lock:
            return dict(self._running)
