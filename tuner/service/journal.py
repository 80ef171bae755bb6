"""The service's job journal: which commissioning jobs ran, so that a restart knows.

A small JSON file (``servotwin.job-journal/1``), rewritten atomically (temporary file,
fsync, rename) at each change of a job: its start (drive, request, the set that was
active before), the last step it reached, its end (outcome, reason). It also remembers,
per drive, the last set a job verified. The last :attr:`JobJournal.keep` ended jobs are
kept; running jobs always are.

After a restart, :meth:`JobJournal.interrupted` lists the jobs that began and never
ended: the service reports each ``interrupted`` and applies the restart policy of
:func:`restart_action` when it next sees the drive (``docs/service.md``, "Jobs").

:func:`restart_action` is pure; the file I/O is in :class:`JobJournal` alone.
"""
from __future__ import annotations

import json
import os
import tempfile
import threading
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

from protocol.errors import ConfigError

JOURNAL_SCHEMA = "servotwin.job-journal/1"
#: the step after which a job's new set counts as verified (the workflow's accept step)
VERIFIED_STEP = "accept"


@dataclass(frozen=True)
class SetRef:
    """A controller set as the journal keeps it (values only when a rollback needs them)."""

    set_id: int
    crc32: int
    values: tuple[float, ...] = ()

    @property
    def empty(self) -> bool:
        return self.set_id == 0 and not self.values

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SetRef":
        return cls(int(d["set_id"]), int(d["crc32"]), tuple(float(v) for v in
                                                            d.get("values", ())))


@dataclass(frozen=True)
class JournalEntry:
    drive: str
    job: str
    epoch: str
    started: float
    request: Mapping[str, Any] = field(default_factory=dict)
    previous: SetRef | None = None
    step: str = ""
    verified: bool = False            # the job reached VERIFIED_STEP
    outcome: str | None = None        # accepted, rejected, failed, interrupted
    reason: str = ""
    ended: float | None = None
    policy_pending: bool = False      # interrupted: the restart policy is still to apply

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["previous"] = None if self.previous is None else asdict(self.previous)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "JournalEntry":
        prev = d.get("previous")
        return cls(drive=str(d["drive"]), job=str(d["job"]), epoch=str(d.get("epoch", "")),
                   started=float(d.get("started", 0.0)), request=dict(d.get("request") or {}),
                   previous=None if prev is None else SetRef.from_dict(prev),
                   step=str(d.get("step", "")), verified=bool(d.get("verified", False)),
                   outcome=d.get("outcome"), reason=str(d.get("reason", "")),
                   ended=d.get("ended"), policy_pending=bool(d.get("policy_pending", False)))


@dataclass(frozen=True)
class RestartAction:
    """What the service does to a drive whose job was interrupted: ``kind`` is
    ``none`` (the set active is the one from before, or the job had verified it),
    ``rollback`` (commit ``previous`` back) or ``disable`` (no set to go back to: the
    drive is disabled and its set marked unverified)."""

    kind: str
    message: str
    previous: SetRef | None = None


def restart_action(entry: JournalEntry, active_crc: int, active_id: int) -> RestartAction:
    """The restart policy for an interrupted job, given the drive's active set now.

    * the active set is the one the job found (id and CRC): nothing to do;
    * the job had passed verification (it reached the accept step): the set is kept;
    * else the new set is active unverified: with a previous set it is committed back
      (``rollback``), without one the drive is disabled and the set stays marked
      unverified (``disable``) -- the same policy as a failed job.
    """
    prev = entry.previous
    if prev is not None and (prev.crc32, prev.set_id) == (active_crc, active_id):
        return RestartAction("none", "the set active before the job is active")
    if entry.verified:
        return RestartAction("none", f"job {entry.job} had verified the active set")
    if prev is not None and not prev.empty:
        return RestartAction("rollback", f"job {entry.job} was interrupted with an "
                             f"unverified set active: set {prev.set_id} committed back", prev)
    return RestartAction("disable", f"job {entry.job} was interrupted with an unverified "
                         "set active and no previous set: drive disabled, set unverified")


