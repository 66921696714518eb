"""Per-episode profile: where one episode's time goes, for both physics loops.

Fixed-seed episodes (``lsf bench episode``): a crawl episode of a fresh LS-scratch module
(3-DoF), a crawl episode of a 16-DoF module made by LS-freeing at run time from a fresh 7-DoF
module (untrained), and a maze episode of an LS-planning module whose subtasks are fresh 3-DoF
crawl/turn modules (capped at ``maze_seconds`` of simulated time). Each with dWorldStep and
QuickStep, on the Python loop (the loop before robot/cloop.c) and on the compiled loop, after
one short untimed episode of each kind (first-use imports and caches).

Time is this thread's CPU time (the host is shared: wall time there mostly measures waiting),
split into: ``world_step`` (dWorldStep/QuickStep), ``collide`` (space collide, contact joints,
emptying the contact group, the touch mask), ``pd``, ``reward`` (the task's per-step reward),
``learner`` (everything the agent does between physics calls: features, action choice,
updates, the task's per-action bookkeeping), ``record`` (appending the episode row to a run file
and flushing it; checkpoints are not counted) and ``other`` (world building at reset, the
contact filter, the loop's own overhead: ctypes calls, divergence checks). The phases inside the
physics loop are timed by the compiled loop itself (``Simulator.profile``) or by an instrumented
copy of the Python loop, six clock reads per physics step; each episode is run a second time
with the world step's clock only (``world_step_only``, two reads per step), whose
``outside_world_step`` is the least perturbed figure. All runs of one episode give the same
result bit for bit (``identical``).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from experiments.bench.meta import metadata
from experiments.bench.profile import SHARES, Profile
from experiments.config import RunConfig, preset
from lsf.episode import EpisodeResult
from robot.sim import Simulator
from tasks.maze import Maze

EPISODES = ("crawl-scratch-3dof", "crawl-freed-16dof", "maze-planning")
STEP_FUNCTIONS = ("step", "quick")
LOOPS = ("python", "c")
SUBTASKS = ("crawl", "turn-left", "turn-right")
WARMUP_SECONDS = 0.5  # a short episode of each kind first, untimed


# ----------------------------------------------------------------------------- episodes
def _config(task: str, step_function: str, maze_seconds: float,
            max_time: float | None = None) -> RunConfig:
    cfg = preset("paper", task=task, ls="fusion" if task == "maze" else "scratch", dof=3,
                 episodes=1 if task != "maze" else None)
    maze = dataclasses.replace(cfg.maze, max_time=maze_seconds)
    tasks = cfg.tasks if max_time is None else dataclasses.replace(cfg.tasks, max_time=max_time)
    return dataclasses.replace(
        cfg, physics=dataclasses.replace(cfg.physics, step_function=step_function), maze=maze,
        tasks=tasks)


def _episode_fn(name: str, cfg: RunConfig) -> Callable[[Simulator, np.random.Generator],
                                                       EpisodeResult]:
    """The agent side of episode ``name``, built fresh (not timed)."""
    from lsf.strategies.base import Context
    from lsf.strategies.freeing import free
    from lsf.strategies.planning import maze_bfs, planning_module
    from lsf.strategies.scratch import qlambda_config, scratch_module
    from robot.dof import dof_config
    from tasks import make_task
    from tasks.maze import maze_state

    learner = cfg.learner
    if name == "crawl-scratch-3dof":
        module, task = scratch_module(3, learner), make_task("crawl", cfg.tasks)
        return lambda sim, rng: module.run_episode(sim, task, rng)
    if name == "crawl-freed-16dof":
        ctx = Context("crawl", [], learner, cfg.fusion)
        module = free(scratch_module(7, learner), dof_config(16), ctx)
        task = make_task("crawl", cfg.tasks)
        return lambda sim, rng: module.run_episode(sim, task, rng)
    if name == "maze-planning":
        maze = cast(Maze, make_task("maze", cfg.tasks, cfg.maze))
        subs = [(scratch_module(3, learner), make_task(t, cfg.tasks)) for t in SUBTASKS]
        planner = planning_module(SUBTASKS, maze_bfs(cfg.maze), maze_state, cfg.dyna,
                                  qlambda_config(learner))
        at_goal = maze.at_goal

        def execute(sim: Simulator, h: int, rng: np.random.Generator) -> EpisodeResult:
            module, task = subs[h]
            return module.run_segment(sim, task, rng, cfg.maze.subtask_duration(SUBTASKS[h]),
                                      at_goal)

        return lambda sim, rng: planner.run_episode(sim, maze, rng, execute)
    raise ValueError(f"unknown episode {name!r}; use one of: {', '.join(EPISODES)}")


# ----------------------------------------------------------------------------- recording
def _record_seconds(row: dict[str, Any], directory: Path, cfg: RunConfig) -> float:
    """Append one episode row to a run file and flush it, as the runner does per episode."""
    from experiments.run.runfile import Recorder

    path = directory / "profile.h5"
    path.unlink(missing_ok=True)
    rec = Recorder.create(path, cfg.to_dict(), command="lsf bench episode")
    try:
        t0 = time.thread_time()
        rec.append("episodes", row)
        rec.flush()
        return time.thread_time() - t0
    finally:
        rec.close()


def _row(res: EpisodeResult, sim: Simulator, wall: float) -> dict[str, Any]:
    return {"episode": 0, "task": "crawl", "task_episode": 0, "module": 0, "ls": "scratch",
            "dof": "3-DoF", "return": res.ret, "R": res.R, "duration": res.duration,
            "actions": res.actions, "steps": res.steps, "wall_s": wall,
            "ode_s": sim.ode_seconds, "displacement": res.displacement, "turn": res.turn,
            "diverged": res.diverged}


def run_one(name: str, step_function: str, loop: str, detailed: bool, seed: int,
            maze_seconds: float, directory: Path, max_time: float | None = None,
            ) -> tuple[dict[str, Any], EpisodeResult]:
    """One episode: its profile record and its result (``max_time``: the crawl's time-out)."""
    cfg = _config("maze" if name.startswith("maze") else "crawl", step_function, maze_seconds,
                  max_time)
    episode = _episode_fn(name, cfg)
    sim = Simulator(cfg.physics.sim_config(loop=loop))
    rng = np.random.default_rng(seed)
    with Profile(sim, detailed) as prof:
        t0, c0 = time.perf_counter(), time.thread_time()
        res = episode(sim, rng)
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    seconds = prof.split(cpu)
    seconds["record"] = _record_seconds(_row(res, sim, wall), directory, cfg)
    total = cpu + seconds["record"]
    rec = {
        "name": name, "step_function": step_function, "loop": sim.loop, "wall_s": wall,
        "cpu_s": total, "sim_s": sim.time, "physics_steps": sim.physics_steps,
        "actions": res.actions, "return": res.ret,
        "outside_world_step": 1.0 - seconds["world_step"] / total,
        "outside_world_step_wall": 1.0 - sim.ode_seconds / wall,
        "cpu_us_per_physics_step": 1e6 * total / max(sim.physics_steps, 1),
    }
    if detailed:
        rec["seconds"] = {k: seconds[k] for k in SHARES}
        rec["shares"] = {k: seconds[k] / total for k in SHARES}
    return rec, res


def run_profile(
    episodes: Sequence[str] = EPISODES, step_functions: Sequence[str] = STEP_FUNCTIONS,
    loops: Sequence[str] = LOOPS, seed: int = 0, maze_seconds: float = 20.0,
    command: str | None = None, progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Every episode × step function × loop, profiled and plain; JSON-ready."""
    meta = metadata(command)
    out = []
    with tempfile.TemporaryDirectory(prefix="lsf-profile-") as tmp:
        for name in episodes:  # warm-up: first-use imports and caches are not an episode's
            for fn in step_functions:
                for loop in loops:
                    run_one(name, fn, loop, True, seed, WARMUP_SECONDS, Path(tmp),
                            max_time=WARMUP_SECONDS)
        for name in episodes:
            for fn in step_functions:
                results = []
                for loop in loops:
                    rec, res = run_one(name, fn, loop, True, seed, maze_seconds, Path(tmp))
                    plain, res2 = run_one(name, fn, loop, False, seed, maze_seconds, Path(tmp))
                    rec["world_step_only"] = {k: plain[k] for k in (
                        "wall_s", "cpu_s", "outside_world_step", "outside_world_step_wall",
                        "cpu_us_per_physics_step")}
                    results += [res, res2]
                    out.append(rec)
                    if progress is not None:
                        sh = rec["shares"]
                        progress(f"{name:<19} {fn:<5} {rec['loop']:<6} CPU {rec['cpu_s']:6.2f} s"
                                 f" outside the world step {100 * plain['outside_world_step']:4.1f}"
                                 " % | " + " ".join(f"{k} {100 * v:4.1f}%" for k, v in sh.items()))
                same = all(r == results[0] for r in results)
                for rec in out[-len(loops):]:
                    rec["identical"] = same
    meta.update(seed=seed, maze_seconds=maze_seconds, episodes=list(episodes),
                step_functions=list(step_functions), loops=list(loops))
    return {"episodes": out, "meta": meta}
