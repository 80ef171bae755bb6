"""A loop served until stopped, in the caller's thread or a daemon thread, that keeps the
exception that ended it: the one runner of the drive emulator's node loop and the
tuner's bus loop.

No I/O of its own: the subclass's :meth:`StoppableLoop.serve` does the work.
"""
from __future__ import annotations

import threading


class StoppableLoop:
    """Base of a loop served until :meth:`stop`.

    :meth:`run` serves in the caller's thread (the exception that ends it is kept in
    :attr:`error` and re-raised); :meth:`run_in_thread` serves in a daemon thread (the
    exception is only kept: the owner reads :attr:`error`).

    Attributes
    ----------
    error : BaseException or None
        What ended the loop, if anything did.
    thread_name : str
        Name of the daemon thread (class attribute).
    """

    thread_name = "servotwin-loop"

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def stopping(self) -> bool:
        """:meth:`stop` or :meth:`request_stop` was called."""
        return self._stop.is_set()

    def serve(self) -> None:
        """The loop: runs until :attr:`stopping` (subclasses)."""
        raise NotImplementedError

    def run(self) -> None:
        """Serve until :meth:`stop`; an error is kept in :attr:`error` and re-raised."""
        try:
            self.serve()
        except BaseException as err:  # noqa: BLE001 - kept and re-raised
            self.error = err
            raise

    def run_in_thread(self) -> None:
        """Serve in a daemon thread (:meth:`stop` joins it)."""
        self._thread = threading.Thread(target=self._run_kept, name=self.thread_name,
                                        daemon=True)
        self._thread.start()

    def _run_kept(self) -> None:
        try:
            self.run()
        except BaseException:  # noqa: BLE001, S110 - kept in self.error
            pass

    def request_stop(self) -> None:
        """Ask the loop to stop (safe from a signal handler; does not wait)."""
        self._stop.set()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the loop and wait up to ``timeout`` [s] for its thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
