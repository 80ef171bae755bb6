"""The servotwin error tree (every class that servotwin raises on purpose).

::

    ServotwinError
     +-- ConfigError (ValueError)          a bad value from a user, file or frame
     |    +-- ModelError                   a malformed or unphysical plant model
     |    +-- UnknownNameError (LookupError) an unknown plant, variant, method, ...
     |    +-- SchemaError                  a malformed payload (protocol.schemas)
     +-- DesignError                       a design that cannot be carried out
     |    +-- InitialPFCError              the initial PFC is refused (tuner.design.pfc)
     |    +-- PFCSolverError               the LMI solver failed (tuner.design.pfc)
     |    +-- ConstraintsNotMet            no design meets the margin constraints
     |                                     (tuner.design.constrained)
     +-- ProtocolError                     a wire-level violation (CAN, CANopen, Zenoh)
     |    +-- SdoAbortError                an SDO access refused with a CiA 301 abort code
     |    +-- ChecksumError                data whose checksum does not match (lost or
     |                                     corrupted on the way: read it again)
     |    +-- DriveRebootedError           the drive rebooted or went silent
     |                                     (tuner.master.client)
     +-- ServotwinTimeoutError (TimeoutError) a peer did not answer in time
     +-- Busy                              the drive runs a commissioning job
     |                                     (tuner.service.jobs)
     +-- ClockStopped                      the bus clock stopped under a waiting job
     |                                     (tuner.master.clock)
     +-- Refused                           the service refused a remote job
                                           (tuner.commands.tune)

Messages name the offending value and what is allowed. Both command-line tools map the
tree onto their exit status with :func:`exit_status`: 2 for bad input
(:class:`ConfigError`, :class:`DesignError`), 1 for a failure at run time.
"""
from __future__ import annotations


class ServotwinError(Exception):
    """Root of every error raised on purpose by servotwin."""


class ConfigError(ServotwinError, ValueError):
    """A value given by a user, a file or a frame is not allowed."""


class ModelError(ConfigError):
    """A plant model is malformed (shape, non-finite, unphysical)."""


class UnknownNameError(ConfigError, LookupError):
    """A name (plant, variant, method, signal) is not known."""

    def __str__(self) -> str:  # LookupError would quote the message like a key
        return str(self.args[0]) if self.args else ""


class DesignError(ServotwinError):
    """A controller design cannot be carried out with the given data."""


class ProtocolError(ServotwinError):
    """A wire-level rule was broken."""


class ChecksumError(ProtocolError):
    """Data arrived whose checksum does not match (e.g. the recorder capture's CRC-32):
    frames were lost or corrupted on the way; reading it again may succeed."""


class SdoAbortError(ProtocolError):
    """An SDO access was refused with a CiA 301 abort code: raised by the emulator's SDO
    server (and turned into an abort frame) and by the tuner's client when a drive
    answered with one.

    Parameters
    ----------
    code : int
        The abort code (:class:`protocol.od.SdoAbort`; ``label`` is ``unknown`` for a
        code outside the table).
    message : str
        Why, in the refusing side's words.
    node_id, index, subindex : int, optional
        The drive and the entry, when the refusal came over the bus.
    what : str
        What was being done (``read``, ``write``, ...).
    """

    def __init__(self, code: int, message: str = "", node_id: int | None = None,
                 index: int | None = None, subindex: int = 0, what: str = "") -> None:
        from protocol.od import SdoAbort

        self.code = int(code)
        self.node_id, self.index, self.subindex = node_id, index, subindex
        try:
            self.label = SdoAbort(self.code).name
        except ValueError:
            self.label = "unknown"
        where = ""
        if node_id is not None and index is not None:
            where = f"drive {node_id} refused {what or 'access to'} 0x{index:04X}:{subindex}: "
        super().__init__(f"{where}SDO abort 0x{self.code:08X} ({self.label})"
                         f"{': ' + message if message else ''}")


class ServotwinTimeoutError(ServotwinError, TimeoutError):
    """A peer did not answer in time."""


def exit_status(err: BaseException) -> int:
    """Exit status of a command that ended with ``err``: 2 for bad input (a
    :class:`ConfigError`, or a :class:`DesignError`: a design the given data cannot
    give), 1 for a failure at run time (timeouts, aborts and other protocol errors, a
    busy drive, anything unexpected)."""
    return 2 if isinstance(err, (ConfigError, DesignError)) else 1


def require_finite(name: str, value: float) -> float:
    """Return ``float(value)`` or raise :class:`ConfigError` naming ``name``."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name} (={value!r}) must be a real number") from err
    if not math.isfinite(v):
        raise ConfigError(f"{name} (={value!r}) must be finite")
    return v


def require_positive(name: str, value: float) -> float:
    """Return ``float(value)`` if finite and > 0, else raise :class:`ConfigError`."""
    v = require_finite(name, value)
    if v <= 0.0:
        raise ConfigError(f"{name} (={value!r}) must be > 0")
    return v
