"""Runs of `lsf reproduce` on this machine: one spawned process per run, ``workers`` at a time.

Each run gets a fresh process ('spawn': no ODE state inherited from a parent that simulated),
whose body is :func:`experiments.parallel.worker.child_main`. The processes belong to this one: a
stop request (:class:`experiments.parallel.stopping.StopSignals`) is forwarded to each as one SIGINT
(the run finishes its episode in progress, checkpoints and stops), a second one kills them
(SIGKILL); runs not started yet are not started; and whatever ends this loop (an error included), no
worker outlives it. A worker whose parent dies stops by itself (see experiments.parallel.worker).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any, Protocol

from experiments.parallel.jobs import Job, JobResult, RunStopped, WorkerError
from experiments.parallel.stopping import POLL, StopSignals, blocked_for_children
from experiments.parallel.worker import BLAS_ENV, child_main

EXIT_GRACE = 30.0  # [s] a worker may take to exit after reporting its outcome


class Tracker(Protocol):
    """What the pool tells its caller (experiments.parallel.batch's tracker), of each job by its
    ``Job.key`` (the seed, unless the job type says otherwise)."""

    def started(self, key: Any) -> None: ...
    def finished(self, key: Any, result: Any) -> None: ...
    def not_started(self, keys: Sequence[Any]) -> None: ...
    def maybe_status(self) -> None: ...
    def echo(self, line: str) -> None: ...


class WorkerDied(WorkerError):
    """A worker process ended without reporting its run's outcome (crashed or killed)."""


@dataclass
class _Child:
    job: Job
    proc: BaseProcess
    conn: Connection
    ready: bool = False
    asked: int = 0  # stop requests forwarded to it: 1 SIGINT, 2 SIGKILL
    outcome: tuple[str, Any] | None = None

    def signal(self, sig: int) -> None:
        try:
            os.kill(self.proc.pid or 0, sig)
        except ProcessLookupError:
            pass

    def receive(self) -> None:
        """Read what the worker sent (its readiness, its outcome), without blocking."""
        try:
            while self.outcome is None and self.conn.poll():
                message = self.conn.recv()
                if message[0] == "ready":
                    self.ready = True
                else:
                    self.outcome = message
        except (EOFError, OSError):
            pass

    def result(self, stopping: bool) -> JobResult:
        kind, value = self.outcome or ("died", None)
        if kind == "done":
            assert isinstance(value, JobResult)
            return value
        if kind == "stopped":
            raise RunStopped(value)
        if kind == "failed":
            raise WorkerError(value)
        if stopping:
            raise RunStopped("stopped at once; a rerun resumes it from its last checkpoint")
        code = self.proc.exitcode
        how = (f"killed by {signal.Signals(-code).name}" if code is not None and code < 0
               else f"exit code {code}")
        raise WorkerDied(f"its worker process died ({how})")


@contextmanager
def blas_env() -> Iterator[None]:
    """BLAS_ENV in this process's environment while it spawns workers, then as it was."""
    before = {k: os.environ.get(k) for k in BLAS_ENV}
    os.environ.update(BLAS_ENV)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _start(ctx: Any, job: Job) -> _Child:
    mine, theirs = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=child_main, args=(job, theirs, os.getpid()),
                       name=f"lsf-run-s{job.seed}", daemon=False)
    with blas_env(), blocked_for_children():
        proc.start()
    theirs.close()
    return _Child(job, proc, mine)


def _forward(children: list[_Child], stop: StopSignals) -> None:
    """The stop requests so far, to every worker that has not had them."""
    for child in children:
        if stop.count >= 2 and child.asked < 2:
            child.signal(signal.SIGKILL)
            child.asked = 2
        elif stop.count == 1 and child.ready and not child.asked:
            child.signal(signal.SIGINT)
            child.asked = 1


def run_pool(jobs: Sequence[Job], workers: int, tracker: Tracker, stop: StopSignals) -> None:
    """Run ``jobs``, at most ``workers`` at a time, until all are done or ``stop`` says."""
    ctx = multiprocessing.get_context("spawn")
    queue = list(jobs)
    children: list[_Child] = []
    announced = 0
    try:
        while queue or children:
            while queue and len(children) < workers and not stop.count:
                children.append(_start(ctx, queue.pop(0)))
                tracker.started(children[-1].job.key)
            line = stop.announce(announced)
            if line:
                tracker.echo(line)
                announced = stop.count
            if stop.count and queue:
                tracker.not_started([job.key for job in queue])
                queue.clear()
            _forward(children, stop)
            wait([c.conn for c in children] + [c.proc.sentinel for c in children], timeout=POLL)
            for child in list(children):
                child.receive()
                if child.outcome is None and child.proc.is_alive():
                    continue
                child.proc.join(EXIT_GRACE)
                if child.proc.is_alive():  # reported, then hung on its way out
                    child.signal(signal.SIGKILL)
                    child.proc.join()
                child.receive()
                children.remove(child)
                child.conn.close()
                tracker.finished(child.job.key,
                                 lambda c=child: c.result(stopping=stop.count > 0))
            tracker.maybe_status()
    finally:
        for child in children:  # only after an error in this loop: no worker outlives it
            child.signal(signal.SIGKILL)
            child.proc.join()
