"""A run's state from its files: complete, interrupted (and where), or inconsistent."""

from __future__ import annotations

import json
from pathlib import Path

import h5py

from experiments.run import checkpoint
from experiments.run.runfile import held_by_writer, inspect_run_file


def run_status(path: Path) -> str:
    """What state the run at ``path`` is in, in one line: "complete", "running: episode N/M"
    (a writer holds the file), "interrupted at episode N/M ...", or "inconsistent ..." (rows a
    failed write left behind), with what to do;
    from the run file and its newest checkpoint (not verified: fast)."""
    from experiments.run.runfile import episodes_consistent, open_run

    path = Path(path)
    try:
        done, meta = checkpoint.read_meta(path)
        with h5py.File(checkpoint.generations(path)[0], "r", locking=False) as f:
            ckpt = f"last checkpoint at episode {done}" + (
                "" if "complete" in f.attrs else " (incomplete)")
        configured = int(meta.get("config", {}).get("episodes", 0))
    except (FileNotFoundError, checkpoint.CheckpointError, OSError, IndexError):
        done, ckpt, configured = -1, "no checkpoint", 0
    state = inspect_run_file(path)
    if state.kind == "missing":
        return f"inconsistent: the run file is missing; --resume rebuilds it from the {ckpt}"
    if state.kind != "ok":
        return (f"inconsistent: the run file is {state.detail}; --resume rebuilds it from the "
                f"{ckpt}")
    with open_run(path) as f:
        episodes = f["episodes"][...]
        configured = configured or int(json.loads(f.attrs["config"]).get("episodes", 0))
    why = episodes_consistent(episodes)
    n = len(episodes)
    if why:
        return f"inconsistent: {why}; --resume rebuilds the run file from the {ckpt}"
    if n >= configured and done in (n, -1):  # -1: a copy without its checkpoint
        return f"complete ({n} episodes; {ckpt})"
    if held_by_writer(path):
        return f"running: episode {n}/{configured} ({ckpt})"
    if n >= configured:
        return (f"interrupted before its final checkpoint: {n} episodes recorded, {ckpt}; "
                f"--resume redoes episodes {done + 1}-{n}")
    if done < 0 and n:
        return f"interrupted at episode {n}/{configured} ({ckpt}): --resume cannot continue it"
    return f"interrupted at episode {n}/{configured} ({ckpt}); continue it with --resume"
