"""Persistence of a node's saved parameters (0x1010 / 0x1011): the file edge.

The file is JSON ``{"schema": "servotwin.store/1", "crc32": ..., "body": {...}}`` where
``crc32`` is the CRC-32 of the canonical JSON of ``body``. A save writes a temporary
file in the same directory, flushes and fsyncs it, then ``os.replace``-s it over the
store (atomic on POSIX) and fsyncs the directory: a process killed at any instant
(SIGKILL) leaves the old store or the new one, never a mix. A file that is not a store
(truncated, empty, garbage, another schema, a CRC mismatch, a body of the wrong shape)
is refused on load (:class:`protocol.errors.ConfigError`), never half-applied, and
moved aside (``<name>.corrupt``, ``<name>.corrupt.1``, ...) so that it is kept for a
post-mortem and never overwritten by the next save.
"""
from __future__ import annotations

import json
import os
import zlib
from pathlib import Path
from typing import Any, Mapping, Protocol

from protocol.errors import ConfigError

SCHEMA = "servotwin.store/1"


class ParameterStore(Protocol):
    """What a node needs from its store."""

    def load(self) -> Mapping[str, Any] | None: ...

    def save(self, body: Mapping[str, Any]) -> None: ...

    def clear(self) -> None: ...


def _canonical(body: Mapping[str, Any]) -> bytes:
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False
                      ).encode("utf-8")


def encode_store(body: Mapping[str, Any]) -> bytes:
    """The file bytes for ``body`` (pure)."""
    raw = _canonical(body)
    return json.dumps({"schema": SCHEMA, "crc32": zlib.crc32(raw) & 0xFFFFFFFF,
                       "body": json.loads(raw)}, sort_keys=True, indent=1).encode("utf-8")


def decode_store(blob: bytes) -> dict[str, Any]:
    """Parse and check a store file (pure).

    Raises
    ------
    ConfigError
        Not JSON, wrong schema, or CRC mismatch (a corrupted file).
    """
    try:
        doc = json.loads(blob)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"store file is not valid JSON: {err}") from err
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ConfigError(f"store file schema must be {SCHEMA!r}")
    body = doc.get("body")
    if not isinstance(body, dict):
        raise ConfigError("store file has no body object")
    crc = zlib.crc32(_canonical(body)) & 0xFFFFFFFF
    if crc != doc.get("crc32"):
        raise ConfigError(f"store file CRC-32 mismatch (file {doc.get('crc32')!r}, "
                          f"body 0x{crc:08X})")
    _check_body(body)
    return body


def _check_body(body: Mapping[str, Any]) -> None:
    """The shape a node's store body has (what 0x1010 'save' writes)."""
    for key in ("entries", "plant", "controller"):
        if key in body and not isinstance(body[key], dict):
            raise ConfigError(f"store body: {key!r} must be an object")
    for name, value in dict(body.get("plant", {})).items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"store body: plant parameter {name!r} (={value!r}) must be "
                              "a number")
    ctl = body.get("controller")
    if ctl is not None and not isinstance(ctl.get("values"), list):
        raise ConfigError("store body: controller values must be a list")


class FileStore:
    """A store file at ``path`` (created on the first save).

    Parameters
    ----------
    path : str or Path
    fsync : bool
        fsync file and directory (True for real persistence; tests may keep it on).
    """

    def __init__(self, path: str | os.PathLike[str], fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync

    def _stale_temps(self) -> list[Path]:
        own = f".{self.path.name}.{os.getpid()}.tmp"
        return [p for p in self.path.parent.glob(f".{self.path.name}.*.tmp") if p.name != own]

    def load(self) -> dict[str, Any] | None:
        """The saved body, None when no store exists. Raises ConfigError if corrupt.

        Temporary files left by a save that was killed before its rename are removed
        (they never were the store).
        """
        for p in self._stale_temps():
            p.unlink(missing_ok=True)
        try:
            blob = self.path.read_bytes()
        except FileNotFoundError:
            return None
        try:
            return decode_store(blob)
        except ConfigError as err:
            aside = self._move_aside()
            raise ConfigError(f"{err} (kept as {aside.name})") from err

    def _move_aside(self) -> Path:
        n = 0
        while True:
            aside = self.path.with_name(f"{self.path.name}.corrupt" + (f".{n}" if n else ""))
            if not aside.exists():
                break
            n += 1
        os.replace(self.path, aside)
        return aside

    def save(self, body: Mapping[str, Any]) -> None:
        """Write atomically (temp file + fsync + rename + directory fsync)."""
        data = encode_store(body)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            if self.fsync:
                os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.replace(tmp, self.path)
        except OSError:
            tmp.unlink(missing_ok=True)
            raise
        if self.fsync:
            dfd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)

    def clear(self) -> None:
        """Drop the store (0x1011 'load': defaults after the next reset)."""
        self.path.unlink(missing_ok=True)


class MemoryStore:
    """A store held in memory (a node without ``--store``; survives NMT resets only)."""

    def __init__(self) -> None:
        self._blob: bytes | None = None

    def load(self) -> dict[str, Any] | None:
        return None if self._blob is None else decode_store(self._blob)

    def save(self, body: Mapping[str, Any]) -> None:
        self._blob = encode_store(body)

    def clear(self) -> None:
        self._blob = None
