"""A pass/fail check of a verification run (shared by the move and the square wave)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Check:
    """One pass/fail figure: ``value`` against ``limit``, and the line that says so."""

    name: str
    value: float
    limit: float
    passed: bool
    text: str


def vibration_ratio_check(what: str, before: float, after: float, limit: float,
                          fmt: str) -> Check:
    """``before / after >= limit`` (a vibration measure improved by at least ``limit``)."""
    ratio = before / max(after, 1e-300)
    return Check("vibration_ratio", ratio, limit, ratio >= limit,
                 f"{what} {before:{fmt}} -> {after:{fmt}} (ratio {ratio:.2f}, limit "
                 f"{limit:g})")


