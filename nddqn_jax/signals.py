"""Stop signals: SIGINT/SIGTERM as a flag checked between chunks, agreed over processes."""

from __future__ import annotations

import signal

import jax
import numpy as np
from jax.experimental import multihost_utils


class TrainingInterrupted(RuntimeError):
    """Raised after SIGINT/SIGTERM once the checkpoint and logs are written.

    `where` says what was interrupted (e.g. "after chunk 3 of 40; checkpoint ..."),
    without the resume hint, so that a CLI can name its own resume command.
    """

    def __init__(self, message: str, where: str | None = None):
        super().__init__(message)
        self.where = message if where is None else where


class StopSignals:
    """Turns SIGINT/SIGTERM into a flag that the host checks at safe points.

    Used as a context manager. `train.run` checks the flag after each chunk; a CLI
    that installs one around its whole run (`with StopSignals():`) also checks it
    between its phases (training, evaluation, figures, configurations), so that a
    signal at any moment leaves the newest checkpoint and a resume hint, never a
    traceback. While one is active, `train.run` uses it instead of installing its
    own, so a signal that arrives in a run's last chunk is not lost when the run
    returns. A second signal stops at once (`KeyboardInterrupt`).
    """

    _active: StopSignals | None = None

    def __init__(self):
        self.signal_name: str | None = None
        self._previous = {}
        self._outer: StopSignals | None = None

    @classmethod
    def active(cls) -> StopSignals | None:
        """The innermost stopper that is installed, if any."""
        return cls._active

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        self._outer, StopSignals._active = StopSignals._active, self
        return self

    def _handle(self, signum, _frame):
        if self.signal_name is not None:  # a second Ctrl-C: stop now
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        StopSignals._active = self._outer
        return False


def agreed_signal(signal_name: str | None) -> str | None:
    """The stop signal of any process, so that all stop after the same chunk."""
    if jax.process_count() == 1:
        return signal_name
    got = multihost_utils.process_allgather(np.array([signal_name is not None]))
    if signal_name is None and np.any(got):
        return "a signal to another process"
    return signal_name
