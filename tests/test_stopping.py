"""Stop requests to `lsf reproduce` while it starts a worker: none is lost in the parent, and
the worker starts with them held back (blocked), to drop what came before it is ready.

A request that arrives just as the parent begins to start a worker was lost once: the parent
blocked the signals and then set SIG_IGN, and POSIX discards a pending signal whose action
becomes SIG_IGN (seen as a SIGTERM to `lsf reproduce` that was never counted)."""

from __future__ import annotations

import multiprocessing
import signal
import threading
import time
from collections.abc import Callable
from multiprocessing import resource_tracker

from experiments.parallel.stopping import SIGNALS, StopSignals, blocked_for_children


def _settle(done: Callable[[], bool], timeout: float = 2.0) -> bool:
    """Until ``done()`` (Python runs a signal's handler at its next look, not at delivery)."""
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        time.sleep(0.001)
    return done()


def _to_main_thread(sig: int) -> None:
    """``sig`` to this process's main thread (kill(2) to the process could be taken by another
    thread that does not block it, as pytest's process may have)."""
    signal.pthread_kill(threading.main_thread().ident or 0, sig)


def test_a_request_pending_as_a_worker_starts_is_counted_after() -> None:
    """The lost case: the signal arrives after the block began, before the start was set up
    (here: pending on entry). It is delivered to the handler when the start is over."""
    resource_tracker.ensure_running()  # as a worker's start does: it unblocks SIGTERM
    stop = StopSignals()
    with stop.installed():
        before = signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGTERM])
        try:
            _to_main_thread(signal.SIGTERM)
            with blocked_for_children():
                assert stop.count == 0  # held back while the worker starts
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, before)
        assert _settle(lambda: stop.count == 1)
    assert stop.name == "SIGTERM"


def test_requests_while_a_worker_starts_are_counted_once_each_after() -> None:
    stop = StopSignals()
    with stop.installed():
        with blocked_for_children():
            _to_main_thread(signal.SIGHUP)
            time.sleep(0.01)
            assert stop.count == 0
        assert _settle(lambda: stop.count == 1)
    assert stop.name == "SIGHUP"


def _report(conn: multiprocessing.connection.Connection) -> None:
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    conn.send(([int(s) for s in blocked],
               [signal.getsignal(s) == signal.SIG_IGN for s in SIGNALS]))
    conn.close()


def test_a_worker_spawned_meanwhile_starts_with_the_requests_blocked() -> None:
    """So that it can drop a request sent to it before it is ready (the parent forwards its
    own once the worker says it is ready); and this process's mask is restored after."""
    ctx = multiprocessing.get_context("spawn")
    mine, theirs = ctx.Pipe(duplex=False)
    before = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    ignored_here = [signal.getsignal(s) == signal.SIG_IGN for s in SIGNALS]
    with blocked_for_children():
        proc = ctx.Process(target=_report, args=(theirs,))
        proc.start()
    theirs.close()
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == before
    blocked, ignored = mine.recv()
    proc.join(60)
    assert proc.exitcode == 0
    assert {int(s) for s in SIGNALS} <= set(blocked)
    assert ignored == ignored_here  # blocked, not ignored: no SIG_IGN set for the start
