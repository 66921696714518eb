"""Stop requests to the process of `lsf reproduce`: SIGTERM, SIGINT and SIGHUP (a scheduler,
`timeout`, systemd, `kill PID`, a terminal's Ctrl-C or its closing).

The first asks every run to stop after its episode in progress, checkpointed; the second, to
stop at once (a rerun resumes from the last checkpoints). The handler only counts: the loop of
the back end (:mod:`experiments.parallel.pool`, :mod:`experiments.parallel.ray_runs`) looks at the
count every :data:`POLL` seconds and acts on it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing import resource_tracker
from typing import Any

SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
POLL = 0.5  # [s] between two looks of a back end's loop at the stop requests


@dataclass
class StopSignals:
    """Counts SIGTERM/SIGINT/SIGHUP while :meth:`installed`; never raises."""

    count: int = 0
    first: int = 0  # the first signal's number (0: none yet)
    _previous: dict[int, Any] = field(default_factory=dict)

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1
        self.first = self.first or signum

    @property
    def name(self) -> str:
        return signal.Signals(self.first).name if self.first else ""

    @property
    def exit_code(self) -> int:
        """128 + the first signal's number, as a shell reports a process that it stopped."""
        return 128 + self.first

    def announce(self, seen: int) -> str | None:
        """The line to print for the requests after the first ``seen`` ones (None: none new)."""
        if self.count <= seen:
            return None
        if self.count == 1:
            return (f"{self.name}: the running runs stop after their episode in progress, "
                    "checkpointed (a second signal stops them at once)")
        return "stopping the runs at once; a rerun resumes them from their last checkpoints"

    @contextmanager
    def installed(self) -> Iterator[StopSignals]:
        """This handler for :data:`SIGNALS` (in the main thread only), then the previous ones."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        self._previous = {sig: signal.signal(sig, self) for sig in SIGNALS}
        try:
            yield self
        finally:
            for sig, previous in self._previous.items():
                signal.signal(sig, previous)
            self._previous = {}


@contextmanager
def blocked_for_children() -> Iterator[None]:
    """While a child process is started: :data:`SIGNALS` are blocked, so the child inherits
    them blocked (a spawned child keeps its mask through exec) and drops what reached it
    before it handles stop requests (:func:`experiments.parallel.worker.child_main`); a stop request
    reaches it once it said it is ready. This process keeps its handler: a request that comes
    meanwhile stays pending and is delivered on unblocking, never lost. (Setting SIG_IGN here
    instead would discard a request already pending: POSIX drops a pending signal whose action
    becomes SIG_IGN.) A spawned child needs multiprocessing's resource tracker, which is started
    before the block: its start unblocks SIGINT and SIGTERM."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    resource_tracker.ensure_running()  # first: starting it unblocks SIGINT and SIGTERM
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
