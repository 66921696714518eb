"""Run an experiment: episodes in sequence, one HDF5 row each, checkpoints, resume.

The agent (single-LS or fusion) is driven through a small protocol: ``episode(sim, rng)`` →
(EpisodeResult, row fields), ``modules_table()``, ``state_dict()`` / ``load_state_dict()``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments import checkpoint
from experiments.config import RunConfig
from experiments.record import TABLES, Recorder, git_commit, versions
from lsf.engine import Fusion
from lsf.single_ls import SingleLS
from robot.sim import Simulator
from tasks import make_task


class RunExists(FileExistsError):
    """The output file exists and neither --resume nor --force was given."""


@dataclass
class Progress:
    """One line per episode (or a callback), with an ETA from the mean wall time so far."""

    total: int
    start_episode: int = 0
    write: Callable[[str], None] = print

    def __post_init__(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self, ep: int, row: dict[str, Any]) -> None:
        done = ep + 1 - self.start_episode
        per = (time.perf_counter() - self.t0) / max(done, 1)
        eta = per * (self.total - ep - 1)
        self.write(
            f"ep {ep + 1}/{self.total} {row['task']} module {row['module']} ({row['ls']}, "
            f"{row['dof']}) return {row['return']:+.3f} R {row['R']:+.4f} T {row['duration']:.1f}s "
            f"disp {row['displacement']:+.3f}m wall {row['wall_s']:.1f}s "
            f"ETA {time.strftime('%H:%M:%S', time.gmtime(eta))}"
        )


def make_agent(config: RunConfig) -> SingleLS | Fusion:
    if config.ls == "fusion":
        return Fusion(config)
    return SingleLS(config, make_task(config.task, config.tasks))


def record_events(rec: Recorder, events: list[tuple[str, dict[str, Any]]]) -> None:
    """Module creations, removals and selection events, as the agent reports them."""
    for table, row in events:
        if table == "removed":
            rec.set_module_removed(row["id"], row["episode"])
        else:
            rec.append(table, row)


#: Fields that may change when a run is continued (--episodes may grow).
GROWABLE = ("episodes", "stages")


def same_run(saved: dict[str, Any], config: RunConfig) -> bool:
    """Whether ``config`` continues the run saved with ``saved``: equal except ``episodes`` (and
    the stages that follow from it). Fields absent from ``saved`` (added to the config after the
    run started) take their defaults and are not compared."""
    now = json.loads(json.dumps(config.to_dict()))
    if saved.get("ls") == "fusion" and "stages" in saved:
        done = [tuple(s) for s in saved["stages"]]
        grown = [tuple(s) for s in now["stages"]]
        if grown[: len(done) - 1] != done[:-1] or grown[len(done) - 1][0] != done[-1][0]:
            return False
    keys = (set(saved) & set(now)) - set(GROWABLE)
    return all(saved[k] == now[k] for k in keys)


def _tables_of(rec: Recorder) -> dict[str, np.ndarray]:
    return {name: rec.f[name][...] for name in TABLES}


def run(
    config: RunConfig,
    out: Path,
    resume: bool = False,
    force: bool = False,
    checkpoint_every: int = 10,
    command: str | None = None,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
) -> Path:
    """Run ``config`` into ``out``; returns the run file's path."""
    out = Path(out)
    if resume and force:
        raise ValueError("--resume and --force conflict: resume continues a run, force restarts it")
    if out.exists() and not (resume or force):
        raise RunExists(f"{out} exists: add --resume to continue it or --force to overwrite it")
    command = command if command is not None else " ".join(sys.argv)
    agent = make_agent(config)
    sim = Simulator(config.physics.sim_config())
    ckpt = checkpoint.checkpoint_path(out)
    start = 0
    if resume and ckpt.exists():
        start, arrays, meta, tables = checkpoint.load(out)
        if not same_run(meta["config"], config):
            raise ValueError(f"{out}: the run was made with other options; resume it with the "
                             "same ones (only --episodes may grow), or use --force to start over")
        if config.episodes < start:
            raise ValueError(f"{out} has {start} episodes done; --episodes {config.episodes} "
                             "would drop some: give at least that many")
        agent.load_state_dict(arrays)
        rng = checkpoint.restore_rng(meta["rng"])
        rec = Recorder.create(out, config.to_dict(), meta["command"])
        for name, rows in tables.items():
            ds = rec.f[name]
            ds.resize((len(rows),))
            if len(rows):
                ds[...] = rows
    else:
        if force and ckpt.exists():
            ckpt.unlink()
        rng = np.random.default_rng(config.seed)
        rec = Recorder.create(out, config.to_dict(), command)
        for row in agent.modules_table():
            rec.append("modules", row)
    rec.flush()
    meta_base = {"config": config.to_dict(), "command": rec.f.attrs["command"],
                 "git_commit": git_commit(), "versions": versions()}
    try:
        for ep in range(start, config.episodes):
            t0 = time.perf_counter()
            res, row = agent.episode(sim, rng)
            record_events(rec, agent.drain_events())
            row.update(
                episode=ep, **{"return": res.ret}, R=res.R, duration=res.duration,
                actions=res.actions, steps=res.steps, wall_s=time.perf_counter() - t0,
                ode_s=sim.ode_seconds, displacement=res.displacement, turn=res.turn,
                diverged=res.diverged,
            )
            rec.append("episodes", row)
            rec.flush()
            if progress is not None:
                progress(ep, row)
            done = ep + 1
            if done % checkpoint_every == 0 or done == config.episodes:
                checkpoint.save(out, done, agent.state_dict(),
                                {**meta_base, "rng": checkpoint.rng_state(rng)}, _tables_of(rec))
    finally:
        rec.close()
    return out
