"""The axis switches of an emulated drive (pure): a negative and a positive limit switch
and an encoder index pulse, at positions of the plant's output (the physical axis, in
its unit: rad, um, ...). They belong to the machine, not to the controller: the drive
configuration gives them (``drive-emulator --limit-switches NEG,POS --index-pulse
POS[,PERIOD]``, or the ``limit_switches`` / ``index_pulse`` keys of a config file), and
the drive reads them where the plant is (0x60FD, homing, the stop at a limit switch).

A limit switch is active while the axis is at or past its position (``x <= negative``,
``x >= positive``). The index pulse comes once at ``index`` or, with a ``period`` (one
per revolution of a rotary encoder), at every ``index + k period``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.errors import ConfigError

__all__ = ["AxisSwitches", "NEGATIVE_LIMIT", "POSITIVE_LIMIT", "parse_pair"]

#: 0x60FD digital input bits (CiA 402)
NEGATIVE_LIMIT, POSITIVE_LIMIT = 0x1, 0x2


def _finite(name: str, v: float | None) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{name} (={v!r}) must be a finite number [plant unit]")
    return float(v)


@dataclass(frozen=True)
class AxisSwitches:
    """Limit switches and index pulse of one axis [plant output unit]; None: absent."""

    negative: float | None = None
    positive: float | None = None
    index: float | None = None
    period: float | None = None

    def __post_init__(self) -> None:
        for name in ("negative", "positive", "index", "period"):
            object.__setattr__(self, name, _finite(f"{name} switch position" if name in (
                "negative", "positive") else f"index pulse {name}", getattr(self, name)))
        if self.negative is not None and self.positive is not None \
                and not self.negative < self.positive:
            raise ConfigError(f"negative limit switch (={self.negative:g}) must be below "
                              f"the positive one (={self.positive:g})")
        if self.period is not None:
            if self.index is None:
                raise ConfigError("an index pulse period needs the index pulse position")
            if self.period <= 0:
                raise ConfigError(f"index pulse period (={self.period:g}) must be > 0")

    def limit(self, direction: int) -> float | None:
        """The limit switch position in ``direction`` (-1 negative, +1 positive)."""
        return self.negative if direction < 0 else self.positive

    def active(self, direction: int, x: float) -> bool:
        """The limit switch in ``direction`` is active at position ``x``."""
        edge = self.limit(direction)
        return edge is not None and (x <= edge if direction < 0 else x >= edge)

    def inputs(self, x: float) -> int:
        """The 0x60FD bits at ``x``: bit 0 negative, bit 1 positive limit switch."""
        return (NEGATIVE_LIMIT if self.active(-1, x) else 0) | \
            (POSITIVE_LIMIT if self.active(1, x) else 0)

    def next_index(self, x: float, direction: int) -> float | None:
        """The first index pulse strictly beyond ``x`` in ``direction`` (None: none)."""
        if self.index is None:
            return None
        if self.period is None:
            ahead = (self.index - x) * direction > 0
            return self.index if ahead else None
        k = (x - self.index) / self.period
        n = math.floor(k) + 1 if direction > 0 else math.ceil(k) - 1
        return self.index + n * self.period

    @property
    def any(self) -> bool:
        return any(v is not None for v in (self.negative, self.positive, self.index))


def parse_pair(text: str, what: str) -> tuple[float | None, float | None]:
    """``"A,B"`` with either side empty (``",0.5"``) to two floats or None."""
    parts = str(text).split(",")
    if len(parts) != 2:
        raise ConfigError(f"{what} (={text!r}) must be two numbers A,B (either may be "
                          "empty)")
    out: list[float | None] = []
    for p in parts:
        p = p.strip()
        try:
            out.append(float(p) if p else None)
        except ValueError as err:
            raise ConfigError(f"{what} (={text!r}): {p!r} is not a number") from err
    return out[0], out[1]
