"""Many runs at once: one seed per process on this machine, or one Ray task per seed on a cluster.

:func:`run_many` runs seeds of one preset into ``out_dir/<task>-s<seed>.h5`` through
:func:`experiments.runner.run`, each in its own process: a pool of ``jobs`` processes (default:
every core), started with 'spawn' so that no worker inherits ODE state from a parent that has
simulated, one process per run; or, with ``ray_address``, Ray remote tasks of one CPU each that
call the same function and write the same files (the output directory must then be on a file
system every node sees, at the same path). Runs resume: a finished run file is skipped, one with
a checkpoint continues from it. Each worker writes its per-episode lines to
``out_dir/<task>-s<seed>.log``; the caller gets one line per finished run and a periodic status.

:func:`success_count` counts the runs whose robot reached the maze's goal in at least one of the
last maze episodes.
"""

from __future__ import annotations

import os

# One BLAS thread per process (see lsf_cli/__init__.py), before numpy loads in a spawned worker.
BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
for _var, _value in BLAS_ENV.items():
    os.environ.setdefault(_var, _value)

import json  # noqa: E402
import logging  # noqa: E402
import multiprocessing  # noqa: E402
import re  # noqa: E402
import socket  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from collections.abc import Callable, Iterator, Sequence  # noqa: E402
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait  # noqa: E402
from concurrent.futures.process import BrokenProcessPool  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from experiments.config import PhysicsConfig, RunConfig, preset  # noqa: E402
from experiments.record import SCHEMA, RecordError  # noqa: E402

Echo = Callable[[str], None]

STATUS_EVERY = 300.0  # seconds between two status lines
#: Object store of a Ray cluster started here (``ray_address="local"``): the tasks pass only
#: small results (the run files go to disk), so far below Ray's default of 30% of the memory.
LOCAL_OBJECT_STORE = 100 * 1024**2
CONNECT_TIMEOUT = 5.0  # seconds to reach a Ray head given as HOST:PORT
LAST_MAZE = 50  # success: the goal reached in one of the last 50 maze episodes


class RunsFailed(RuntimeError):
    """Some runs raised or their worker died; the others finished. Rerunning resumes them."""


class RunsInterrupted(RunsFailed):
    """Some runs stopped on Ctrl-C, checkpointed. Rerunning resumes them."""


class WorkerError(RuntimeError):
    """A run's error, as one picklable line (its traceback is in the run's log)."""


class RunStopped(WorkerError):
    """A run stopped on SIGINT after checkpointing (the runner's Interrupted)."""


class RayUnavailable(RuntimeError):
    """Ray is not installed, or the cluster cannot be reached: one line saying which."""


@dataclass(frozen=True)
class Job:
    """One seed's run, in plain values (pickled to a pool process or a Ray task)."""

    seed: int
    path: str  # absolute
    preset_name: str
    task: str
    episodes: int | None
    step_function: str
    checkpoint_every: int
    command: str

    def config(self) -> RunConfig:
        return preset(self.preset_name, task=self.task, episodes=self.episodes, seed=self.seed,
                      physics=PhysicsConfig(step_function=self.step_function))

    @property
    def log(self) -> Path:
        return log_path(Path(self.path))


@dataclass(frozen=True)
class JobResult:
    seed: int
    path: str
    episodes: int  # rows in the run file's episodes table
    start: int  # the episode it started (resumed) from
    wall_s: float
    host: str


def run_path(out_dir: Path, task: str, seed: int) -> Path:
    return Path(out_dir) / f"{task}-s{seed}.h5"


def log_path(run_file: Path) -> Path:
    return Path(run_file).with_suffix(".log")


# ----------------------------------------------------------------------------- run files
def _episode_rows(path: Path) -> tuple[dict[str, Any], int] | None:
    """(saved config, episodes done) of a readable run file, else None (missing or damaged).

    Read without HDF5's file lock, so that a file some other process writes is no error."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            if f.attrs.get("schema") != SCHEMA or "episodes" not in f:
                return None
            return json.loads(f.attrs["config"]), int(f["episodes"].shape[0])
    except (OSError, ValueError, KeyError):
        return None


def _checkpoint_done(path: Path) -> int:
    """Episodes done at the run's checkpoint (0 without one)."""
    ckpt = path.with_name(path.name + ".ckpt")
    try:
        with h5py.File(ckpt, "r", locking=False) as f:
            return int(f.attrs["episodes_done"])
    except (OSError, KeyError, ValueError):
        return 0


