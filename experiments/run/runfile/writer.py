"""Writing a run file: :class:`Recorder` (create, append, flush; a failed write is one line)."""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from experiments.run.runfile.reader import RecordError, open_run, pose_layout  # noqa: F401
from experiments.run.runfile.schema import SCHEMA, TABLES, WRITER, conform, git_commit, versions


class RunWriteError(OSError):
    """A write to the run file failed (disk full, I/O error, vanished directory): one line."""


def _quiet_failed_file_deallocs() -> None:
    """After a failed write, HDF5 tries the write again whenever Python frees one of that
    file's objects, and h5py reports each failure as an "Exception ignored" traceback: silence
    those (and only those), as the run stops with one line anyway."""
    previous = sys.unraisablehook
    if getattr(previous, "_lsf_quiet", False):
        return

    def hook(unraisable: Any) -> None:
        where = str(getattr(unraisable, "object", ""))
        if isinstance(unraisable.exc_value, (RuntimeError, OSError)) and "h5py" in where:
            return
        previous(unraisable)

    hook._lsf_quiet = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def write_error_reason(e: BaseException) -> str:
    """A short reason for a failed write: the OS's message (HDF5 embeds it in its own)."""
    found = re.search(r"error message = '([^']*)'", str(e))
    if found:
        return found.group(1)
    return getattr(e, "strerror", None) or (str(e).splitlines() or [type(e).__name__])[0][:120]


def _write_failure(path: Any, e: BaseException) -> RunWriteError:
    _quiet_failed_file_deallocs()
    return RunWriteError(f"{path}: cannot write the run file ({write_error_reason(e)})")


def _row(dtype: np.dtype, values: Mapping[str, Any]) -> np.ndarray:
    row = np.zeros(1, dtype=dtype)
    names = dtype.names or ()
    for name in names:
        if name in values:
            v = values[name]
            row[name] = v.encode() if isinstance(v, str) else v
    unknown = set(values) - set(names)
    if unknown:
        raise KeyError(f"unknown columns {sorted(unknown)}")
    return row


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
        except (OSError, RuntimeError) as e:
            raise _write_failure(path, e) from None

    @classmethod
    def _create(cls, path: Path, config: Mapping[str, Any], command: str) -> Recorder:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(path, "w", **WRITER)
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
        attributes ``resumes`` (every resume's command, episode, commit and arithmetic),
        ``branch``, ``calibration`` and ``arithmetic`` (the start's), so the file names every
        command that wrote it and the arithmetic of each."""
        out = Path(out)
        tmp = out.with_name(out.name + ".tmp")
        try:
            with cls.create(tmp, config, str(meta.get("command", ""))) as rec:
                rec.f.attrs["resumes"] = json.dumps(meta.get("resumes", []))
                for key in ("branch", "calibration", "arithmetic"):
                    if key in meta:
                        rec.f.attrs[key] = json.dumps(meta[key], sort_keys=True)
                for name in TABLES:
                    if name in tables:
                        rec.write_table(name, tables[name])
                for ep in sorted(poses):
                    rec.add_poses(ep, *poses[ep])
            os.replace(tmp, out)
        except (OSError, RuntimeError) as e:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            if isinstance(e, RunWriteError):
                raise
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
        """Replace a table's rows (columns matched by name: schema.conform)."""
        ds = self.f[table]
        rows = conform(rows, ds.dtype)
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

        ``frames`` every ``dt`` seconds, in one of two layouts (attribute ``layout``):
        ``"base_angles"``, (n, 7 + joints): the torso's position and quaternion (x, y, z, qw,
        qx, qy, qz), then the hinge angles (what runs record); ``"links"``, (n, links, 7): per
        link its position and quaternion (runs before lsf recorded the former). ``walls``: the
        arena's walls as top-view segments ((x1, y1), (x2, y2)).
        """
        frames = np.asarray(frames)
        if frames.dtype not in (np.float32, np.float64):
            frames = frames.astype(np.float64)
        links = frames.ndim == 3 and frames.shape[2] == 7
        base_angles = frames.ndim == 2 and frames.shape[1] > 7
        if not (links or base_angles) or frames.shape[0] == 0:
            raise ValueError(f"poses of shape {frames.shape}: (n >= 1, 7 + joints) or "
                             "(n >= 1, links, 7) expected")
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
        ds.attrs["layout"] = pose_layout(frames)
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


