"""Checkpoints: a sidecar HDF5 file next to the run file, replaced atomically.

The checkpoint holds every array needed to continue bit-identically (module arrays, engine
state, RNG state as JSON), copies of the run's tables up to that episode and the body poses
recorded so far, so that a run killed at any moment, even while writing, resumes from the last
complete checkpoint: it is written to ``F.h5.ckpt.tmp``, fsync'ed, then ``os.replace``'d onto
``F.h5.ckpt``; the partial ``.tmp`` file is never the checkpoint, and the run file is rebuilt
from the checkpoint's tables on resume.

Test hook: with the environment variable ``LSF_TEST_KILL_IN_CHECKPOINT=N`` the process SIGKILLs
itself in the middle of its N-th :func:`save` (1-based, counting every save of the process,
the runner's initial one at episode 0 included), after part of the ``.tmp`` file is written and
flushed: the way tests kill a run exactly while it writes a checkpoint.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

KILL_HOOK = "LSF_TEST_KILL_IN_CHECKPOINT"
_saves = 0  # saves by this process, for the test hook


class CheckpointError(ValueError):
    """A checkpoint that cannot be read (one line, naming the file)."""


class Poses(NamedTuple):
    """One episode's recorded body poses, as kept in a checkpoint."""

    frames: np.ndarray  # (n, links, 7)
    dt: float
    walls: list[Any]  # top-view segments ((x1, y1), (x2, y2))


class Checkpoint(NamedTuple):
    episodes_done: int
    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]
    tables: dict[str, np.ndarray]
    poses: dict[int, Poses]


def checkpoint_path(run_path: Path) -> Path:
    run_path = Path(run_path)
    return run_path.with_name(run_path.name + ".ckpt")


def tmp_path(run_path: Path) -> Path:
    final = checkpoint_path(run_path)
    return final.with_name(final.name + ".tmp")


def _write_arrays(group: h5py.Group, arrays: Mapping[str, Any]) -> None:
    for key, value in arrays.items():
        group.create_dataset(key, data=np.asarray(value))


def _read_arrays(group: h5py.Group) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}

    def visit(name: str, obj: h5py.HLObject) -> None:
        if isinstance(obj, h5py.Dataset):
            out[name] = obj[()]

    group.visititems(visit)
    return out


def _kill_hook(f: h5py.File) -> None:
    """LSF_TEST_KILL_IN_CHECKPOINT=N: die by SIGKILL in the N-th save, the .tmp half written."""
    want = os.environ.get(KILL_HOOK)
    if want and want.strip().isdigit() and int(want) == _saves:
        f.flush()
        os.kill(os.getpid(), signal.SIGKILL)


def save(
    run_path: Path,
    episodes_done: int,
    arrays: Mapping[str, Any],
    meta: Mapping[str, Any],
    tables: Mapping[str, np.ndarray],
    poses: Mapping[int, Poses] | None = None,
) -> Path:
    """Write the checkpoint for ``episodes_done`` completed episodes, atomically."""
    global _saves
    _saves += 1
    final = checkpoint_path(run_path)
    tmp = tmp_path(run_path)
    with h5py.File(tmp, "w") as f:
        f.attrs["episodes_done"] = episodes_done
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
        _write_arrays(f.create_group("arrays"), arrays)
        _kill_hook(f)
        g = f.create_group("tables")
        for name, rows in tables.items():
            g.create_dataset(name, data=rows)
        pg = f.create_group("poses")
        for ep, p in (poses or {}).items():
            ds = pg.create_dataset(f"ep{int(ep)}", data=np.asarray(p.frames, dtype=np.float64))
            ds.attrs["dt"] = float(p.dt)
            ds.attrs["walls"] = json.dumps(
                [[[float(v) for v in a], [float(v) for v in b]] for a, b in p.walls])
        f.attrs["complete"] = True  # written last: a file without it is not a checkpoint
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    try:  # make the rename itself durable
        dir_fd = os.open(final.parent, os.O_RDONLY)
    except OSError:
        return final
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)
    return final


Arrays = dict[str, np.ndarray]


def read(run_path: Path) -> Checkpoint:
    """The last complete checkpoint of ``run_path``; CheckpointError if it is unreadable."""
    path = checkpoint_path(run_path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint to resume from")
    try:
        with h5py.File(path, "r", locking=False) as f:
            if "complete" not in f.attrs and "tables" not in f:
                raise KeyError("incomplete")
            n = int(f.attrs["episodes_done"])
            meta = json.loads(f.attrs["meta"])
            arrays = _read_arrays(f["arrays"])
            tables = {name: f["tables"][name][...] for name in f["tables"]}
            poses: dict[int, Poses] = {}
            for name, ds in (f["poses"].items() if "poses" in f else ()):
                walls = [(tuple(a), tuple(b)) for a, b in json.loads(ds.attrs["walls"])]
                poses[int(name[2:])] = Poses(ds[...], float(ds.attrs["dt"]), walls)
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: damaged checkpoint ({e.__class__.__name__}); "
                              "use --force to start the run over") from None
    if "episodes" in tables and len(tables["episodes"]) != n:
        raise CheckpointError(f"{path}: damaged checkpoint ({len(tables['episodes'])} episode "
                              f"rows for {n} episodes done); use --force to start over")
    return Checkpoint(n, arrays, meta, tables, poses)


def read_meta(run_path: Path) -> tuple[int, dict[str, Any]]:
    """(episodes_done, meta) of the checkpoint, without reading its arrays."""
    path = checkpoint_path(run_path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint to resume from")
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f.attrs["episodes_done"]), json.loads(f.attrs["meta"])
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: damaged checkpoint ({e.__class__.__name__}); "
                              "use --force to start the run over") from None


def load(run_path: Path) -> tuple[int, Arrays, dict[str, Any], Arrays]:
    """(episodes_done, arrays, meta, tables) of the last complete checkpoint."""
    c = read(run_path)
    return c.episodes_done, c.arrays, c.meta, c.tables


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A JSON-able snapshot of a numpy Generator."""
    state = rng.bit_generator.state
    return json.loads(json.dumps(state, default=int))


def restore_rng(state: Mapping[str, Any]) -> np.random.Generator:
    bg = getattr(np.random, state["bit_generator"])()
    bg.state = dict(state)
    return np.random.Generator(bg)