def is_finished(path: Path, config: RunConfig) -> bool:
    """Whether ``path`` holds ``config``'s run with all its episodes done."""
    from experiments.runner import same_run

    saved = _episode_rows(path)
    if saved is None or not same_run(saved[0], config):
        return False
    return saved[0].get("episodes") == config.episodes and saved[1] == config.episodes


def _check_same_run(path: Path, config: RunConfig) -> None:
    """A readable run file in the way must be this run (only ``episodes`` may differ)."""
    from experiments.runner import same_run

    saved = _episode_rows(path)
    if saved is not None and not same_run(saved[0], config):
        raise ValueError(f"{path} holds a run made with other options (preset, step function, "
                         "task or seed): give another output directory or move it away")


# ----------------------------------------------------------------------------- one worker
def _set_blas_env() -> None:
    os.environ.update(BLAS_ENV)


def run_seed(job: Job) -> JobResult:
    """Run (or resume) one seed's run; the body of a pool process and of a Ray task."""
    _set_blas_env()
    from experiments.runner import Progress, run

    path = Path(job.path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = job.config()
    start = _checkpoint_done(path)
    host = socket.gethostname()
    t0 = time.perf_counter()
    with open(job.log, "a", buffering=1) as log:
        how = f"resuming from episode {start}" if start else "from the start"
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} seed {job.seed} on {host} "
                  f"(pid {os.getpid()}): {config.episodes} episodes, {how}\n")
        try:
            run(config, path, resume=True, checkpoint_every=job.checkpoint_every,
                command=job.command, progress=Progress(
                    config.episodes, start_episode=start, write=lambda s: log.write(s + "\n")))
        except BaseException as e:
            # Re-raised as a plain one-line error: every exception must cross a process
            # boundary (pickled to the pool's parent or Ray's driver), not all of them can.
            log.write(traceback.format_exc())
            stopped = isinstance(e, KeyboardInterrupt) or type(e).__name__ == "Interrupted"
            first = (str(e).strip().splitlines() or [""])[0]
            raise (RunStopped if stopped else WorkerError)(
                f"{type(e).__name__}: {first}" if first else type(e).__name__) from None
        wall = time.perf_counter() - t0
        log.write(f"# finished in {wall:.0f} s\n")
    saved = _episode_rows(path)
    return JobResult(job.seed, job.path, saved[1] if saved else 0, start, wall, host)


# ----------------------------------------------------------------------------- progress
_EPISODE_LINE = re.compile(r"^ep (\d+)/(\d+) .* ETA (\S+)$")


