"""Helpers shared by the CLI commands: JSON output of results (:func:`emit`), the drive
connection of the bus commands and their exit codes."""
from __future__ import annotations

import contextlib
import json
import sys
from typing import Any, Callable, Iterator, TextIO

from protocol.schemas import jsonable


def emit(result: Any, as_json: bool, human: Callable[[Any], str] | None = None,
         stream: TextIO | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or through ``human`` for a terminal."""
    out = stream or sys.stdout
    if as_json or human is None:
        out.write(json.dumps(jsonable(result), indent=None if as_json else 2) + "\n")
    else:
        out.write(human(result).rstrip("\n") + "\n")


@contextlib.contextmanager
def drive_client(args: Any) -> Iterator[Any]:
    """A :class:`tuner.master.client.DriveClient` for ``--node`` on the bus of the
    ``tuner commission`` bus flags; the network is closed on exit."""
    from tuner.commands.commission import bus_from_args
    from tuner.master.bus import close_network, open_network
    from tuner.master.client import DriveClient

    net = open_network(bus_from_args(args))
    try:
        client = DriveClient(net, args.node)
        try:
            yield client
        finally:
            client.close()
    finally:
        close_network(net)


#: SDO aborts by which a drive refuses a value (bad input: exit 2); any other failure on
#: the bus is a runtime failure (exit 1)
REFUSALS = frozenset({0x06090030, 0x06090031, 0x06090032, 0x08000020, 0x06070012,
                      0x06070013, 0x06070010})


def failure_exit(err: Exception, prog: str = "tuner") -> int:
    """Print one line for a failure on the bus; 2 when the drive refused the input, 1
    otherwise."""
    print(f"{prog}: error: {err}", file=sys.stderr)
    return 2 if getattr(err, "code", None) in REFUSALS else 1


def utc_now() -> str:
    """ISO 8601 UTC time of now, to the second (provenance ``created``)."""
    import datetime

    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
