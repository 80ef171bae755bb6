"""tuner: design, commissioning and the Zenoh service.

Errors raised on purpose (:class:`protocol.errors.ServotwinError`) end the command with
one line naming the value and what is allowed: exit status 2 for bad input (a
:class:`~protocol.errors.ConfigError` or a design the data cannot give), 1 for a failure
at run time (a timeout, an SDO abort, a busy drive); ``--debug`` shows the traceback
instead.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys
from typing import Sequence

from protocol.errors import ServotwinError, exit_status


def _command_modules() -> list:
    import tuner.commands as pkg

    mods = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"tuner.commands.{info.name}"))
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tuner", description=__doc__.split("\n")[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    design = top.add_parser("design", help="controller design on a plant model (no bus)")
    design_sub = design.add_subparsers(dest="method", metavar="METHOD")
    for mod in _command_modules():
        register = getattr(mod, "register", None)
        if register is None:
            continue
        register(top, "top")
        register(design_sub, "design")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except ServotwinError as err:
        if args.debug:
            raise
        print(f"tuner: error: {err}", file=sys.stderr)
        return exit_status(err)
    except KeyboardInterrupt:
        print("tuner: interrupted", file=sys.stderr)
        return 130


def script() -> None:
    """The ``tuner`` console script: :func:`main`, then the process ends without the
    interpreter's finalization (docs/service.md, "Ending the process"). Zenoh's native
    threads can still call into Python while it finalizes, and such a thread is
    unwound by a forced exit that its Rust frames do not allow: the process aborts
    (SIGABRT) after a clean stop. Everything is closed and flushed before."""
    rc = main()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):      # a closed pipe: nothing more to say
            pass
    os._exit(rc)


if __name__ == "__main__":
    script()
