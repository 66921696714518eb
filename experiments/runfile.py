"""The run file: the one module that writes and reads it. One HDF5 file per run: attributes, and
tables appended and flushed per episode.

- attributes: ``config`` (the fully resolved config, JSON), ``versions`` (JSON), ``git_commit``,
  ``command``, ``step_function``, ``schema``, ``resumes`` (JSON: every resume's command, episode
  and commit), ``branch`` (JSON, a branched run only: the source run, episode and commit);
- ``episodes``: one row per episode (see EPISODE_DTYPE);
- ``modules``: one row per behavior module ever kept (removed episode −1 while alive);
- ``selection``: one row per (selection event, candidate module) with its UCB and probability;
- ``evaluations`` (schema 2): one row per greedy evaluation episode of the maze stage;
- ``subtasks`` (schema 2): one row per subtask execution (a maze-level action);
- ``poses/ep<episode>`` (optional, Fig. 7): body poses (n, 18, 7) with attributes ``dt`` and
  ``walls`` (JSON top-view segments), by ``Recorder.add_poses``.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

SCHEMA = "lsf-run/2"  # 2: the evaluations and subtasks tables
SCHEMAS_READ = ("lsf-run/1", SCHEMA)  # schema 1 files read as if those tables were empty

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

EVALUATION_DTYPE = np.dtype(
    [
        ("episode", "i8"),  # episodes of the sequence done before the evaluation
        ("index", "i4"),  # 0, 1, 2: the evaluation episodes at that point
        ("return", "f8"),
        ("goal", "?"),  # goal reached
        ("duration", "f8"),  # simulated time [s]
        ("actions", "i8"),  # maze-level actions
        ("end", "S12"),  # goal, time-out, flipped, motionless, diverged
    ]
)

SUBTASK_DTYPE = np.dtype(
    [
        ("episode", "i8"),  # the maze episode
        ("index", "i8"),  # executions counted over the run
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


class RunWriteError(OSError):
    """A write to the run file failed (disk full, I/O error, vanished directory): one line."""


def _write_failure(path: Any, e: BaseException) -> RunWriteError:
    reason = getattr(e, "strerror", None) or (str(e).splitlines() or [type(e).__name__])[0]
    return RunWriteError(f"{path}: cannot write the run file ({reason})")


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
        self.failed = False  # a write failed: the file is abandoned (resume rebuilds it)

    def _guard(self, op: Any, *args: Any) -> Any:
        if self.failed:
            raise RunWriteError(f"{self.f.filename}: the run file failed earlier")
        try:
            return op(*args)
        except (OSError, RuntimeError, ValueError) as e:
            self.failed = True
            raise _write_failure(self.f.filename, e) from None

    @classmethod
    def create(cls, path: Path, config: Mapping[str, Any], command: str = "") -> Recorder:
        try:
            return cls._create(Path(path), config, command)
        except OSError as e:
            raise _write_failure(path, e) from None

    @classmethod
    def _create(cls, path: Path, config: Mapping[str, Any], command: str) -> Recorder:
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

    @classmethod
    def rebuild(cls, out: Path, config: Mapping[str, Any], meta: Mapping[str, Any],
                tables: Mapping[str, np.ndarray], poses: Mapping[int, Any]) -> Recorder:
        """Build the run file from a checkpoint's tables and poses next to ``out``, move it
        onto ``out`` atomically, and open it for appending. From ``meta``: the command, and the
        attributes ``resumes`` (every resume's command, episode and commit), ``branch`` and
        ``calibration``, so the file names every command that wrote it."""
        out = Path(out)
        tmp = out.with_name(out.name + ".tmp")
        try:
            with cls.create(tmp, config, str(meta.get("command", ""))) as rec:
                rec.f.attrs["resumes"] = json.dumps(meta.get("resumes", []))
                for key in ("branch", "calibration"):
                    if key in meta:
                        rec.f.attrs[key] = json.dumps(meta[key], sort_keys=True)
                for name in TABLES:
                    if name in tables:
                        rec.write_table(name, tables[name])
                for ep in sorted(poses):
                    rec.add_poses(ep, *poses[ep])
            os.replace(tmp, out)
        except OSError as e:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            raise _write_failure(tmp, e) from None
        return cls.open(out)

    def tables(self) -> dict[str, np.ndarray]:
        """Every table's rows."""
        return {name: self.f[name][...] for name in TABLES if name in self.f}

    def set_attr(self, name: str, value: str) -> None:
        self._guard(self.f.attrs.__setitem__, name, value)

    # ------------------------------------------------------------------ writing
    def append(self, table: str, values: Mapping[str, Any]) -> None:
        ds = self.f[table]
        row = _row(ds.dtype, values)[0]

        def write() -> None:
            n = ds.shape[0]
            ds.resize((n + 1,))
            ds[n] = row

        self._guard(write)

    def write_table(self, table: str, rows: np.ndarray) -> None:
        self._guard(self._write_table, table, rows)

    def _write_table(self, table: str, rows: np.ndarray) -> None:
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
        self._guard(self._set_module_removed, module_id, episode)

    def _set_module_removed(self, module_id: int, episode: int) -> None:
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
        frames = np.asarray(frames)
        if frames.dtype not in (np.float32, np.float64):
            frames = frames.astype(np.float64)
        if frames.ndim != 3 or frames.shape[0] == 0 or frames.shape[2] != 7:
            raise ValueError(f"poses of shape {frames.shape}: (n >= 1, links, 7) expected")
        if not dt > 0:
            raise ValueError(f"dt={dt!r} must be positive")
        segments = [[[float(v) for v in a], [float(v) for v in b]] for a, b in walls]
        self._guard(self._add_poses, episode, frames, dt, segments)

    def _add_poses(self, episode: int, frames: np.ndarray, dt: float, segments: list) -> None:
        group = self.f.require_group("poses")
        name = f"ep{int(episode)}"
        if name in group:
            del group[name]
        ds = group.create_dataset(name, data=frames, compression="gzip", shuffle=True)
        ds.attrs["dt"] = float(dt)
        ds.attrs["walls"] = json.dumps(segments)

    def flush(self) -> None:
        self._guard(self.f.flush)

    def close(self) -> None:
        """Close the file; after a failed write, errors of the close are swallowed (the run
        file is rebuilt from the checkpoint on resume)."""
        if not self.f.id.valid:
            return
        try:
            self.f.close()
        except (OSError, RuntimeError, ValueError):
            if not self.failed:
                raise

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
    if _schema(f) not in SCHEMAS_READ or any(t not in f for t in REQUIRED_TABLES):
        f.close()
        raise RecordError(f"{path}: not an lsf run file (schema {SCHEMA} expected)")
    return f


def _schema(f: h5py.File) -> str:
    schema = f.attrs.get("schema", "")
    return schema.decode(errors="replace") if isinstance(schema, bytes) else str(schema)


def table_in(f: h5py.File, table: str) -> np.ndarray:
    """A table of an open run file; a table that its schema predates reads as empty."""
    if table not in f:
        return np.zeros(0, dtype=TABLES[table])
    return f[table][...]


def read_table(path: Path, table: str = "episodes") -> np.ndarray:
    with open_run(path) as f:
        return table_in(f, table)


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


# ----------------------------------------------------------------------------- inspecting
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


@dataclass(frozen=True)
class RunFileState:
    """What is at a path: "missing", "ok" (an lsf run; ``config`` its config), "damaged" (an
    HDF5 file that cannot be read, or an lsf run lacking parts: truncated by a kill), or
    "foreign" (not an lsf run)."""

    kind: str
    detail: str = ""
    config: dict[str, Any] | None = None


def inspect_run_file(path: Path) -> RunFileState:
    path = Path(path)
    if not path.exists():
        return RunFileState("missing")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(HDF5_SIGNATURE))
    except OSError as e:
        return RunFileState("foreign", e.strerror or str(e))
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError:
        if HDF5_SIGNATURE.startswith(head):  # an HDF5 file cut short, or empty
            return RunFileState("damaged", "not a readable HDF5 file: truncated?")
        return RunFileState("foreign", "not an HDF5 file")
    with f:
        try:
            if _schema(f) not in SCHEMAS_READ:
                return RunFileState("foreign", f"an HDF5 file without the {SCHEMA} schema")
            config = json.loads(f.attrs["config"])
            missing = [t for t in REQUIRED_TABLES if t not in f]
            if missing:
                return RunFileState("damaged", f"lacks the tables {missing}", config)
            for t in TABLES:
                if t in f:
                    f[t][...]
        except (OSError, KeyError, ValueError, TypeError) as e:
            return RunFileState("damaged", f"unreadable ({e.__class__.__name__})")
    return RunFileState("ok", config=config)


