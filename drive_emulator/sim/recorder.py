"""The drive's trace recorder: chosen signals at the loop rate (with decimation) into a
preallocated ring buffer, with a trigger.

States (:class:`RecorderState`)::

    IDLE --arm()--> ARMED --trigger--> TRIGGERED --length samples captured--> DONE
                      (trigger "now": ARMED -> TRIGGERED at once)

While ARMED the ring keeps the most recent samples, so up to ``pre_trigger`` samples
before the trigger are kept; TRIGGERED fills the rest of ``length``. Triggers: ``"now"``
(on arm), ``"move"`` (a move / step starts), ``"excitation"`` (the generator starts).
Triggers happen between two samples; the trigger sample is the first post-trigger one.
"""
from __future__ import annotations

import enum
from typing import Mapping, Sequence

import numpy as np

from protocol.errors import ConfigError, UnknownNameError

__all__ = ["Recorder", "RecorderState", "TRIGGERS"]

TRIGGERS = ("now", "move", "excitation")
MAX_LENGTH = 10_000_000


class RecorderState(enum.IntEnum):
    IDLE = 0
    ARMED = 1
    TRIGGERED = 2
    DONE = 3


class Recorder:
    """Ring-buffer recorder fed by the stepper.

    Parameters
    ----------
    available : sequence of str
        Signal names the drive can record.
    """

    def __init__(self, available: Sequence[str]) -> None:
        self.available = tuple(available)
        self.state = RecorderState.IDLE
        self.signals: tuple[str, ...] = ()
        self.length = 0
        self.decimation = 1
        self.trigger = "now"
        self.pre_trigger = 0
        self._buf = np.zeros((0, 0))
        self._written = 0          # decimated samples written since arm
        self._pos = 0              # next ring slot
        self._post = 0             # samples written since trigger
        self._pre_kept = 0
        self._arm_index = 0
        self._last_index = -1      # sample index of the newest stored sample
        self.trigger_index: int | None = None

    def configure(self, signals: Sequence[str], length: int, decimation: int = 1,
                  trigger: str = "now", pre_trigger: int = 0) -> None:
        """Choose signals, buffer length [stored samples], decimation, trigger, pre-trigger.

        Preallocates the buffer and returns to IDLE. Raises ConfigError /
        UnknownNameError naming the value.
        """
        sig = tuple(signals)
        bad = [s for s in sig if s not in self.available]
        if bad:
            raise UnknownNameError(f"unknown signal(s) {bad}; allowed: {list(self.available)}")
        if not sig:
            raise ConfigError("signals must name at least one signal")
        if len(set(sig)) != len(sig):
            raise ConfigError(f"signals (={list(sig)}) must not repeat")
        for name, v, lo, hi in (("length", length, 1, MAX_LENGTH),
                                ("decimation", decimation, 1, 1_000_000)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ConfigError(f"{name} (={v!r}) must be an integer in [{lo}, {hi}]")
        if trigger not in TRIGGERS:
            raise ConfigError(f"trigger (={trigger!r}) must be one of {TRIGGERS}")
        if (isinstance(pre_trigger, bool) or not isinstance(pre_trigger, (int, np.integer))
                or not 0 <= pre_trigger < length):
            raise ConfigError(f"pre_trigger (={pre_trigger!r}) must be an integer in "
                              f"[0, length-1={length - 1}]")
        self.signals, self.length, self.decimation = sig, int(length), int(decimation)
        self.trigger, self.pre_trigger = trigger, int(pre_trigger)
        self._buf = np.zeros((len(sig), self.length))
        self.state = RecorderState.IDLE
        self.trigger_index = None

    def arm(self, sample_index: int) -> None:
        """Arm at ``sample_index`` (the next sample); trigger "now" fires at once."""
        if self.length == 0:
            raise ConfigError("recorder is not configured (configure() first)")
        self._written = self._pos = self._post = self._pre_kept = 0
        self._arm_index = int(sample_index)
        self._last_index = -1
        self.trigger_index = None
        self.state = RecorderState.ARMED
        if self.trigger == "now":
            self._fire(sample_index)

    def disarm(self) -> None:
        self.state = RecorderState.IDLE

    def notify(self, event: str, sample_index: int) -> None:
        """An event ("move" / "excitation") starts at ``sample_index``."""
        if self.state == RecorderState.ARMED and event == self.trigger:
            self._fire(sample_index)

    def _fire(self, sample_index: int) -> None:
        self.trigger_index = int(sample_index)
        self._pre_kept = min(self._written, self.pre_trigger)
        self.state = RecorderState.TRIGGERED

    def feed(self, k0: int, block: Mapping[str, np.ndarray]) -> None:
        """Store the samples k0 .. k0+n-1 of ``block`` (signal name -> array)."""
        if self.state not in (RecorderState.ARMED, RecorderState.TRIGGERED):
            return
        n = len(next(iter(block.values())))
        d = self.decimation
        j0 = (self._arm_index - k0) % d
        idx = np.arange(j0, n, d)
        if self.state == RecorderState.TRIGGERED:
            need = self.length - self._pre_kept - self._post
            idx = idx[:need]
        if idx.size == 0:
            return
        if self.state == RecorderState.ARMED and idx.size > self.length:
            idx = idx[-self.length:]
        slots = (self._pos + np.arange(idx.size)) % self.length
        for i, s in enumerate(self.signals):
            self._buf[i, slots] = np.asarray(block[s])[idx]
        self._pos = int((self._pos + idx.size) % self.length)
        self._written += idx.size
        self._last_index = k0 + int(idx[-1])
        if self.state == RecorderState.TRIGGERED:
            self._post += idx.size
            if self._post >= self.length - self._pre_kept:
                self.state = RecorderState.DONE

    @property
    def count(self) -> int:
        """Stored samples in the capture window (pre-trigger kept + post-trigger)."""
        if self.state in (RecorderState.TRIGGERED, RecorderState.DONE):
            return self._pre_kept + self._post
        return min(self._written, self.length)

    def data(self) -> dict[str, np.ndarray]:
        """The capture window in time order (signal -> array), plus ``"sample_index"``."""
        c = self.count
        start = (self._pos - c) % self.length if self.length else 0
        order = (start + np.arange(c)) % self.length if c else np.zeros(0, dtype=int)
        out = {s: self._buf[i, order].copy() for i, s in enumerate(self.signals)}
        first = self._last_index - self.decimation * (c - 1)
        out["sample_index"] = first + self.decimation * np.arange(c, dtype=np.int64)
        return out

    @property
    def nbytes(self) -> int:
        return int(self._buf.nbytes)
