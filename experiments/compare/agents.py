"""`lsf compare`: LS fusion beside single-LS agents on one task, over seeds, with the same budget.

:func:`run_agents` runs every (agent, seed) pair of a task with one preset, step function and
episode budget into ``OUT/<task>-<agent>-s<seed>.h5`` (agent ``fusion`` or ``scratch-<d>dof``)
through the run pool of ``lsf reproduce`` (experiments.parallel.pool, or Ray): resumable the same
way (finished runs are skipped, the others continue from their checkpoints). Then
experiments.compare.curves reads the run files, experiments.compare.stats gives the table (final R
with its 95 % CI, IQM, episodes to a threshold) and experiments.compare.report draws the figure and
writes the files. With ``--fusion-from``, experiments.compare.reuse reads the fusion agent's rows
from the crawl stages of existing runs instead of running it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from experiments.config import PRESETS, PhysicsConfig, RunConfig, preset
from experiments.parallel.jobs import (
    Job,
    JobResult,
    RunStopped,
    WorkerError,
    check_same_run,
    is_finished,
)
from robot.dof import DOF_CONFIGS

Echo = Callable[[str], None]

PRIMITIVE = ("crawl", "turn-left", "turn-right")
#: Config keys that differ between the agents of one comparison (all others must agree).
AGENT_KEYS = ("ls", "dof", "seed")


class CompareError(ValueError):
    """Bad input for a comparison (agents, files, a mix of runs): one line naming the fix."""


# ----------------------------------------------------------------------------- agents
@dataclass(frozen=True)
class Agent:
    """``fusion`` or ``scratch:<d>`` (the single-LS agent on the d-DoF configuration)."""

    ls: str
    dof: int = 3

    @property
    def name(self) -> str:
        return "fusion" if self.ls == "fusion" else f"{self.ls}:{self.dof}"

    @property
    def tag(self) -> str:
        """Its part of a run file's name, as `lsf run`'s default: fusion, scratch-3dof."""
        return "fusion" if self.ls == "fusion" else f"{self.ls}-{self.dof}dof"


def parse_agents(text: str) -> list[Agent]:
    """"fusion,scratch:3,scratch:5" → the agents; CompareError with the fix otherwise."""
    agents = []
    for part in (p.strip() for p in text.split(",")):
        ls, _, dof = part.partition(":")
        if ls == "fusion" and not dof:
            agents.append(Agent("fusion"))
        elif ls == "scratch" and dof.isdigit() and int(dof) in DOF_CONFIGS and int(dof) != 16:
            agents.append(Agent("scratch", int(dof)))
        else:
            raise CompareError(f"--agents {text!r}: {part!r} is not an agent; give fusion or "
                               "scratch:D with D in 3, 4, 5, 6, 7, comma-separated")
    names = [a.name for a in agents]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise CompareError(f"--agents {text!r} names {repeated[0]} twice")
    return agents


@dataclass(frozen=True)
class AgentJob(Job):
    """A pool job (experiments.parallel.jobs.Job) of one agent: the single-LS agent's ``ls`` and
    ``dof`` on top of the seed's run. Its ``key``, as the pool reports it: "fusion s0"."""

    ls: str = "fusion"
    dof: int = 3

    def config(self) -> RunConfig:
        return agent_config(Agent(self.ls, self.dof), self.seed, self.preset_name, self.task,
                            self.episodes, self.step_function)

    @property
    def key(self) -> str:
        return f"{Agent(self.ls, self.dof).name} s{self.seed}"


def agent_config(agent: Agent, seed: int, preset_name: str, task: str, episodes: int | None,
                 step_function: str) -> RunConfig:
    """The run of ``agent`` on seed ``seed`` in a comparison of these options."""
    return preset(preset_name, task=task, episodes=episodes, seed=seed, ls=agent.ls,
                  dof=agent.dof, physics=PhysicsConfig(step_function=step_function))


def run_file(out_dir: Path, task: str, agent: Agent, seed: int) -> Path:
    return Path(out_dir) / f"{task}-{agent.tag}-s{seed}.h5"


