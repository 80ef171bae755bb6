"""Shared definitions of servotwin, imported by both the drive emulator and the tuner:
plant models and the catalog, the object dictionary, codecs, the bus description,
Zenoh keys and payload schemas, the error tree.

Pure, with two small edge helpers both sides need and neither may take from the
other: :mod:`protocol.threads` (the serve-until-stopped loop thread) and
:mod:`protocol.launcher` (the ``drive-emulator`` child process). Nothing here opens a
bus or a Zenoh session; a file only when a caller hands it a path.
"""
from protocol.errors import ServotwinError

__version__ = "0.1.0"

__all__ = ["ServotwinError", "__version__"]