class JobJournal:
    """The journal file (``path`` None: kept in memory only).

    Thread safe: jobs of several drives write to it.
    """

    def __init__(self, path: str | os.PathLike[str] | None, keep: int = 50) -> None:
        if not isinstance(keep, int) or keep < 1:
            raise ConfigError(f"journal keep (={keep!r}) must be an integer >= 1")
        self.path = None if path is None else Path(path)
        self.keep = keep
        self._lock = threading.Lock()
        self._jobs: dict[tuple[str, str], JournalEntry] = {}
        self._verified: dict[str, SetRef] = {}
        self._unverified: dict[str, tuple[int, int]] = {}
        self._found_open: list[JournalEntry] = []
        if self.path is not None and self.path.exists():
            self._load()

    # ------------------------------------------------------------------ file
    def _load(self) -> None:
        assert self.path is not None
        try:
            d = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ConfigError(f"job journal {str(self.path)!r} cannot be read: {err}") from err
        if not isinstance(d, dict) or d.get("schema") != JOURNAL_SCHEMA:
            raise ConfigError(f"job journal {str(self.path)!r} is not a {JOURNAL_SCHEMA} file")
        try:
            for e in d.get("jobs", []):
                entry = JournalEntry.from_dict(e)
                self._jobs[(entry.drive, entry.job)] = entry
            for drive, ref in dict(d.get("verified", {})).items():
                self._verified[str(drive)] = SetRef.from_dict(ref)
            for drive, ref in dict(d.get("unverified", {})).items():
                self._unverified[str(drive)] = (int(ref[0]), int(ref[1]))
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"job journal {str(self.path)!r} is malformed: {err}") from err
        self._found_open = [e for e in self._jobs.values() if e.outcome is None]

    def _save(self) -> None:
        if self.path is None:
            return
        ended = sorted((e for e in self._jobs.values() if e.outcome is not None),
                       key=lambda e: e.ended or 0.0)
        drop = ended[:max(0, len(ended) - self.keep)]
        for e in drop:
            del self._jobs[(e.drive, e.job)]
        body = {"schema": JOURNAL_SCHEMA,
                "jobs": [e.to_dict() for e in self._jobs.values()],
                "verified": {k: asdict(v) for k, v in self._verified.items()},
                "unverified": {k: list(v) for k, v in self._unverified.items()}}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=self.path.name, dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(body, f, separators=(",", ":"))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    # ------------------------------------------------------------------ jobs
    def begin(self, entry: JournalEntry) -> None:
        with self._lock:
            self._jobs[(entry.drive, entry.job)] = entry
            self._save()

    def step(self, drive: str, job: str, step: str) -> None:
        """The job reached ``step`` (written only when it matters to a restart)."""
        with self._lock:
            e = self._jobs.get((drive, job))
            if e is None or e.step == step:
                return
            verified = e.verified or step == VERIFIED_STEP
            self._jobs[(drive, job)] = replace(e, step=step, verified=verified)
            if step in ("write", VERIFIED_STEP) or verified != e.verified:
                self._save()

    def end(self, drive: str, job: str, outcome: str, reason: str, ended: float,
            verified_set: SetRef | None = None, policy_pending: bool = False) -> None:
        """The job's outcome; ``policy_pending``: it was interrupted and the restart
        policy is still to be applied to its drive (:meth:`pending`)."""
        with self._lock:
            e = self._jobs.get((drive, job))
            if e is not None:
                self._jobs[(drive, job)] = replace(e, outcome=outcome, reason=reason,
                                                   ended=ended,
                                                   policy_pending=policy_pending)
            if verified_set is not None:
                self._verified[drive] = verified_set
                self._unverified.pop(drive, None)
            self._save()

    def get(self, drive: str, job: str) -> JournalEntry | None:
        with self._lock:
            return self._jobs.get((drive, job))

    def interrupted(self) -> list[JournalEntry]:
        """Jobs that had begun and not ended when this journal was opened."""
        return list(self._found_open)

    def pending(self, drive: str) -> list[JournalEntry]:
        """Interrupted jobs of ``drive`` whose restart policy is still to apply."""
        with self._lock:
            return [e for e in self._jobs.values() if e.drive == drive and e.policy_pending]

    def policy_applied(self, drive: str, job: str, note: str) -> None:
        with self._lock:
            e = self._jobs.get((drive, job))
            if e is not None:
                self._jobs[(drive, job)] = replace(e, policy_pending=False,
                                                   reason=f"{e.reason}; {note}")
                self._save()

    def verified(self, drive: str) -> SetRef | None:
        """The last set a job verified on ``drive``."""
        with self._lock:
            return self._verified.get(drive)

    def mark_unverified(self, drive: str, set_id: int, crc32: int) -> None:
        """A job left set (``set_id``, ``crc32``) active on ``drive`` without verifying it."""
        with self._lock:
            self._unverified[drive] = (int(set_id), int(crc32))
            self._save()

    def get_unverified(self, drive: str) -> tuple[int, int] | None:
        """(id, CRC) of the set a job left active unverified on ``drive``, if any."""
        with self._lock:
            return self._unverified.get(drive)
