"""Many runs at once: one seed per process on this machine, or one Ray task per seed on a cluster.

:func:`run_many` runs seeds of one preset into ``out_dir/<task>-s<seed>.h5`` through
:func:`experiments.run.runner.run`: one spawned process per run, ``jobs`` at a time
(:mod:`experiments.parallel.pool`), or Ray tasks of one CPU each
(:mod:`experiments.parallel.ray_runs`). Runs
resume: a finished run file is skipped, one with a checkpoint continues from it. Each run writes
its per-episode lines to ``out_dir/<task>-s<seed>.log``; the caller gets one line per finished
run and a periodic status read from the run files' rows
(:func:`experiments.parallel.jobs.run_progress`).

SIGTERM, SIGINT or SIGHUP to this process stop every run after its episode in progress,
checkpointed; a second one stops them at once (:mod:`experiments.parallel.stopping`);
RunsInterrupted then carries the first signal. The maze success count is in
:mod:`experiments.analysis.goal_touched`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from experiments.analysis.goal_touched import LAST_MAZE, MazeSuccess, maze_success, success_count
from experiments.parallel.jobs import (
    Job,
    JobResult,
    RunStopped,
    WorkerError,
    check_same_run,
    hms,
    is_finished,
    run_path,
    run_progress,
)
from experiments.parallel.pool import run_pool
from experiments.parallel.ray_runs import RayUnavailable, ray_connect, ray_module, run_ray
from experiments.parallel.stopping import StopSignals
from experiments.run.runfile import RecordError
from lsf import arithmetic

__all__ = ["LAST_MAZE", "MazeSuccess", "RayUnavailable", "RunsFailed", "RunsInterrupted",
           "maze_success", "run_many", "success_count"]

Echo = Callable[[str], None]
STATUS_EVERY = 300.0  # seconds between two status lines


class RunsFailed(RuntimeError):
    """Some runs raised or their worker died; the others finished. Rerunning resumes them."""


class RunsInterrupted(RunsFailed):
    """The runs stopped on a signal (``signum``), checkpointed. Rerunning resumes them."""

    def __init__(self, message: str, signum: int = 2) -> None:
        super().__init__(message)
        self.signum = signum


class _Tracker:
    """The caller's view: a line per finished or failed run, a status line now and then."""

    def __init__(self, jobs: Sequence[Job], skipped: int, echo: Echo, status_every: float):
        self.jobs = {job.seed: job for job in jobs}
        self.totals = {job.seed: job.config().episodes for job in jobs}
        self.pending = set(self.jobs)
        self.running: set[int] = set()
        self.total = len(jobs) + skipped
        self.done = skipped
        self.failures: list[str] = []
        self.stopped: list[str] = []
        self.echo = echo
        self.status_every = status_every
        self.t0 = time.time()
        self.last_status = time.monotonic()

    def started(self, seed: int) -> None:
        self.running.add(seed)

    def not_started(self, seeds: Sequence[int]) -> None:
        for seed in seeds:
            self.pending.discard(seed)
            self.stopped.append(f"s{seed}")
        self.echo(f"not started: {', '.join(f's{s}' for s in seeds)}")

    def finished(self, seed: int, result: Callable[[], JobResult]) -> None:
        self.pending.discard(seed)
        self.running.discard(seed)
        job = self.jobs[seed]
        try:
            res = result()
        except Exception as e:  # the run's error, or its worker's death
            first = (str(e).strip().splitlines() or [""])[0]
            if isinstance(e, RunStopped):
                self.stopped.append(f"s{seed}")
                self.echo(f"s{seed} stopped: {first}")
                return
            if not isinstance(e, WorkerError):
                first = f"{type(e).__name__}: {first}"
            msg = f"s{seed} failed: {first} (see {job.log})"
            self.failures.append(msg)
            self.echo(msg)
            return
        self.done += 1
        try:
            goal = maze_success(Path(res.path)).describe()
        except (RecordError, OSError) as e:
            goal = f"unreadable ({e})"
        where = f"resumed at episode {res.start}, " if res.start else ""
        self.echo(f"s{seed} done ({self.done}/{self.total}): {res.episodes} episodes, {where}"
                  f"{hms(res.wall_s)} on {res.host}; {goal}: {res.path}")

    def status_line(self) -> str:
        running = []
        for seed in sorted(self.running):
            at = run_progress(Path(self.jobs[seed].path), self.totals[seed])
            running.append(f"s{seed} {at or 'starting'}")
        waiting = len(self.pending - self.running)
        return (f"[{hms(time.time() - self.t0)}] {self.done}/{self.total} runs done; "
                f"running: {', '.join(running) or 'none yet'}; waiting: {waiting}")

    def maybe_status(self) -> None:
        if time.monotonic() - self.last_status < self.status_every or not self.pending:
            return
        self.last_status = time.monotonic()
        self.echo(self.status_line())


