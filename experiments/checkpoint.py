"""Checkpoints: a sidecar HDF5 file next to the run file, replaced atomically.

The checkpoint holds every array needed to continue bit-identically (module arrays, engine
state, RNG state as JSON) and copies of the run's tables up to that episode, so that a run
killed at any moment, even while writing, resumes from the last complete checkpoint: the
partial ``.tmp`` file is never the checkpoint, and rows past it are truncated on resume.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np


def checkpoint_path(run_path: Path) -> Path:
    run_path = Path(run_path)
    return run_path.with_name(run_path.name + ".ckpt")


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


def save(
    run_path: Path,
    episodes_done: int,
    arrays: Mapping[str, Any],
    meta: Mapping[str, Any],
    tables: Mapping[str, np.ndarray],
) -> Path:
    """Write the checkpoint for ``episodes_done`` completed episodes, atomically."""
    final = checkpoint_path(run_path)
    tmp = final.with_name(final.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["episodes_done"] = episodes_done
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
        _write_arrays(f.create_group("arrays"), arrays)
        g = f.create_group("tables")
        for name, rows in tables.items():
            g.create_dataset(name, data=rows)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    return final


Arrays = dict[str, np.ndarray]


def load(run_path: Path) -> tuple[int, Arrays, dict[str, Any], Arrays]:
    """(episodes_done, arrays, meta, tables) of the last complete checkpoint."""
    path = checkpoint_path(run_path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint to resume from")
    with h5py.File(path, "r") as f:
        n = int(f.attrs["episodes_done"])
        meta = json.loads(f.attrs["meta"])
        arrays = _read_arrays(f["arrays"])
        tables = {name: f["tables"][name][...] for name in f["tables"]}
    return n, arrays, meta, tables


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A JSON-able snapshot of a numpy Generator."""
    state = rng.bit_generator.state
    return json.loads(json.dumps(state, default=int))


def restore_rng(state: Mapping[str, Any]) -> np.random.Generator:
    bg = getattr(np.random, state["bit_generator"])()
    bg.state = dict(state)
    return np.random.Generator(bg)
