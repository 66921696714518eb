"""One HDF5 file per run (design.md §4): attributes, and tables appended and flushed per episode.

- attributes: ``config`` (the fully resolved config, JSON), ``versions`` (JSON), ``git_commit``,
  ``command``, ``step_function``, ``schema``;
- ``episodes``: one row per episode (see EPISODE_DTYPE);
- ``modules``: one row per behavior module ever kept (removed episode −1 while alive);
- ``selection``: one row per (selection event, candidate module) with its UCB and probability;
- ``poses/ep<episode>`` (optional, Fig. 7): body poses (n, 18, 7) with attributes ``dt`` and
  ``walls`` (JSON top-view segments), by ``Recorder.add_poses``.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

SCHEMA = "lsf-run/1"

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

TABLES = {"episodes": EPISODE_DTYPE, "modules": MODULE_DTYPE, "selection": SELECTION_DTYPE}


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


def _row(dtype: np.dtype, values: Mapping[str, Any]) -> np.ndarray:
    row = np.zeros(1, dtype=dtype)
    for name in dtype.names:
        if name in values:
            v = values[name]
            row[name] = v.encode() if isinstance(v, str) else v
    unknown = set(values) - set(dtype.names)
    if unknown:
        raise KeyError(f"unknown columns {sorted(unknown)}")
    return row


class RecordError(ValueError):
    """A file that is not an lsf run, or is damaged."""


class Recorder:
    """Writes a run file; ``Recorder.create`` for a new run, ``Recorder.open`` to append."""

    def __init__(self, f: h5py.File) -> None:
        self.f = f

    @classmethod
    def create(cls, path: Path, config: Mapping[str, Any], command: str = "") -> Recorder:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(path, "w")
        f.attrs["schema"] = SCHEMA
        f.attrs["config"] = json.dumps(config, sort_keys=True)
        f.attrs["versions"] = json.dumps(versions(), sort_keys=True)
        f.attrs["git_commit"] = git_commit()
        f.attrs["command"] = command or " ".join(sys.argv)
        f.attrs["step_function"] = str(config.get("physics", {}).get("step_function", ""))
        for name, dtype in TABLES.items():
            f.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(256,))
        f.flush()
        return cls(f)

    @classmethod
    def open(cls, path: Path) -> Recorder:
        return cls(open_run(path, "r+"))

    # ------------------------------------------------------------------ writing
    def append(self, table: str, values: Mapping[str, Any]) -> None:
        ds = self.f[table]
        n = ds.shape[0]
        ds.resize((n + 1,))
        ds[n] = _row(ds.dtype, values)[0]

    def write_table(self, table: str, rows: np.ndarray) -> None:
        """Replace a table's rows (columns matched by name; missing ones zero)."""
        ds = self.f[table]
        rows = np.asarray(rows)
        if rows.dtype != ds.dtype:
            conformed = np.zeros(len(rows), dtype=ds.dtype)
            for name in set(ds.dtype.names) & set(rows.dtype.names or ()):
                conformed[name] = rows[name]
            rows = conformed
        ds.resize((len(rows),))
        if len(rows):
            ds[...] = rows

    def set_module_removed(self, module_id: int, episode: int) -> None:
        ds = self.f["modules"]
        ids = ds["id"]
        (hit,) = np.nonzero((ids == module_id) & (ds["removed"] == -1))
        for i in hit:
            row = ds[i]
            row["removed"] = episode
            ds[i] = row

    def add_poses(
        self,
        episode: int,
        frames: np.ndarray,
        dt: float,
        walls: Sequence[tuple[tuple[float, float], tuple[float, float]]],
    ) -> None:
        """Store one episode's body poses as ``poses/ep<episode>`` (for Fig. 7).

        ``frames``: (n, links, 7), per link the position and quaternion (x, y, z, qw, qx, qy,
        qz) every ``dt`` seconds; ``walls``: the arena's walls as top-view segments
        ((x1, y1), (x2, y2)).
        """
        frames = np.asarray(frames, dtype=np.float64)
        if frames.ndim != 3 or frames.shape[0] == 0 or frames.shape[2] != 7:
            raise ValueError(f"poses of shape {frames.shape}: (n >= 1, links, 7) expected")
        if not dt > 0:
            raise ValueError(f"dt={dt!r} must be positive")
        segments = [[[float(v) for v in a], [float(v) for v in b]] for a, b in walls]
        group = self.f.require_group("poses")
        name = f"ep{int(episode)}"
        if name in group:
            del group[name]
        ds = group.create_dataset(name, data=frames, compression="gzip", shuffle=True)
        ds.attrs["dt"] = float(dt)
        ds.attrs["walls"] = json.dumps(segments)

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        if self.f.id.valid:
            self.f.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_run(path: Path, mode: str = "r") -> h5py.File:
    """Open an lsf run file, with a one-line error for a missing, foreign or damaged file.

    Read-only opens (``mode="r"``) skip HDF5's file lock, so that `lsf show` and `lsf plot` can
    read a run while `lsf run` writes it (the writer flushes after every episode)."""
    path = Path(path)
    if not path.exists():
        raise RecordError(f"{path}: no such run file")
    if path.is_dir():
        raise RecordError(f"{path}: a directory, not a run file")
    try:
        f = h5py.File(path, mode, locking=False) if mode == "r" else h5py.File(path, mode)
    except OSError as e:
        raise RecordError(f"{path}: not a readable HDF5 file ({e.__class__.__name__}); "
                          "is it truncated?") from None
    if f.attrs.get("schema") != SCHEMA or any(t not in f for t in TABLES):
        f.close()
        raise RecordError(f"{path}: not an lsf run file (schema {SCHEMA} expected)")
    return f


def read_table(path: Path, table: str = "episodes") -> np.ndarray:
    with open_run(path) as f:
        return f[table][...]


def read_config(path: Path) -> dict[str, Any]:
    with open_run(path) as f:
        return json.loads(f.attrs["config"])


class PoseRecord(NamedTuple):
    """One episode's recorded body poses (see ``Recorder.add_poses``)."""

    episode: int
    frames: np.ndarray  # (n, links, 7): x, y, z, qw, qx, qy, qz
    dt: float
    walls: list[tuple[tuple[float, float], tuple[float, float]]]


def read_poses(path: Path, episode: int | None = None) -> PoseRecord | None:
    """The poses of ``episode`` (None: the last recorded episode; None if there are none)."""
    with open_run(path) as f:
        return poses_in(f, episode)


def poses_in(f: h5py.File, episode: int | None = None) -> PoseRecord | None:
    """As :func:`read_poses`, from an open run file."""
    group = f.get("poses")
    names = list(group) if group is not None else []
    recorded = sorted(int(k[2:]) for k in names if k.startswith("ep") and k[2:].isdigit())
    if episode is None:
        if not recorded:
            return None
        episode = recorded[-1]
    elif episode not in recorded:
        raise RecordError(f"{f.filename}: no poses recorded for episode {episode} "
                          f"(recorded: {recorded or 'none'})")
    try:
        ds = group[f"ep{episode}"]
        walls = [(tuple(a), tuple(b)) for a, b in json.loads(ds.attrs["walls"])]
        return PoseRecord(episode, ds[...], float(ds.attrs["dt"]), walls)
    except (OSError, KeyError, ValueError) as e:
        raise RecordError(f"{f.filename}: damaged poses of episode {episode} "
                          f"({e.__class__.__name__})") from None
