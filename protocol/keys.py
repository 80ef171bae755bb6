"""Zenoh key expressions of servotwin: ``servo/@v1/<drive>/<topic>``.

``<drive>`` is ``<bus>-<node id>``: a bus name of lower-case letters, digits and ``_``
(``can0``, ``vcan0``, ``udp``) and a CANopen node id 1..127, e.g. ``can0-5``.
Pure: builds and validates strings, opens no session.
"""
from __future__ import annotations

import enum
import re

from protocol.errors import ConfigError

PREFIX = "servo/@v1"
_BUS = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
_JOB = re.compile(r"^[A-Za-z0-9_.]{1,64}$")


class Topic(enum.StrEnum):
    """Per-drive topics (docs/architecture.md, the Zenoh key space)."""

    TELEMETRY = "telemetry"   # batched TPDO samples
    STATE = "state"           # NMT / CiA 402 state, active set id and CRC, on change
    EVENTS = "events"         # EMCY, boot-ups, heartbeat loss, commits, rollbacks
    PARAMS = "params"         # queryable: active set and declared model
    TUNE = "tune"             # queryable: a commissioning request
    ALIVE = "alive"           # liveliness token while the heartbeat is seen
    JOBS = "jobs"             # jobs/<id>: progress of a running commissioning
    IDENT = "ident"           # queryable: the last identification and verify moves (read only)


def drive_id(bus: str, node: int) -> str:
    """``<bus>-<node>``; raises :class:`ConfigError` naming a bad bus or node id."""
    if not isinstance(bus, str) or not _BUS.match(bus):
        raise ConfigError(f"bus name (={bus!r}) must match {_BUS.pattern}")
    if isinstance(node, bool) or not isinstance(node, int) or not 1 <= node <= 127:
        raise ConfigError(f"node id (={node!r}) must be an integer in [1, 127]")
    return f"{bus}-{node}"


def parse_drive_id(text: str) -> tuple[str, int]:
    """Inverse of :func:`drive_id`."""
    bus, sep, node = str(text).rpartition("-")
    if not sep or not node.isdigit():
        raise ConfigError(f"drive id (={text!r}) must be <bus>-<node id>, e.g. can0-5")
    drive_id(bus, int(node))
    return bus, int(node)


def key(drive: str, topic: Topic | str) -> str:
    """The key expression of one drive's topic."""
    parse_drive_id(drive)
    t = Topic(topic)
    if t is Topic.JOBS:
        raise ConfigError("jobs keys need a job id: use job_key(drive, job_id)")
    return f"{PREFIX}/{drive}/{t.value}"


def job_key(drive: str, job_id: str) -> str:
    """``servo/@v1/<drive>/jobs/<id>``."""
    parse_drive_id(drive)
    if not isinstance(job_id, str) or not _JOB.match(job_id):
        raise ConfigError(f"job id (={job_id!r}) must match {_JOB.pattern}")
    return f"{PREFIX}/{drive}/{Topic.JOBS.value}/{job_id}"


def any_drive(topic: Topic | str) -> str:
    """Selector for one topic of every drive: ``servo/@v1/*/<topic>``."""
    t = Topic(topic)
    return f"{PREFIX}/*/{t.value}" if t is not Topic.JOBS else f"{PREFIX}/*/jobs/*"


def split_key(key_expr: str) -> tuple[str, Topic, str | None]:
    """``(drive, topic, job_id or None)`` of a concrete key; ConfigError if foreign."""
    parts = str(key_expr).split("/")
    if len(parts) < 4 or "/".join(parts[:2]) != PREFIX:
        raise ConfigError(f"key (={key_expr!r}) is not under {PREFIX}/<drive>/<topic>")
    drive = parts[2]
    parse_drive_id(drive)
    try:
        topic = Topic(parts[3])
    except ValueError as err:
        raise ConfigError(f"topic (={parts[3]!r}) must be one of "
                          f"{[t.value for t in Topic]}") from err
    if topic is Topic.JOBS:
        if len(parts) != 5:
            raise ConfigError(f"key (={key_expr!r}) must be {PREFIX}/<drive>/jobs/<id>")
        job_key(drive, parts[4])
        return drive, topic, parts[4]
    if len(parts) != 4:
        raise ConfigError(f"key (={key_expr!r}) has extra chunks after the topic")
    return drive, topic, None