def log_progress(log: Path) -> str | None:
    """"ep N/M (ETA h:m:s)" from the last episode line of a worker's log, if any."""
    try:
        with open(log, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        m = _EPISODE_LINE.match(line)
        if m:
            return f"ep {m[1]}/{m[2]} (ETA {m[3]})"
    return None


def hms(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class _Tracker:
    """The caller's view: a line per finished or failed run, a status line now and then."""

    def __init__(self, jobs: Sequence[Job], skipped: int, echo: Echo, status_every: float):
        self.jobs = {job.seed: job for job in jobs}
        self.pending = set(self.jobs)
        self.total = len(jobs) + skipped
        self.done = skipped
        self.failures: list[str] = []
        self.stopped: list[str] = []
        self.echo = echo
        self.status_every = status_every
        self.t0 = time.time()
        self.last_status = time.monotonic()

    def finished(self, seed: int, result: Callable[[], JobResult]) -> None:
        self.pending.discard(seed)
        job = self.jobs[seed]
        try:
            res = result()
        except Exception as e:  # the run's error, or its worker's death
            first = (str(e).strip().splitlines() or [""])[0]
            if isinstance(e, RunStopped):
                self.stopped.append(f"s{seed}")
                self.echo(f"s{seed} stopped: {first}")
                return
            if isinstance(e, BrokenProcessPool):
                first = "a worker process died (crashed or killed), which stops the pool"
            elif not isinstance(e, WorkerError):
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

    def maybe_status(self) -> None:
        if time.monotonic() - self.last_status < self.status_every or not self.pending:
            return
        self.last_status = time.monotonic()
        running, waiting = [], 0
        for seed in sorted(self.pending):
            log = self.jobs[seed].log
            try:
                started = log.stat().st_mtime >= self.t0 - 1
            except OSError:
                started = False
            if started:
                running.append(f"s{seed} {log_progress(log) or 'starting'}")
            else:
                waiting += 1
        self.echo(f"[{hms(time.time() - self.t0)}] {self.done}/{self.total} runs done; "
                  f"running: {', '.join(running) or 'none yet'}; waiting: {waiting}")


@contextmanager
def _blas_env() -> Iterator[None]:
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


# ----------------------------------------------------------------------------- back ends
def _run_pool(jobs: Sequence[Job], workers: int, tracker: _Tracker) -> None:
    """A pool of ``workers`` spawned processes, a fresh one per run; at most ``workers`` runs
    are handed to it at a time, so that every run handed over is running.

    Ctrl-C reaches the workers too (one process group): each running run finishes its episode,
    checkpoints and stops (the runner's SIGINT handling), runs not started are not started, and
    this waits for the running ones; a second Ctrl-C stops them at once (a rerun resumes from
    their last checkpoint)."""
    ctx = multiprocessing.get_context("spawn")
    queue = list(jobs)
    running: dict[Future[JobResult], int] = {}
    with _blas_env():
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, max_tasks_per_child=1)
        try:
            try:
                while queue or running:
                    while queue and len(running) < workers:
                        job = queue.pop(0)
                        running[pool.submit(run_seed, job)] = job.seed
                    done, _ = wait(running, timeout=min(tracker.status_every, 60.0),
                                   return_when=FIRST_COMPLETED)
                    for fut in done:
                        tracker.finished(running.pop(fut), fut.result)
                    tracker.maybe_status()
            except KeyboardInterrupt:
                tracker.echo("Ctrl-C: the running runs stop after their episode in progress, "
                             "checkpointed (Ctrl-C again: at once)")
                for fut in wait(running).done:
                    tracker.finished(running.pop(fut), fut.result)
                raise
        except BaseException:
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


def _ray_module() -> Any:
    try:
        import ray
    except ImportError:
        raise RayUnavailable("Ray is not installed: pip install '.[ray]' (or the ray pinned in "
                             "requirements.txt)") from None
    return ray


def _check_reachable(address: str) -> None:
    """A HOST:PORT head must answer on TCP (else ray.init retries for minutes)."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayUnavailable(f"Ray address {address!r}: give auto, local or HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as e:
        raise RayUnavailable(f"no Ray cluster at {address} ({e.strerror or e}): start one with "
                             "`ray start --head` there, or check the address") from None


def ray_connect(address: str, num_cpus: int | None = None) -> bool:
    """Connect to Ray (``auto``, ``HOST:PORT``) or start a local cluster (``local``, with
    ``num_cpus``); True if this call connected (the caller then shuts it down)."""
    ray = _ray_module()
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address == "local":
        kw.update(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                  object_store_memory=LOCAL_OBJECT_STORE)
    elif address != "auto":
        _check_reachable(address)
    try:
        ray.init(address=address, **kw)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
        if address == "auto" and isinstance(e, ConnectionError):
            raise RayUnavailable("no running Ray cluster found (--ray auto): start one with "
                                 "`ray start --head`, or give its HOST:PORT") from None
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise RayUnavailable(f"cannot use Ray at {address}: {first}") from None
    return True


def _run_ray(jobs: Sequence[Job], tracker: _Tracker) -> None:
    """One Ray task of one CPU per run (Ray connected), calling :func:`run_seed` as a pool
    process does. Ctrl-C cancels the tasks (a rerun resumes from their last checkpoint)."""
    ray = _ray_module()
    task = ray.remote(num_cpus=1, runtime_env={"env_vars": BLAS_ENV})(run_seed)
    refs = {task.remote(job): job.seed for job in jobs}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1,
                                     timeout=min(tracker.status_every, 60.0))
            for ref in done:
                tracker.finished(refs[ref], lambda ref=ref: _ray_result(ray, ref))
            tracker.maybe_status()
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def _ray_result(ray: Any, ref: Any) -> JobResult:
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:
        cause = e.cause if isinstance(getattr(e, "cause", None), BaseException) else e
        raise cause from None


# ----------------------------------------------------------------------------- many runs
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
    RayUnavailable, and RunsFailed once every other run is done if some failed."""
    from experiments.runner import RunExists

    seeds = list(seeds)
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
        _check_same_run(path, config)
        if is_finished(path, config):
            echo(f"s{job.seed}: finished already ({config.episodes} episodes): {path}")
        else:
            todo.append(job)
    n_eps = all_jobs[0].config().episodes
    workers = min(jobs or os.cpu_count() or 1, max(len(todo), 1))
    connected = False
    if ray_address is not None and todo:
        connected = ray_connect(ray_address, jobs)  # RayUnavailable: before anything is written
        cpus = int(_ray_module().cluster_resources().get("CPU", 0))
        where = f"Ray ({ray_address}: {cpus} CPUs), one CPU per run"
    else:
        where = f"Ray ({ray_address})" if ray_address is not None else f"{workers} processes"
    try:
        echo(f"{len(seeds)} runs of {task} (preset {preset_name}, {step_function}, {n_eps} "
             f"episodes each): {len(seeds) - len(todo)} finished, {len(todo)} to run on {where}; "
             f"per-episode lines in {out_dir}/{task}-s<seed>.log")
        tracker = _Tracker(todo, len(seeds) - len(todo), echo, status_every)
        if todo:
            out_dir.mkdir(parents=True, exist_ok=True)
            if ray_address is not None:
                _run_ray(todo, tracker)
            else:
                _run_pool(todo, workers, tracker)
    finally:
        if connected:
            _ray_module().shutdown()
    stopped = (f"{', '.join(tracker.stopped)} stopped on Ctrl-C, checkpointed"
               if tracker.stopped else "")
    if tracker.failures:
        raise RunsFailed(f"{len(tracker.failures)} of {len(seeds)} runs failed: "
                         + "; ".join(tracker.failures + [stopped] * bool(stopped))
                         + "; rerun to resume them")
    if stopped:
        raise RunsInterrupted(f"{stopped}; rerun to resume them")
    return [Path(job.path) for job in all_jobs]


# ----------------------------------------------------------------------------- success
@dataclass(frozen=True)
class MazeSuccess:
    """A run's last maze episodes: how many there were, and how many reached the goal."""

    path: Path
    maze_episodes: int  # in the whole run
    considered: int  # the last ones looked at (at most ``last``)
    goals: int  # among those, episodes whose return reached the goal reward

    @property
    def reached(self) -> bool:
        return self.goals > 0

    def describe(self) -> str:
        if not self.maze_episodes:
            return "no maze episodes yet"
        return f"goal in {self.goals} of the last {self.considered} maze episodes"


def maze_success(path: Path, last: int = LAST_MAZE) -> MazeSuccess:
    """The goal count of ``path``'s last ``last`` maze episodes (the maze's return is its goal
    reward, 10, at the goal and 0 otherwise)."""
    from experiments.plots import load_run

    if last < 1:
        raise ValueError(f"last={last} must be at least 1")
    run = load_run(Path(path))
    goal_reward = float(run.config.get("maze", {}).get("goal_reward", 10.0))
    returns = run.episodes["return"][run.tasks == "maze"]
    tail = returns[-last:]
    goals = int(np.count_nonzero(tail >= goal_reward))
    return MazeSuccess(Path(path), len(returns), len(tail), goals)


def success_count(paths: Sequence[Path], last: int = LAST_MAZE, echo: Echo | None = print) -> int:
    """How many runs reached the maze's goal in at least one of their last ``last`` maze
    episodes; one line per run to ``echo`` (None: quiet)."""
    count = 0
    for path in paths:
        s = maze_success(path, last)
        count += s.reached
        if echo is not None:
            echo(f"{path}: {'reached' if s.reached else 'not reached'} ({s.describe()})")
    return count