# ----------------------------------------------------------------------------- running
class _Tracker:
    """The runs of every agent as one pool reports them (experiments.parallel.pool.Tracker), each by
    its job's key ("scratch:3 s1")."""

    def __init__(self, jobs: Sequence[AgentJob], echo: Echo) -> None:
        self.echo = echo
        self.jobs = {job.key: job for job in jobs}
        self.failures: list[str] = []
        self._stopped: list[str] = []

    @property
    def stopped(self) -> list[str]:
        """The stopped and the not started runs, in the pool's order."""
        order = list(self.jobs)
        return sorted(self._stopped, key=order.index)

    def started(self, key: str) -> None:
        self.echo(f"{key}: started ({self.jobs[key].log})")

    def not_started(self, keys: Sequence[str]) -> None:
        self._stopped += keys

    def finished(self, key: str, result: Callable[[], JobResult]) -> None:
        try:
            res = result()
        except RunStopped:
            self._stopped.append(key)
            self.echo(f"{key}: stopped, checkpointed")
            return
        except Exception as e:  # the run's error, or its worker's death
            kind = "" if isinstance(e, WorkerError) else f"{type(e).__name__}: "
            first = (str(e).strip().splitlines() or [""])[0]
            self.failures.append(f"{key} failed: {kind}{first} (see {self.jobs[key].log})")
            self.echo(self.failures[-1])
            return
        self.echo(f"{key}: done, {res.episodes} episodes in {res.wall_s:.0f} s: {res.path}")

    def maybe_status(self) -> None:
        pass  # each run's log has its per-episode lines


class RunsIncomplete(RuntimeError):
    """Some runs failed or were stopped; the others are done. Rerunning resumes them."""

    def __init__(self, message: str, interrupted: bool, exit_code: int = 1) -> None:
        super().__init__(message)
        self.interrupted = interrupted
        self.exit_code = exit_code  # 128 + the stop signal's number when stopped, else 1


def run_agents(
    task: str,
    agents: Sequence[Agent],
    seeds: Sequence[int],
    out_dir: Path,
    preset_name: str = "paper",
    episodes: int | None = None,
    step_function: str = "step",
    jobs: int | None = None,
    ray_address: str | None = None,
    checkpoint_every: int = 10,
    command: str = "",
    echo: Echo = print,
) -> dict[str, list[Path]]:
    """Run every (agent, seed) pair as one pool (``jobs`` at a time, or on Ray), skipping
    finished runs, seed-major (fusion s0, scratch:3 s0, fusion s1, ...: the cores stay busy
    across agents, and a comparison stopped early has every agent on the same seeds, but for
    the seed in progress); the run files per agent name, in the order of ``seeds``. Raises
    CompareError / ValueError before any run on bad input, RunsIncomplete after the runs if
    some failed or stopped."""
    from experiments.parallel.pool import run_pool
    from experiments.parallel.ray_runs import ray_connect, ray_module, run_ray
    from experiments.parallel.stopping import StopSignals

    if task not in PRIMITIVE:
        raise CompareError(f"task {task!r}: compare runs one stage, crawl, turn-left or "
                           "turn-right")
    if preset_name not in PRESETS:
        raise CompareError(f"--preset {preset_name!r} is unknown; use one of "
                           f"{', '.join(PRESETS)}")
    if not agents or not seeds:
        raise CompareError("give at least one agent and one seed")
    out_dir = Path(out_dir).resolve()
    paths: dict[str, list[Path]] = {
        agent.name: [run_file(out_dir, task, agent, seed) for seed in seeds] for agent in agents}
    todo: list[AgentJob] = []
    for seed in seeds:  # seed-major: a comparison stopped early has every agent on its seeds
        for agent in agents:
            path = run_file(out_dir, task, agent, seed)
            job = AgentJob(seed, str(path), preset_name, task, episodes, step_function,
                           checkpoint_every, command or f"lsf compare {task}", agent.ls,
                           agent.dof)
            config = job.config()  # ValueError on a bad budget
            check_same_run(path, config)  # a foreign run in the way: ValueError, nothing run
            if not is_finished(path, config):
                todo.append(job)
    n_all = len(agents) * len(seeds)
    echo(f"{n_all} runs of {task} ({len(agents)} agents x {len(seeds)} seeds, preset "
         f"{preset_name}, {step_function}, {episodes or 'preset'} episodes): "
         f"{n_all - len(todo)} finished, {len(todo)} to run; run files and logs in {out_dir}")
    if not todo:
        return paths
    out_dir.mkdir(parents=True, exist_ok=True)
    stop = StopSignals()
    tracker = _Tracker(todo, echo)
    connected = ray_connect(ray_address, jobs) if ray_address is not None else False
    try:
        with stop.installed():
            if ray_address is not None:
                run_ray(todo, tracker, stop)
            else:
                run_pool(todo, min(jobs or os.cpu_count() or 1, len(todo)), tracker, stop)
    finally:
        if connected:
            ray_module().shutdown()
    failures, stopped = tracker.failures, tracker.stopped
    if failures or stopped:
        parts = failures + ([f"{', '.join(stopped)} stopped, checkpointed"] if stopped else [])
        interrupted = bool(stopped) and not failures
        raise RunsIncomplete("; ".join(parts) + "; rerun the same command to resume them",
                             interrupted, (stop.exit_code if stop.count else 130)
                             if interrupted else 1)
    return paths
