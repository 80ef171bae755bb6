"""A CAN frame as data: what the node consumes and produces."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Frame:
    """A CAN frame as data (11-bit id)."""

    can_id: int
    data: bytes
