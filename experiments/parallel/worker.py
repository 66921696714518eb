"""The body of one run of `lsf reproduce`: in a worker process of :mod:`experiments.parallel.pool`,
or in a Ray task (:mod:`experiments.parallel.ray_runs`).

A worker process belongs to its parent (the process of `lsf reproduce`):

- it leaves the terminal's process group (``setpgrp``): a terminal's Ctrl-C reaches the parent
  alone, which forwards one SIGINT per worker, so a worker never counts one Ctrl-C twice;
- SIGINT, SIGTERM and SIGHUP that arrive before the runner took SIGINT over (during start-up)
  are kept and handed on to the runner after its first episode (or stop the run before it
  starts): the run then stops after its episode in progress, checkpointed, as on Ctrl-C;
- a thread watches the parent's pid: if the parent dies (SIGKILL included), the worker stops
  as on SIGINT and exits; after :data:`ORPHAN_DEADLINE` seconds it exits regardless.
  (``PR_SET_PDEATHSIG`` would follow the thread that started the worker, not the process.)
"""

from __future__ import annotations

import os

from lsf import arithmetic

# Before numpy loads in a spawned worker: one BLAS thread and the pinned arithmetic
# (lsf/arithmetic.py); BLAS_ENV is what the pool's workers and Ray's tasks start with.
arithmetic.set_up()
BLAS_ENV = arithmetic.worker_env()

import signal  # noqa: E402
import socket  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from multiprocessing.connection import Connection  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from experiments.parallel.jobs import (  # noqa: E402
    Job,
    JobResult,
    RunStopped,
    WorkerError,
    checkpoint_done,
    episode_rows,
)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
WATCH_EVERY = 0.5  # [s] between two looks at the parent's pid
ORPHAN_DEADLINE = 600.0  # [s] an orphaned worker's episode may take before it is cut short


@dataclass
class EarlyStop:
    """A worker's handler of SIGINT/SIGTERM/SIGHUP while the runner's own is not installed:
    counts the request, never raises."""

    count: int = 0

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1

    def install(self) -> None:
        for sig in STOP_SIGNALS:
            signal.signal(sig, self)

    def hand_on(self) -> None:
        """Give a request that came before the runner's handler to it (now installed)."""
        if self.count:
            self.count = 0
            os.kill(os.getpid(), signal.SIGINT)


def run_seed(job: Job, early: EarlyStop | None = None) -> JobResult:
    """Run (or resume) one seed's run; its episode lines go to ``job.log``. Raises RunStopped
    (stopped on request, checkpointed) or WorkerError (the run's error, one line)."""
    os.environ.update(BLAS_ENV)
    from experiments.run.runner import AlreadyComplete, Progress, run

    path = Path(job.path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = job.config()
    start = checkpoint_done(path)
    host = socket.gethostname()
    t0 = time.perf_counter()
    with open(job.log, "a", buffering=1) as log:
        how = f"resuming from episode {start}" if start else "from the start"
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} seed {job.seed} on {host} "
                  f"(pid {os.getpid()}): {config.episodes} episodes, {how}\n")
        def write(line: str) -> None:
            log.write(line + "\n")

        progress = Progress(config.episodes, start_episode=start, write=write)

        def after_episode(ep: int, row: dict[str, Any]) -> None:
            progress(ep, row)
            if early is not None:
                early.hand_on()

        try:
            if early is not None and early.count:
                raise RunStopped("stopped before it started")
            run(config, path, resume=True, checkpoint_every=job.checkpoint_every,
                command=job.command, progress=after_episode,
                notify=lambda note: write(f"# {note}"))  # e.g. a resume on other arithmetic
        except AlreadyComplete as e:  # a complete copy without its checkpoint: as it is
            write(f"# {e}")
        except RunStopped:
            log.write("# stopped before it started\n")
            raise
        except BaseException as e:
            # Re-raised as a plain one-line error: every exception must cross a process
            # boundary (pickled to the parent or Ray's driver), not all of them can.
            stopped = isinstance(e, KeyboardInterrupt) or type(e).__name__ == "Interrupted"
            first = (str(e).strip().splitlines() or [""])[0]
            log.write(f"# stopped: {first}\n" if stopped else traceback.format_exc())
            done, total = getattr(e, "episodes_done", None), getattr(e, "total", None)
            if stopped and done is not None:  # the runner's Interrupted
                raise RunStopped(f"after episode {done}/{total}, checkpointed") from None
            raise (RunStopped if stopped else WorkerError)(
                f"{type(e).__name__}: {first}" if first else type(e).__name__) from None
        wall = time.perf_counter() - t0
        log.write(f"# finished in {wall:.0f} s\n")
    saved = episode_rows(path)
    return JobResult(job.seed, job.path, saved[1] if saved else 0, start, wall, host)


def watch_parent(parent_pid: int, every: float = WATCH_EVERY,
                 deadline: float = ORPHAN_DEADLINE) -> threading.Thread:
    """A daemon thread: once this process's parent is gone, ask the run to stop (SIGINT to
    this process: the episode in progress finishes and is checkpointed), and exit it after
    ``deadline`` seconds if the run has not stopped by then."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(every)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(deadline)
        os._exit(1)

    thread = threading.Thread(target=watch, name="lsf-parent-watch", daemon=True)
    thread.start()
    return thread


def child_main(job: Job, conn: Connection, parent_pid: int) -> None:
    """A worker process of :mod:`experiments.parallel.pool`: one run. Sends ("ready", pid) on
    ``conn`` once it handles stop requests, then the outcome: ("done", JobResult), ("stopped", line)
    or ("failed", line)."""
    os.setpgrp()
    log = os.open(job.log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(log, 1)  # what the runner prints (its notes on signals) and any crash's last
    os.dup2(log, 2)  # words go to the run's log, not to the terminal of `lsf reproduce`
    os.close(log)
    for sig in STOP_SIGNALS:  # the parent started this process with them blocked: drop
        signal.signal(sig, signal.SIG_IGN)  # what came while it started (SIG_IGN discards a
    early = EarlyStop()  # pending signal); the parent forwards its own requests once ready
    early.install()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    if os.getppid() != parent_pid:  # the parent died while this process started
        os._exit(1)
    watch_parent(parent_pid)
    conn.send(("ready", os.getpid()))  # from now on, a stop request is seen
    try:
        outcome: tuple[str, Any] = ("done", run_seed(job, early))
    except RunStopped as e:
        outcome = ("stopped", str(e))
    except WorkerError as e:
        outcome = ("failed", str(e))
    if os.getppid() != parent_pid:
        os._exit(0)  # orphaned: the checkpoint is written, nobody reads the outcome
    try:
        conn.send(outcome)
    finally:
        conn.close()
