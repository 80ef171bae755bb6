"""The servotwin error tree.

::

    ServotwinError
     +-- ConfigError (ValueError)          a bad value from a user, file or frame
     |    +-- ModelError                   a malformed or unphysical plant model
     |    +-- UnknownNameError (LookupError) an unknown plant, variant, method, ...
     +-- DesignError                       a design that cannot be carried out
     +-- ProtocolError                     a wire-level violation (CAN, CANopen, Zenoh)
     +-- ServotwinTimeoutError (TimeoutError)

Messages name the offending value and what is allowed.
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


class ServotwinTimeoutError(ServotwinError, TimeoutError):
    """A peer did not answer in time."""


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
