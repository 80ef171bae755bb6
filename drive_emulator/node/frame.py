"""A CAN frame as data: what the node consumes and produces."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Frame:
    """A CAN frame as data (11-bit id); ``rtr``: a remote transmission request (no
    data)."""

    can_id: int
    data: bytes
    rtr: bool = False
