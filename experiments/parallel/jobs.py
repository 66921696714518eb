"""One seed's run as a job of `lsf reproduce`: its plain description, its files, and what its run
file says about it (finished, the same run, how far it is).

Run files are read without HDF5's file lock (:func:`experiments.run.runfile.open_run`), so a file
that a worker is writing can be read at any moment; a read that meets a half-written row is
retried at the next look, never an error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from experiments.config import PhysicsConfig, RunConfig, preset
from experiments.run.runfile import SCHEMAS_READ, RecordError, read_table

ETA_WINDOW = 20  # episodes whose mean wall time gives a run's ETA


class WorkerError(RuntimeError):
    """A run's error, as one picklable line (its traceback is in the run's log)."""


class RunStopped(WorkerError):
    """A run stopped on request after checkpointing (the runner's Interrupted), or before it
    started."""


@dataclass(frozen=True)
class Job:
    """One seed's run, in plain values (pickled to a worker process or a Ray task)."""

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

    @property
    def key(self) -> Any:
        """What the pool's tracker (experiments.parallel.pool.Tracker) is told of this job: its
        seed; a job type whose seeds may repeat in one pool gives its own key."""
        return self.seed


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
def episode_rows(path: Path) -> tuple[dict[str, Any], int] | None:
    """(saved config, episodes done) of a readable run file, else None (missing or damaged)."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            if f.attrs.get("schema") not in SCHEMAS_READ or "episodes" not in f:
                return None
            return json.loads(f.attrs["config"]), int(f["episodes"].shape[0])
    except (OSError, ValueError, KeyError):
        return None


def checkpoint_done(path: Path) -> int:
    """Episodes done at the run's newest readable checkpoint (0 without one)."""
    from experiments.run import checkpoint

    try:
        return checkpoint.read_meta(path)[0]
    except (FileNotFoundError, checkpoint.CheckpointError):
        return 0


def is_finished(path: Path, config: RunConfig) -> bool:
    """Whether ``path`` holds ``config``'s run with all its episodes done."""
    from experiments.run.runner import same_run

    saved = episode_rows(path)
    if saved is None or not same_run(saved[0], config):
        return False
    return saved[0].get("episodes") == config.episodes and saved[1] == config.episodes


def check_same_run(path: Path, config: RunConfig) -> None:
    """A readable run file in the way must be this run (only ``episodes`` may differ)."""
    from experiments.run.runner import same_run

    saved = episode_rows(path)
    if saved is not None and not same_run(saved[0], config):
        raise ValueError(f"{path} holds a run made with other options (preset, step function, "
                         "task or seed): give another output directory or move it away")


def hms(seconds: float) -> str:
    s = round(max(seconds, 0.0))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def run_progress(path: Path, total: int) -> str | None:
    """"ep N/M (ETA h:m:s)" from the rows of a run file being written (the ETA: the mean wall
    time of its last episodes times the episodes left); None while it has no row (or none that
    can be read yet)."""
    try:
        rows = read_table(path)
    except (RecordError, OSError, KeyError, ValueError):
        return None
    if not len(rows):
        return None
    wall = np.asarray(rows["wall_s"][-ETA_WINDOW:], dtype=float)
    eta = float(wall.mean()) * max(total - len(rows), 0)
    return f"ep {len(rows)}/{total} (ETA {hms(eta)})"
