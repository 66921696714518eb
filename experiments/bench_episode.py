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
from typing import Any

import numpy as np

from experiments.bench_sim import metadata
from experiments.config import RunConfig, preset
from lsf.module import EpisodeResult
from robot import cloop
from robot.sim import Simulator, StepReward

EPISODES = ("crawl-scratch-3dof", "crawl-freed-16dof", "maze-planning")
STEP_FUNCTIONS = ("step", "quick")
LOOPS = ("python", "c")
SHARES = ("world_step", "collide", "pd", "reward", "learner", "record", "other")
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
        maze = make_task("maze", cfg.tasks, cfg.maze)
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


# ----------------------------------------------------------------------------- timing
def _python_loop_profiled(sim: Simulator, q_target: Sequence[float], n_steps: int,
                          on_step: Callable[[], None] | None, t: dict[str, float],
                          all_phases: bool) -> None:
    """Simulator.step_control's Python loop (the same operations) with each phase's thread CPU
    time added to ``t``, or only the world step's."""
    if isinstance(on_step, StepReward):
        on_step = on_step.python
    pd = sim.model.pd
    kp, kd, tau_max = pd.kp, pd.kd, pd.tau_max
    loop = tuple((i, angle, rate, add, float(x)) for i, ((angle, rate, add), x)
                 in enumerate(zip(sim._pd_loop, q_target, strict=True)))
    collide, near = sim._space_collide, sim._near
    step, empty = sim._world_step, sim._group_empty
    dt, log, taus, counters = sim.dt, sim._touch_log, sim._taus, sim._counters
    clock, cpu = time.perf_counter, time.thread_time
    ode_s = 0.0
    t0 = t1 = t4 = t5 = 0.0
    for _ in range(n_steps):
        if all_phases:
            t0 = cpu()
        counters[1] = 0
        collide(None, near)
        if all_phases:
            t1 = cpu()
        for i, angle, angle_rate, add_torque, target in loop:
            tau = kp * (target - angle()) - kd * angle_rate()
            if tau > tau_max:
                tau = tau_max
            elif tau < -tau_max:
                tau = -tau_max
            add_torque(tau)
            taus[i] = tau
        t2 = cpu()
        w0 = clock()
        step(dt)
        ode_s += clock() - w0
        t3 = cpu()
        empty()
        log.append(counters[1])
        if all_phases:
            t4 = cpu()
        if on_step is not None:
            on_step()
        t["world_step"] += t3 - t2
        if all_phases:
            t5 = cpu()
            t["collide"] += (t1 - t0) + (t4 - t3)
            t["pd"] += t2 - t1
            t["reward"] += t5 - t4
    sim.physics_steps += n_steps
    sim.time = sim.physics_steps * dt
    sim.ode_seconds += ode_s
    if len(log) > 100_000:
        sim.update_contact_filter()
    sim._check_divergence()


class Profile:
    """Times one episode on ``sim`` (thread CPU time) by wrapping its methods on the instance
    for the episode. ``detailed``: every phase; else the world step only (two clock reads per
    physics step: the least perturbed figure of the time outside the world step)."""

    def __init__(self, sim: Simulator, detailed: bool) -> None:
        self.sim, self.detailed = sim, detailed
        self.t = dict.fromkeys((*SHARES, "in_step_control"), 0.0)
        sim.profile = np.zeros(len(cloop.PROFILE_SLOTS))  # filled by the compiled loop
        sim.profile_all = detailed

    def __enter__(self) -> Profile:
        sim, t, clock = self.sim, self.t, time.thread_time
        step, update, rebuild = (type(sim).step_control, type(sim).update_contact_filter,
                                 type(sim).reset)
        python_loop, detailed = sim.config.loop == "python", self.detailed

        def step_control(q: Any, n: int, on_step: Any = None) -> None:
            t0 = clock()
            if python_loop or sim.loop == "python":
                _python_loop_profiled(sim, q, n, on_step, t, detailed)
            else:
                step(sim, q, n, on_step)
            t["in_step_control"] += clock() - t0

        def update_contact_filter() -> np.ndarray:
            t0 = clock()
            out = update(sim)
            t["other"] += clock() - t0
            return out

        def reset(*args: Any, **kw: Any) -> None:
            t0 = clock()
            rebuild(sim, *args, **kw)
            t["other"] += clock() - t0

        sim.step_control = step_control  # type: ignore[method-assign]
        sim.update_contact_filter = update_contact_filter  # type: ignore[method-assign]
        sim.reset = reset  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        for name in ("step_control", "update_contact_filter", "reset"):
            vars(self.sim).pop(name, None)

    def split(self, total: float) -> dict[str, float]:
        """CPU seconds per share; ``total`` = the episode's CPU time (recording excluded)."""
        t, sim = dict(self.t), self.sim
        inside = t.pop("in_step_control")  # inside Simulator.step_control
        if sim.loop == "c":
            assert sim.profile is not None
            p = dict(zip(cloop.PROFILE_SLOTS, sim.profile.tolist(), strict=True))
            t["world_step"], t["pd"], t["reward"] = p["world_step"], p["pd"], p["reward"]
            t["collide"] = p["collide"] + p["empty"]
        in_loop = t["world_step"] + t["collide"] + t["pd"] + t["reward"]
        t["learner"] = total - inside - t["other"]  # the agent, between physics calls
        t["other"] += inside - in_loop  # plus the loop's own overhead
        return t


def _record_seconds(row: dict[str, Any], directory: Path, cfg: RunConfig) -> float:
    """Append one episode row to a run file and flush it, as the runner does per episode."""
    try:
        from experiments.runfile import Recorder
    except ImportError:  # before experiments/record.py became experiments/runfile.py
        from experiments.record import Recorder  # type: ignore[no-redef]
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