def _check_arguments(seeds: list[int], jobs: int | None, checkpoint_every: int) -> None:
    if not seeds:
        raise ValueError("no seeds given")
    if any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in seeds):
        raise ValueError(f"seeds {seeds} must be non-negative integers")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds {seeds} repeat a seed")
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs={jobs} must be at least 1")
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every={checkpoint_every} must be at least 1")
    if arithmetic.state().bad_switch:
        raise ValueError(arithmetic.state().why)


def run_many(
    seeds: Sequence[int],
    out_dir: Path,
    preset_name: str = "paper",
    task: str = "maze",
    jobs: int | None = None,
    ray_address: str | None = None,
    step_function: str = "step",
    episodes: int | None = None,
    resume: bool = True,
    *,
    checkpoint_every: int = 10,
    command: str | None = None,
    echo: Echo = print,
    status_every: float = STATUS_EVERY,
) -> list[Path]:
    """Run ``seeds`` into ``out_dir/<task>-s<seed>.h5``, ``jobs`` at a time (default: one per
    core) or as Ray tasks on ``ray_address``; the run files' paths, in the order of ``seeds``.

    ``resume``: finished runs are skipped and checkpointed ones continue (without it, an
    existing run file is an error). Raises ValueError on bad arguments (before any run starts),
    RayUnavailable, RunsInterrupted after a stop signal, and RunsFailed once every other run is
    done if some failed."""
    from experiments.run.runner import RunExists

    seeds = list(seeds)
    _check_arguments(seeds, jobs, checkpoint_every)
    out_dir = Path(out_dir).resolve()
    cmd = command or (f"run_many(seeds={seeds}, preset={preset_name!r}, task={task!r}, "
                      f"step_function={step_function!r}, episodes={episodes})")
    all_jobs = [Job(s, str(run_path(out_dir, task, s)), preset_name, task, episodes,
                    step_function, checkpoint_every, cmd) for s in seeds]
    todo: list[Job] = []
    for job in all_jobs:
        config = job.config()  # ValueError on a bad preset, task, step function or episodes
        path = Path(job.path)
        if path.exists() and not resume:
            raise RunExists(f"{path} exists: resume it, or give another output directory")
        check_same_run(path, config)
        if is_finished(path, config):
            echo(f"s{job.seed}: finished already ({config.episodes} episodes): {path}")
        else:
            todo.append(job)
    n_eps = all_jobs[0].config().episodes
    workers = min(jobs or os.cpu_count() or 1, max(len(todo), 1))
    connected = False
    if ray_address is not None and todo:
        connected = ray_connect(ray_address, jobs)  # RayUnavailable: before anything is written
        cpus = int(ray_module().cluster_resources().get("CPU", 0))
        where = f"Ray ({ray_address}: {cpus} CPUs), one CPU per run"
    else:
        where = f"Ray ({ray_address})" if ray_address is not None else f"{workers} processes"
    stop = StopSignals()
    try:
        echo(f"{len(seeds)} runs of {task} (preset {preset_name}, {step_function}, {n_eps} "
             f"episodes each): {len(seeds) - len(todo)} finished, {len(todo)} to run on {where}; "
             f"per-episode lines in {out_dir}/{task}-s<seed>.log")
        if notice := arithmetic.notice_once():  # the runs get this process's arithmetic
            echo(notice)
        tracker = _Tracker(todo, len(seeds) - len(todo), echo, status_every)
        if todo:
            out_dir.mkdir(parents=True, exist_ok=True)
            with stop.installed():
                if ray_address is not None:
                    run_ray(todo, tracker, stop)
                else:
                    run_pool(todo, workers, tracker, stop)
    finally:
        if connected:
            ray_module().shutdown()
    how = f"on {stop.name}" if stop.count else "on request"
    stopped = (f"{', '.join(tracker.stopped)} stopped {how}, checkpointed"
               if tracker.stopped else "")
    if tracker.failures:
        raise RunsFailed(f"{len(tracker.failures)} of {len(seeds)} runs failed: "
                         + "; ".join(tracker.failures + [stopped] * bool(stopped))
                         + "; rerun to resume them")
    if stopped or stop.count:
        raise RunsInterrupted(f"{stopped or 'stopped ' + how}; rerun to resume them",
                              stop.first or 2)
    return [Path(job.path) for job in all_jobs]
