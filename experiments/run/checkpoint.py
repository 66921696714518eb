"""Checkpoints: sidecar HDF5 files next to the run file, replaced atomically, self-verifying.

Files, for a run file ``F.h5``:

- ``F.h5.ckpt``: the newest checkpoint (the rolling one);
- ``F.h5.ckpt.1``: the generation before it, kept as a fallback;
- ``F.h5.ckpt.epN``: a *stage snapshot*, the checkpoint taken when episode N starts a new task of
  the sequence (``lsf run --branch`` starts new runs from these);
- ``F.h5.ckpt.tmp``: a checkpoint being written; never read, removed on failure.

A checkpoint holds every array needed to continue bit-identically (module arrays, engine state),
the metadata (config, RNG state, commands, commit) as JSON, copies of the run's tables up to that
episode and the body poses recorded so far. It is written to the ``.tmp`` file, fsync'ed, the
newest one becomes the previous generation, and the ``.tmp`` file is renamed onto ``F.h5.ckpt``: a
kill at any moment leaves at least one complete checkpoint.

Format (attribute ``format``): 1 since checksums; a checkpoint without the attribute is format 0
(lsf before formats were versioned: it still resumes, unverified). Format 1 carries a SHA-256 digest
of every dataset, of the metadata and of the episode count (attribute ``digests``, JSON), checked on
every read: a damaged item is named, and the previous generation is used instead if it is sound.
Format 2 is format 1 with the recorded poses as the torso's pose and the hinge angles (n, 7 +
joints) instead of every link's pose (n, links, 7); both layouts are read, in either format.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from experiments.run.digest import datasets as _datasets
from experiments.run.digest import digests as _digests
from experiments.run.digest import verify as _verify
from experiments.run.runfile.writer import write_error_reason

FORMAT = 2  # the format this code writes; it reads 0..FORMAT
GENERATION_SUFFIX = ".1"  # the previous generation: F.h5.ckpt.1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (one line, naming the file and what failed)."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (disk full, I/O error, vanished directory); the
    previous checkpoints are untouched and no temporary file is left."""


class Poses(NamedTuple):
    """One episode's recorded body poses, as kept in a checkpoint."""

    frames: np.ndarray  # (n, 7 + joints) since format 2; (n, links, 7) before (Recorder.add_poses)
    dt: float
    walls: list[Any]  # top-view segments ((x1, y1), (x2, y2))


class Checkpoint(NamedTuple):
    episodes_done: int
    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]
    tables: dict[str, np.ndarray]
    poses: dict[int, Poses]
    format: int = FORMAT
    path: Path | None = None
    notice: str = ""  # a one-line note for the user (fallback used, unverified format 0)


# ----------------------------------------------------------------------------- paths
def checkpoint_path(run_path: Path) -> Path:
    run_path = Path(run_path)
    return run_path.with_name(run_path.name + ".ckpt")


def previous_path(run_path: Path) -> Path:
    final = checkpoint_path(run_path)
    return final.with_name(final.name + GENERATION_SUFFIX)


def snapshot_path(run_path: Path, episode: int) -> Path:
    final = checkpoint_path(run_path)
    return final.with_name(f"{final.name}.ep{int(episode)}")


def tmp_path(run_path: Path) -> Path:
    final = checkpoint_path(run_path)
    return final.with_name(final.name + ".tmp")


def generations(run_path: Path) -> list[Path]:
    """The rolling checkpoints, newest first (those that exist)."""
    return [p for p in (checkpoint_path(run_path), previous_path(run_path)) if p.exists()]


def exists(run_path: Path) -> bool:
    """Whether ``run_path`` has a rolling checkpoint of any generation."""
    return bool(generations(run_path))


def snapshots(run_path: Path) -> dict[int, Path]:
    """Stage snapshots of ``run_path`` by episode."""
    final = checkpoint_path(run_path)
    out: dict[int, Path] = {}
    for p in final.parent.glob(final.name + ".ep*"):
        tail = p.name[len(final.name) + 3:]
        if tail.isdigit():
            out[int(tail)] = p
    return dict(sorted(out.items()))


