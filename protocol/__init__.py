"""Shared, pure definitions of servotwin: plant models, the plant catalog, errors.

Nothing in this package opens a bus, a Zenoh session, a file (except when a caller
hands it a path to parse) or reads the clock.
"""
from protocol.errors import ServotwinError

__all__ = ["ServotwinError"]
