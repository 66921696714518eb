"""Reading run files: one-line errors for foreign or damaged files, tables, poses, state."""

from __future__ import annotations

import fcntl
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from experiments.run.runfile.schema import (
    REQUIRED_TABLES,
    SCHEMA,
    SCHEMAS_READ,
    TABLES,
    WRITER,
    conform,
)
from robot.kinematics import link_poses
from robot.model import HUMANOID


class RecordError(ValueError):
    """A file that is not an lsf run, or is damaged."""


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
        f = h5py.File(path, mode, locking=False) if mode == "r" else h5py.File(path, mode,
                                                                                 **WRITER)
    except OSError as e:
        raise RecordError(f"{path}: not a readable HDF5 file ({e.__class__.__name__}); "
                          "is it truncated?") from None
    if _schema(f) not in SCHEMAS_READ or any(t not in f for t in REQUIRED_TABLES):
        f.close()
        raise RecordError(f"{path}: not an lsf run file (schema {SCHEMA} expected)")
    return f


def held_by_writer(path: Path) -> bool:
    """Whether another process holds run file ``path`` open with HDF5's file lock (a writer:
    `lsf run`, or a worker of `lsf reproduce`). False where the file system has no flock."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False  # no flock on this file system: HDF5 cannot lock either
    finally:
        os.close(fd)  # releases the probe lock
    return False


def _schema(f: h5py.File) -> str:
    schema = f.attrs.get("schema", "")
    return schema.decode(errors="replace") if isinstance(schema, bytes) else str(schema)


def table_in(f: h5py.File, table: str) -> np.ndarray:
    """A table of an open run file, in the current columns (schema.conform); a table that
    its schema predates reads as empty."""
    if table not in f:
        return np.zeros(0, dtype=TABLES[table])
    return conform(f[table][...], TABLES[table])


def read_table(path: Path, table: str = "episodes") -> np.ndarray:
    with open_run(path) as f:
        return table_in(f, table)


def read_config(path: Path) -> dict[str, Any]:
    with open_run(path) as f:
        return json.loads(f.attrs["config"])


class PoseRecord(NamedTuple):
    """One episode's recorded body poses (see ``Recorder.add_poses``)."""

    episode: int
    frames: np.ndarray  # (n, links, 7): x, y, z, qw, qx, qy, qz, whatever the stored layout
    dt: float
    walls: list[tuple[tuple[float, float], tuple[float, float]]]


def pose_layout(frames: np.ndarray) -> str:
    """The layout of recorded pose frames (``Recorder.add_poses``), from their shape."""
    return "links" if np.ndim(frames) == 3 else "base_angles"


def link_frames(frames: np.ndarray) -> np.ndarray:
    """Recorded pose frames in either layout as (n, links, 7), in their own dtype: the
    ``base_angles`` layout is expanded by the humanoid's forward kinematics."""
    if pose_layout(frames) == "links":
        return frames
    return link_poses(HUMANOID, frames).astype(frames.dtype)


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
        return PoseRecord(episode, link_frames(ds[...]), float(ds.attrs["dt"]), walls)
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
