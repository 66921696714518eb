"""Run an experiment: the episode loop, one run-file row per episode, checkpoints, signals.

The agent (single-LS or fusion) is driven through the Agent protocol: ``episode(sim, rng)`` →
(EpisodeResult, row fields), ``modules_table()``, ``drain_events()``, ``state_dict()`` /
``load_state_dict()``; a fusion agent also has ``evaluate`` (greedy maze evaluations).

Where the run starts (new, resumed, branched) is decided by :mod:`experiments.run.resume` before any
work; the run file is written by :mod:`experiments.run.runfile`, checkpoints by
:mod:`experiments.run.checkpoint`:

- a checkpoint is written before the first episode, every ``checkpoint_every`` episodes, at
  every stage boundary (kept as the stage snapshot), and at the end; resume rebuilds the run
  file from it (whatever state a kill left the run file in) and continues bit-identically;
- SIGINT (Ctrl-C) or SIGTERM: the episode in progress finishes, is recorded and checkpointed,
  then :class:`Interrupted` is raised (the CLI exits 130 for SIGINT, 143 for SIGTERM); a second
  signal exits at once: the episode in progress is dropped, resume continues from the last
  checkpoint;
- a failed write of the run file or of a checkpoint (disk full, I/O error) ends the run at once
  with :class:`RunWriteFailed` (one line, exit 2 in the CLI); the last complete checkpoint is
  untouched and ``--resume`` after the cause is fixed continues bit-identically;
- during the maze stage, every ``maze.eval_every`` maze episodes and after the last one, the
  agent's greedy evaluations (on their own random stream, from varied starts, no learning) are
  recorded in ``evaluations``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.config import RunConfig
from experiments.run import checkpoint
from experiments.run.poses import POSE_DT, pose_episodes, sample_poses, walls_of
from experiments.run.progress import Progress
from experiments.run.resume import (
    AlreadyComplete,
    Branch,
    RunError,
    RunExists,
    Start,
    check_writable,
    config_differences,
    plan,
    same_run,
    saved_config,
)
from experiments.run.runfile import TABLES, Recorder, RunWriteError, git_commit, versions
from experiments.run.runfile.arithmetic import fingerprint
from experiments.run.signals import Interrupted, StopRequest
from lsf.engine import Fusion
from lsf.single_ls import SingleLS
from robot.sim import Simulator
from tasks import make_task
from tasks.schedule import Schedule

__all__ = ["POSE_DT", "AlreadyComplete", "Branch", "Interrupted", "Progress", "RunError",
           "RunExists", "RunWriteFailed", "config_differences", "run", "same_run", "saved_config"]



class RunWriteFailed(RunError):
    """A write of the run file or a checkpoint failed; the run stopped (one line)."""


# ----------------------------------------------------------------------------- agents
def make_agent(config: RunConfig) -> SingleLS | Fusion:
    if config.ls == "fusion":
        return Fusion(config, lambda name: make_task(name, config.tasks, config.maze))
    return SingleLS(config, make_task(config.task, config.tasks))


def load_agent_state(agent: SingleLS | Fusion, arrays: dict[str, np.ndarray]) -> None:
    """``agent.load_state_dict(arrays)``; tasks the saved run had not reached yet (the maze
    sequence grown with --episodes) keep their fresh state."""
    if isinstance(agent, Fusion):
        fresh = agent.state_dict()
        arrays = {**{k: v for k, v in fresh.items()
                     if k.startswith("tasks/") and k not in arrays}, **arrays}
    agent.load_state_dict(arrays)


def record_events(rec: Recorder, events: list[tuple[str, dict[str, Any]]],
                  meta: dict[str, Any]) -> None:
    """Module creations, removals, selection events, subtask executions and calibrations, as
    the agent reports them (calibrations go to the ``calibration`` attribute and ``meta``)."""
    for table, row in events:
        if table == "removed":
            rec.set_module_removed(row["id"], row["episode"])
        elif table == "calibration":
            meta.setdefault("calibration", []).append(row)
            rec.set_attr("calibration", json.dumps(meta["calibration"], sort_keys=True))
        elif table in TABLES:
            rec.append(table, row)


# ----------------------------------------------------------------------------- the run
def run(
    config: RunConfig,
    out: Path,
    resume: bool = False,
    force: bool = False,
    checkpoint_every: int = 10,
    command: str | None = None,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
    record_poses: Iterable[int] = (),
    notify: Callable[[str], None] | None = None,
    handle_sigint: bool = True,
    branch: Branch | None = None,
) -> Path:
    """Run ``config`` into ``out``; returns the run file's path.

    A resumed run continues with its own saved config (:func:`experiments.run.resume.plan`); a
    branch starts from ``branch.source``'s stage snapshot. Raises RunExists / RunError (bad
    input, before any work), AlreadyComplete (resuming a complete copy without its checkpoint:
    nothing done), Interrupted (SIGINT/SIGTERM, after the checkpoint of the last completed
    episode), RunWriteFailed (a write failed; the last checkpoint is intact)."""
    out = Path(out)
    if resume and force:
        raise RunError("--resume and --force conflict: resume continues a run, force restarts it")
    if branch is not None and resume:
        raise RunError("--branch and --resume conflict: a branch is a new run; resume it later "
                       "with --resume alone")
    if checkpoint_every < 1:
        raise RunError(f"--checkpoint-every {checkpoint_every} must be at least 1")
    if branch is None and not (resume or force) and (out.exists() or checkpoint.exists(out)):
        what = out if out.exists() else checkpoint.checkpoint_path(out)
        raise RunExists(f"{what} exists: add --resume to continue the run or --force to "
                        "overwrite it")
    check_writable(out)
    start = plan(config, out, resume, force, branch)
    config = start.config
    posed = pose_episodes(config, record_poses)
    if notify is not None:
        for note in start.notices:
            notify(note)
    if start.complete:  # a complete copy without its checkpoint: not touched
        raise AlreadyComplete(start.complete)

    # ---- work starts here
    stop = StopRequest()
    if handle_sigint:
        stop.install()
    live: _Live | None = None
    done = 0
    try:
        live = _begin(config, out, start,
                      command if command is not None else " ".join(sys.argv))
        done = _episodes(config, out, live, checkpoint_every, posed, progress, stop)
    except (RunWriteError, checkpoint.CheckpointWriteError) as e:
        stop.restore()
        raise RunWriteFailed(f"{e}; the run stopped (its last complete checkpoint is kept): "
                             "free space or fix the cause, then --resume") from None
    finally:
        if done >= config.episodes or not stop.requested:
            stop.restore()  # else it stays: another signal, while the caller exits, exits now
        if live is not None:
            live.rec.close()
        close = getattr(progress, "close", None)
        if close is not None:
            close()
    live = None  # free the simulator now, not from a traceback at interpreter exit
    if done < config.episodes:
        raise Interrupted(out, done, config.episodes, stop.signum)
    return out


@dataclass
class _Live:
    """A run in progress."""

    agent: SingleLS | Fusion
    sim: Simulator
    rec: Recorder
    start: int
    rng: np.random.Generator
    poses: dict[int, checkpoint.Poses]
    meta: dict[str, Any]  # the checkpoint's meta, but the RNG state
    boundaries: frozenset[int] = frozenset()

    def save(self, out: Path, done: int) -> None:
        checkpoint.save(out, done, self.agent.state_dict(),
                        {**self.meta, "rng": checkpoint.rng_state(self.rng)},
                        self.rec.tables(), self.poses, snapshot=done in self.boundaries)


def _initial_tables(agent: SingleLS | Fusion) -> dict[str, np.ndarray]:
    tables = {name: np.zeros(0, dtype=dtype) for name, dtype in TABLES.items()}
    modules = agent.modules_table()
    rows = np.zeros(len(modules), dtype=TABLES["modules"])
    for i, row in enumerate(modules):
        for k, v in row.items():
            rows[k][i] = v.encode() if isinstance(v, str) else v
    tables["modules"] = rows
    return tables


def episode_dicts(rows: np.ndarray) -> list[dict[str, Any]]:
    """Episode rows as dicts (strings decoded)."""
    names = rows.dtype.names or ()
    return [{k: (r[k].decode() if isinstance(r[k], bytes) else r[k].item()) for k in names}
            for r in rows]


def branch_rng(seed: int, episode: int) -> np.random.Generator:
    """The random stream of a branch with ``seed`` from ``episode`` on: a new stream, the same
    for every branch with the same seed and episode."""
    return np.random.default_rng(np.random.SeedSequence([seed, episode]))


def _begin(config: RunConfig, out: Path, start: Start, command: str) -> _Live:
    """The agent and simulator, restored from the start's checkpoint or new; the run file
    (re)built."""
    agent = make_agent(config)
    sim = Simulator(config.physics.sim_config())
    commit = git_commit()
    meta: dict[str, Any] = {"config": config.to_dict(), "git_commit": commit,
                            "versions": versions(), "arithmetic": fingerprint()}
    boundaries = frozenset(Schedule.of(config.stages).boundaries)
    c = start.ckpt
    if c is not None:
        load_agent_state(agent, c.arrays)
        if getattr(agent, "needs_recent", False):  # a checkpoint older than calibration
            agent.fill_recent(episode_dicts(c.tables["episodes"]))  # type: ignore[union-attr]
    if c is not None and start.branch is None:  # resume
        rng = checkpoint.restore_rng(c.meta["rng"])
        here = meta.pop("arithmetic")  # the run's own is its start's (if it recorded one)
        for key in ("command", "branch", "calibration", "arithmetic"):
            if key in c.meta:
                meta[key] = c.meta[key]
        meta.setdefault("command", command)
        first, tables, poses = c.episodes_done, c.tables, dict(c.poses)
        meta["resumes"] = [*c.meta.get("resumes", []), {
            "command": command, "episode": first, "git_commit": commit, "arithmetic": here}]
    elif c is not None:  # branch: the source's first episodes, then a new stream
        first, tables, poses = c.episodes_done, c.tables, dict(c.poses)
        rng = branch_rng(config.seed, first)
        meta.update(command=command, branch=start.branch)
        if "calibration" in c.meta:
            meta["calibration"] = c.meta["calibration"]
    else:
        rng = np.random.default_rng(config.seed)
        meta["command"] = command
        first, tables, poses = 0, _initial_tables(agent), {}
    if c is None or start.branch is not None:
        # the checkpoint comes first: from here on, a kill at any moment is resumable
        checkpoint.save(out, first, agent.state_dict(),
                        {**meta, "rng": checkpoint.rng_state(rng)}, tables, poses)
    rec = Recorder.rebuild(out, config.to_dict(), meta, tables, poses)
    return _Live(agent, sim, rec, first, rng, poses, meta, boundaries)


def _evaluate(config: RunConfig, live: _Live, task: str, done: int, stage_end: int,
              task_episode: int) -> None:
    """The maze stage's greedy evaluations after ``done`` episodes, when they are due: every
    ``maze.eval_every`` maze episodes ``maze.eval_episodes``, after the last
    ``maze.final_evaluations``."""
    evaluate = getattr(live.agent, "evaluate", None)
    if task != "maze" or evaluate is None:
        return
    m = config.maze
    final = done == stage_end
    if (task_episode + 1) % m.eval_every and not final:
        return
    n = m.final_evaluations if final else m.eval_episodes
    for row in evaluate(live.sim, config.seed, done, n):
        live.rec.append("evaluations", row)


def _episodes(config: RunConfig, out: Path, live: _Live, checkpoint_every: int,
              posed: set[int], progress: Callable[[int, dict[str, Any]], None] | None,
              stop: StopRequest) -> int:
    """The episodes from ``live.start``; returns the number done (fewer after a signal)."""
    agent, sim, rec, rng = live.agent, live.sim, live.rec, live.rng
    schedule = Schedule.of(config.stages)
    stage_ends = [*schedule.boundaries, schedule.total]
    done = saved = live.start
    for ep in range(live.start, config.episodes):
        if stop.requested:
            break
        t0 = time.perf_counter()
        frames: list[np.ndarray] | None = None
        if ep in posed:
            with sample_poses(sim) as frames:
                res, row = agent.episode(sim, rng)
        else:
            res, row = agent.episode(sim, rng)
        record_events(rec, agent.drain_events(), live.meta)
        row.update(
            episode=ep, **{"return": res.ret}, R=res.R, duration=res.duration,
            actions=res.actions, steps=res.steps, wall_s=time.perf_counter() - t0,
            ode_s=sim.ode_seconds, displacement=res.displacement, turn=res.turn,
            diverged=res.diverged,
        )
        rec.append("episodes", row)
        if ep == live.start:  # the loop this process runs ("c" or "python": bit-identical)
            rec.set_attr("physics_loop", sim.loop)
        if frames:
            p = checkpoint.Poses(np.asarray(frames, dtype=np.float32), POSE_DT,
                                 walls_of(config, str(row["task"])))
            rec.add_poses(ep, *p)
            live.poses[ep] = p
        done = ep + 1
        task = str(row["task"])
        _evaluate(config, live, task, done, next(e for e in stage_ends if e >= done),
                  int(row.get("task_episode", ep)))
        rec.flush()
        if progress is not None:
            progress(ep, row)
        if (done % checkpoint_every == 0 or done == config.episodes or stop.requested
                or done in live.boundaries):
            live.save(out, done)
            saved = done
    if saved != done:  # a signal came after this boundary's checkpoint decision
        live.save(out, done)
    return done
