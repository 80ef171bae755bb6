"""What ``tuner watch`` shows: a pure accumulator of one drive's Zenoh topics, and its plot.

:class:`WatchView` is fed decoded records (telemetry batches, state, events, liveliness)
and keeps the last ``window`` seconds of drive time in ring buffers; :meth:`render`
gives the terminal text and :meth:`summary` the JSON record. :func:`plot_window` saves
a PNG of the buffered seconds (position, following error, statusword bits).
"""
from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Deque

from protocol.errors import ConfigError
from protocol.schemas import DriveEvent, DriveState, TelemetryBatch, TelemetryGap
from protocol.od import State402
from tuner.service.decode import state402, state402_name
from tuner.service.telemetry import TelemetryTracker


@dataclass(frozen=True)
class WatchPoint:
    t: float
    position: float
    following_error: float
    statusword: int


class WatchView:
    """One drive's live picture.

    Parameters
    ----------
    drive : str
        ``<bus>-<node>``.
    window : float
        Seconds of drive time kept for the plot [s].
    max_events : int
        Last events kept.
    """

    def __init__(self, drive: str, window: float = 5.0, max_events: int = 8) -> None:
        if not (isinstance(window, (int, float)) and 0 < window <= 3600):
            raise ConfigError(f"window (={window!r}) must be in (0, 3600] s")
        self.drive = drive
        self.window = float(window)
        self.points: Deque[WatchPoint] = collections.deque()
        self.tracker = TelemetryTracker()
        self.state: DriveState | None = None
        self.events: Deque[DriveEvent] = collections.deque(maxlen=max_events)
        self.alive: bool | None = None
        self.batches = 0

    # ---------------------------------------------------------------- feed
    def add_record(self, rec: TelemetryBatch | TelemetryGap) -> None:
        """A telemetry record: a batch (its samples are kept) or a gap record."""
        epochs = len(self.tracker.epochs)
        self.tracker.feed(rec)
        if len(self.tracker.epochs) != epochs and epochs:
            self.points.clear()               # another service run: its own drive time
        if isinstance(rec, TelemetryBatch):
            self._points(rec)

    def add_batch(self, b: TelemetryBatch) -> None:
        self.add_record(b)

    def _points(self, b: TelemetryBatch) -> None:
        self.batches += 1
        for i in range(len(b)):
            self.points.append(WatchPoint(b.t0 + i * b.dt, b.position[i],
                                          b.following_error[i], b.statusword[i]))
        t_end = self.points[-1].t if self.points else 0.0
        while self.points and self.points[0].t < t_end - self.window:
            self.points.popleft()

    def add_state(self, s: DriveState) -> None:
        self.state = s

    def add_event(self, e: DriveEvent) -> None:
        self.events.append(e)

    def set_alive(self, alive: bool) -> None:
        self.alive = alive

    # -------------------------------------------------------------- output
    def summary(self) -> dict[str, Any]:
        last = self.points[-1] if self.points else None
        return {
            "drive": self.drive, "alive": self.alive,
            "state": None if self.state is None else self.state.to_dict(),
            "samples": self.tracker.received, "batches": self.batches,
            "missing_samples": self.tracker.missing,
            "lost_samples": self.tracker.lost, "lost_records": self.tracker.lost_records,
            "epoch_changes": self.tracker.epoch_changes, "telemetry": self.tracker.to_dict(),
            "last": None if last is None else {
                "t": last.t, "position": last.position,
                "following_error": last.following_error,
                "statusword": last.statusword,
                "cia402": state402_name(state402(last.statusword))},
            "events": [e.to_dict() for e in self.events]}

    def render(self) -> str:
        """The terminal view (plain text, one screen)."""
        s = self.summary()
        st = self.state
        lines = [f"drive {self.drive}   alive: "
                 f"{'yes' if self.alive else 'no' if self.alive is False else '?'}"]
        if st is not None:
            lines.append(f"NMT {st.nmt:<16} CiA 402 {st.cia402:<22} mode {st.mode}")
            if st.active_set_id is None:
                lines.append("active set: not read yet")
            else:
                ver = {True: "verified", False: "UNVERIFIED", None: "?"}[st.set_verified]
                lines.append(f"active set id {st.active_set_id}  CRC "
                             f"{st.active_set_crc}  {ver}")
        last = s["last"]
        if last is not None:
            lines.append(f"t {last['t']:10.3f} s   position {last['position']:12.0f} inc   "
                         f"following error {last['following_error']:8.0f} inc   "
                         f"statusword 0x{last['statusword']:04X}")
        lines.append(f"samples received {s['samples']}  missing {s['missing_samples']} "
                     f"(reported by the service)  lost in transit {s['lost_samples']}  "
                     f"service restarts {s['epoch_changes']}")
        for e in self.events:
            lines.append(f"  [{e.kind}] {e.message}")
        return "\n".join(lines)


def plot_window(view: WatchView, path: str | Path) -> Path:
    """Save the buffered seconds as a PNG (position, following error, statusword).

    Raises
    ------
    ConfigError
        When there are no samples to plot.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not view.points:
        raise ConfigError(f"no telemetry of {view.drive} received: nothing to plot")
    t = [p.t for p in view.points]
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(9, 6.5))
    ax[0].plot(t, [p.position for p in view.points], lw=1)
    ax[0].set_ylabel("position [inc]")
    ax[1].plot(t, [p.following_error for p in view.points], lw=1, color="tab:red")
    ax[1].set_ylabel("following error [inc]")
    ax[2].step(t, [int(state402(p.statusword)) for p in view.points], where="post", lw=1.5,
               color="tab:gray")
    ax[2].set_yticks([int(x) for x in State402])
    ax[2].set_yticklabels([state402_name(x).lower() for x in State402], fontsize=7)
    ax[2].set_ylabel("CiA 402 state")
    ax[2].set_xlabel("drive time [s]")
    title = f"{view.drive}: last {t[-1] - t[0]:.2f} s"
    if view.state is not None:
        title += f"  ({view.state.cia402}, set {view.state.active_set_id})"
    ax[0].set_title(title)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

