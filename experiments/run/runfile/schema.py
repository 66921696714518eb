"""The run file's schema: its tables' columns, and the provenance it records."""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

#: 2: the evaluations and subtasks tables; 3: the evaluations' starts; 4: episodes.chained
SCHEMA = "lsf-run/4"
#: schema 1 files read as if those tables were empty; schema 2 evaluations have no start (NaN);
#: episodes before schema 4 are not chained (False)
SCHEMAS_READ = ("lsf-run/1", "lsf-run/2", "lsf-run/3", SCHEMA)

EPISODE_DTYPE = np.dtype(
    [
        ("episode", "i8"),  # global episode index in the run, 0-based
        ("task", "S16"),
        ("task_episode", "i8"),  # n_T: the task's own episode index
        ("module", "i4"),
        ("ls", "S12"),
        ("dof", "S8"),  # the module's space pair, e.g. "3dof", "H"
        ("return", "f8"),  # Σ r over the episode
        ("R", "f8"),  # Σ r / T (paper §2.2)
        ("duration", "f8"),  # T [s]
        ("actions", "i8"),
        ("steps", "i8"),  # physics steps
        ("wall_s", "f8"),
        ("ode_s", "f8"),  # wall time inside the ODE world step
        ("displacement", "f8"),  # base displacement along the start heading [m]
        ("turn", "f8"),  # heading change [rad]
        ("diverged", "?"),
        ("chained", "?"),  # a chained episode of the mixed primitive schedule (docs/maze.md §11)
    ]
)

MODULE_DTYPE = np.dtype(
    [
        ("id", "i4"),
        ("task", "S16"),
        ("ls", "S12"),
        ("source", "i4"),  # −1: none
        ("u_space", "S8"),
        ("x_space", "S8"),
        ("created", "i8"),  # episode
        ("removed", "i8"),  # episode, −1 while in the pool
    ]
)

SELECTION_DTYPE = np.dtype(
    [
        ("event", "i8"),
        ("episode", "i8"),
        ("task", "S16"),
        ("module", "i4"),  # candidate id (new candidates get their id if selected, else −1)
        ("ls", "S12"),
        ("ucb", "f8"),
        ("probability", "f8"),
        ("chosen", "?"),
    ]
)

EVALUATION_DTYPE = np.dtype(
    [
        ("episode", "i8"),  # episodes of the sequence done before the evaluation
        ("index", "i4"),  # 0, 1, 2: the evaluation episodes at that point
        ("return", "f8"),
        ("goal", "?"),  # goal reached
        ("duration", "f8"),  # simulated time [s]
        ("actions", "i8"),  # maze-level actions
        ("end", "S12"),  # goal, time-out, flipped, motionless, diverged
        ("start_x", "f8"),  # the episode's start [m] (schema 3; NaN before: the fixed start)
        ("start_y", "f8"),
        ("start_heading", "f8"),  # ψ [rad]
    ]
)

SUBTASK_DTYPE = np.dtype(
    [
        ("episode", "i8"),  # the maze episode, or the chained episode (docs/maze.md §11)
        ("index", "i8"),  # executions (segments) counted within that episode
        ("task", "S16"),  # the subtask run
        ("module", "i4"),  # its behavior module
        ("ls", "S12"),
        ("duration", "f8"),  # [s]
        ("displacement", "f8"),  # along the heading at the subtask's start [m]
        ("turn", "f8"),  # heading change [rad]
        ("return", "f8"),  # the subtask's own return
        ("R", "f8"),
        ("actions", "i8"),  # its low-level actions
        ("learning", "?"),  # whether its module learned meanwhile
    ]
)

TABLES = {"episodes": EPISODE_DTYPE, "modules": MODULE_DTYPE, "selection": SELECTION_DTYPE,
          "evaluations": EVALUATION_DTYPE, "subtasks": SUBTASK_DTYPE}
REQUIRED_TABLES = ("episodes", "modules", "selection")  # in every schema


def conform(rows: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """``rows`` of an older schema in ``dtype``: columns matched by name; a column they lack
    reads NaN if it is a float (not recorded), else zero (a bool: False)."""
    rows = np.asarray(rows)
    if rows.dtype == dtype:
        return rows
    out = np.zeros(len(rows), dtype=dtype)
    have = set(rows.dtype.names or ())
    for name in dtype.names or ():
        if name in have:
            out[name] = rows[name]
        elif dtype[name].kind == "f":
            out[name] = np.nan
    return out

def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("numpy", "scipy", "h5py", "click", "matplotlib", "lsf"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "absent"
    try:
        out["pyode"] = metadata.version("Py3ODE")
    except metadata.PackageNotFoundError:
        out["pyode"] = "unknown"
    return out


def git_commit(cwd: Path | None = None) -> str:
    try:
        res = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=cwd or Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = res.stdout.strip()
    return commit if res.returncode == 0 and commit else "unknown"


#: How the writer opens a run file: HDF5's in-memory driver, written through to the file at every
#: flush (once per episode). A failed write (disk full) then fails in that flush, where the
#: runner handles it, and never inside HDF5's bookkeeping while Python frees an object.
WRITER: dict[str, Any] = {"driver": "core", "backing_store": True}
