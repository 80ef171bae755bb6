"""Helpers shared by the CLI commands: JSON output of results (:func:`emit`)."""
from __future__ import annotations

import json
import sys
from typing import Any, Callable, TextIO

from protocol.schemas import jsonable


def emit(result: Any, as_json: bool, human: Callable[[Any], str] | None = None,
         stream: TextIO | None = None) -> None:
    """Print ``result`` as JSON (``--json``) or through ``human`` for a terminal."""
    out = stream or sys.stdout
    if as_json or human is None:
        out.write(json.dumps(jsonable(result), indent=None if as_json else 2) + "\n")
    else:
        out.write(human(result).rstrip("\n") + "\n")