def all_files(run_path: Path) -> list[Path]:
    """Every checkpoint file of ``run_path`` (generations, snapshots, a leftover .tmp)."""
    files = [*generations(run_path), *snapshots(run_path).values()]
    return files + ([tmp_path(run_path)] if tmp_path(run_path).exists() else [])


# ----------------------------------------------------------------------------- writing
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write(tmp: Path, episodes_done: int, arrays: Mapping[str, Any], meta: Mapping[str, Any],
           tables: Mapping[str, np.ndarray], poses: Mapping[int, Poses]) -> None:
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["episodes_done"] = episodes_done
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
        g = f.create_group("arrays")
        for key, value in arrays.items():
            g.create_dataset(key, data=np.asarray(value))
        g = f.create_group("tables")
        for name, rows in tables.items():
            g.create_dataset(name, data=rows)
        pg = f.create_group("poses")
        for ep, p in poses.items():
            ds = pg.create_dataset(f"ep{int(ep)}", data=np.asarray(p.frames))
            ds.attrs["dt"] = float(p.dt)
            ds.attrs["walls"] = json.dumps(
                [[[float(v) for v in a], [float(v) for v in b]] for a, b in p.walls])
        f.flush()
        f.attrs["digests"] = json.dumps(_digests(f), sort_keys=True)
        f.attrs["complete"] = True  # written last: a file without it is not a checkpoint
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())


def save(
    run_path: Path,
    episodes_done: int,
    arrays: Mapping[str, Any],
    meta: Mapping[str, Any],
    tables: Mapping[str, np.ndarray],
    poses: Mapping[int, Poses] | None = None,
    snapshot: bool = False,
) -> Path:
    """Write the checkpoint for ``episodes_done`` completed episodes, atomically; the newest
    one before it becomes the previous generation. ``snapshot``: also keep it as the stage
    snapshot ``F.h5.ckpt.ep<episodes_done>``. CheckpointWriteError (one line) if it cannot be
    written: the checkpoints already there are untouched and the temporary file is removed."""
    final, prev, tmp = checkpoint_path(run_path), previous_path(run_path), tmp_path(run_path)
    target = tmp
    try:
        _write(tmp, episodes_done, arrays, meta, tables, poses or {})
        target = final
        if final.exists():
            os.replace(final, prev)
        os.replace(tmp, final)
        _fsync_dir(final.parent)
        if snapshot:
            snap = snapshot_path(run_path, episodes_done)
            snap.unlink(missing_ok=True)
            target = snap
            try:
                os.link(final, snap)  # the same bytes; the rolling file is replaced by rename
            except OSError:
                shutil.copyfile(final, snap)
    except (OSError, RuntimeError) as e:  # h5py raises RuntimeError for some failed writes
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise CheckpointWriteError(f"{target}: cannot write the checkpoint "
                                   f"({write_error_reason(e)})") from None
    return final


# ----------------------------------------------------------------------------- reading
def _writer(f: h5py.File) -> str:
    """'format N, commit C' of whoever wrote ``f``, for messages."""
    fmt = int(f.attrs.get("format", 0))
    try:
        commit = json.loads(f.attrs["meta"]).get("git_commit", "unknown")
    except (KeyError, ValueError, TypeError):
        commit = "unknown"
    return f"format {fmt}, lsf commit {str(commit)[:12]}"