def episodes_consistent(episodes: np.ndarray) -> str:
    """'' if the episode rows are those of a run written up to its last row, else why not
    (rows a failed write left zeroed, or out of order)."""
    n = len(episodes)
    if n and not np.array_equal(episodes["episode"], np.arange(n)):
        return "its episode rows are out of order"
    if n and not np.all(episodes["task"] != b""):
        return f"{int(np.sum(episodes['task'] == b''))} of its episode rows are blank"
    return ""


def attr_json(f: h5py.File, name: str, default: Any = None) -> Any:
    """A JSON attribute of an open run file (``default`` if absent)."""
    raw = f.attrs.get(name)
    return default if raw is None else json.loads(raw)


def maze_success(evaluations: np.ndarray, need: int = 2) -> tuple[bool, int, int, int]:
    """A run's maze success from its ``evaluations`` rows: the goal reached in at least
    ``need`` of the final evaluation episodes (2 of 3). Returns (success, the episode they
    followed, goals, evaluation episodes); (False, -1, 0, 0) without evaluations."""
    if not len(evaluations):
        return False, -1, 0, 0
    last = int(evaluations["episode"].max())
    final = evaluations[evaluations["episode"] == last]
    goals = int(np.count_nonzero(final["goal"]))
    return goals >= need, last, goals, len(final)