def _read_file(path: Path, verify: bool = True) -> Checkpoint:
    """One checkpoint file; CheckpointError (one line) if it cannot be used."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            fmt = int(f.attrs.get("format", 0))
            if fmt > FORMAT:
                raise CheckpointError(
                    f"{path}: written by a newer lsf ({_writer(f)}); this lsf reads checkpoint "
                    f"formats 0 to {FORMAT}: update lsf to continue this run")
            if "complete" not in f.attrs and "tables" not in f:
                raise CheckpointError(f"{path}: incomplete checkpoint (its write was cut off)")
            notice = ""
            if fmt >= 1 and verify:
                failed = _verify(f)
                if failed:
                    raise CheckpointError(f"{path}: damaged checkpoint ({failed})")
            elif fmt == 0:
                notice = (f"{path.name} was written by an older lsf (format 0, without "
                          "checksums): it could not be verified")
            n = int(f.attrs["episodes_done"])
            meta = json.loads(f.attrs["meta"])
            arrays = {k: ds[()] for k, ds in _datasets(f["arrays"]).items()} \
                if "arrays" in f else {}
            tables = {name: f["tables"][name][...] for name in f["tables"]}
            poses: dict[int, Poses] = {}
            for name, ds in (f["poses"].items() if "poses" in f else ()):
                walls = [(tuple(a), tuple(b)) for a, b in json.loads(ds.attrs["walls"])]
                poses[int(name[2:])] = Poses(ds[...], float(ds.attrs["dt"]), walls)
    except CheckpointError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: damaged checkpoint (unreadable: "
                              f"{e.__class__.__name__})") from None
    if "episodes" in tables and len(tables["episodes"]) != n:
        raise CheckpointError(f"{path}: damaged checkpoint ({len(tables['episodes'])} episode "
                              f"rows for {n} episodes done)")
    return Checkpoint(n, arrays, meta, tables, poses, fmt, path, notice)


def read(run_path: Path) -> Checkpoint:
    """The newest sound checkpoint of ``run_path``: the rolling one, or the previous
    generation if the rolling one is damaged (saying so in ``notice``). CheckpointError if
    none can be used, FileNotFoundError if there is none."""
    files = generations(run_path)
    if not files:
        raise FileNotFoundError(f"{checkpoint_path(run_path)}: no checkpoint to resume from")
    errors: list[str] = []
    for path in files:
        try:
            c = _read_file(path)
        except CheckpointError as e:
            if "newer lsf" in str(e):
                raise
            errors.append(str(e))
            continue
        if errors:
            note = (f"{errors[0]}; using the previous generation {path.name} (episode "
                    f"{c.episodes_done})")
            c = c._replace(notice="; ".join(x for x in (note, c.notice) if x))
        return c
    raise CheckpointError(f"{errors[0]}{'; the previous generation too' if len(errors) > 1 else ''}"
                          "; use --force to start the run over")


def read_snapshot(run_path: Path, episode: int) -> Checkpoint:
    """The stage snapshot of ``run_path`` at ``episode``, or a rolling checkpoint that holds
    exactly ``episode`` episodes; CheckpointError (one line) if there is none or it is damaged."""
    snap = snapshot_path(run_path, episode)
    if snap.exists():
        return _read_file(snap)
    for path in generations(run_path):
        try:
            c = _read_file(path)
        except CheckpointError:
            continue
        if c.episodes_done == episode:
            return c
    have = sorted(snapshots(run_path))
    raise CheckpointError(
        f"{run_path}: no snapshot at episode {episode} ({snap.name} is missing); "
        + (f"snapshots exist at episodes {', '.join(map(str, have))}" if have
           else "this run has no stage snapshots"))


def read_meta(run_path: Path) -> tuple[int, dict[str, Any]]:
    """(episodes_done, meta) of the newest readable checkpoint, without reading its arrays
    or checking its digests."""
    files = generations(run_path)
    if not files:
        raise FileNotFoundError(f"{checkpoint_path(run_path)}: no checkpoint to resume from")
    for path in files:
        try:
            with h5py.File(path, "r", locking=False) as f:
                return int(f.attrs["episodes_done"]), json.loads(f.attrs["meta"])
        except (OSError, KeyError, ValueError, TypeError):
            continue
    raise CheckpointError(f"{files[0]}: damaged checkpoint (unreadable); use --force to start "
                          "the run over")


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A JSON-able snapshot of a numpy Generator."""
    state = rng.bit_generator.state
    return json.loads(json.dumps(state, default=int))


def restore_rng(state: Mapping[str, Any]) -> np.random.Generator:
    bg = getattr(np.random, state["bit_generator"])()
    bg.state = dict(state)
    return np.random.Generator(bg)
