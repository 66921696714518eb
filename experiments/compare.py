"""`lsf compare`: LS fusion beside single-LS agents on one task, over seeds, with the same budget.

:func:`run_agents` runs every (agent, seed) pair of a task with one preset, step function and
episode budget into ``OUT/<task>-<agent>-s<seed>.h5`` (agent ``fusion`` or ``scratch-<d>dof``)
through the run pool of ``lsf reproduce`` (experiments.pool, or Ray): resumable the same way
(finished runs are skipped, the others continue from their checkpoints). :func:`load_curves`
reads the run files, refusing a mix as `lsf plot` does (experiments.runsets.check_comparable)
and runs whose configs differ in anything but the agent and the seed (e.g. the budget);
:func:`summarise` gives, per agent, over its seeds:

- ``final_R_mean``: the mean over seeds of each seed's mean R over its last ``final`` (100)
  episodes; ``final_R_ci95``: a 95 % confidence interval of it across seeds, a percentile
  bootstrap of the seeds from :data:`BOOTSTRAP_FROM` (5) seeds on, Student's t below that
  (``ci_method`` says which; none with one seed);
- ``iqm``: the interquartile mean (25 % trimmed on each side) of all final-window R values of
  all seeds;
- ``episodes_to_threshold``: episodes until the ``window`` (20)-episode moving mean of the
  seed-mean R first exceeds the threshold (default: half the best agent's ``final_R_mean``),
  counted from the first full window; None if it never does; per seed as well.

:func:`make_figure` draws the seed-mean R per episode (a trailing moving mean of ``window``
episodes) per agent with a band across seeds: the 95 % bootstrap CI of the mean from 5 seeds
on, the min–max range of the seeds below that, labelled as such.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from experiments.config import PRESETS, PhysicsConfig, RunConfig, preset
from experiments.jobs import Job, JobResult, RunStopped, WorkerError, check_same_run, is_finished
from experiments.runfile import RecordError, read_config, read_table
from robot.dof import DOF_CONFIGS

Echo = Callable[[str], None]

PRIMITIVE = ("crawl", "turn-left", "turn-right")
FINAL = 100  # episodes of the final window
WINDOW = 20  # episodes of the moving mean (threshold, figure)
BOOTSTRAP_FROM = 5  # seeds from which the band and the CI are bootstrapped
BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0  # the bootstrap's own generator: the same files give the same figures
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
    """A pool job (experiments.jobs.Job) of one agent: the single-LS agent's ``ls`` and
    ``dof`` on top of the seed's run."""

    ls: str = "fusion"
    dof: int = 3

    def config(self) -> RunConfig:
        return preset(self.preset_name, task=self.task, episodes=self.episodes, seed=self.seed,
                      ls=self.ls, dof=self.dof,
                      physics=PhysicsConfig(step_function=self.step_function))


def run_file(out_dir: Path, task: str, agent: Agent, seed: int) -> Path:
    return Path(out_dir) / f"{task}-{agent.tag}-s{seed}.h5"


# ----------------------------------------------------------------------------- running
class _Tracker:
    """One agent's runs as the pool reports them (experiments.pool.Tracker)."""

    def __init__(self, agent: Agent, jobs: Sequence[Job], echo: Echo) -> None:
        self.agent, self.echo = agent, echo
        self.jobs = {job.seed: job for job in jobs}
        self.failures: list[str] = []
        self.stopped: list[str] = []

    def started(self, seed: int) -> None:
        self.echo(f"{self.agent.name} s{seed}: started ({self.jobs[seed].log})")

    def not_started(self, seeds: Sequence[int]) -> None:
        self.stopped += [f"{self.agent.name} s{s}" for s in seeds]

    def finished(self, seed: int, result: Callable[[], JobResult]) -> None:
        label = f"{self.agent.name} s{seed}"
        try:
            res = result()
        except RunStopped:
            self.stopped.append(label)
            self.echo(f"{label}: stopped, checkpointed")
            return
        except Exception as e:  # the run's error, or its worker's death
            kind = "" if isinstance(e, WorkerError) else f"{type(e).__name__}: "
            first = (str(e).strip().splitlines() or [""])[0]
            self.failures.append(f"{label} failed: {kind}{first} (see {self.jobs[seed].log})")
            self.echo(self.failures[-1])
            return
        self.echo(f"{label}: done, {res.episodes} episodes in {res.wall_s:.0f} s: {res.path}")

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
    """Run every (agent, seed) pair (``jobs`` at a time, or on Ray), skipping finished runs;
    the run files per agent name. Raises CompareError / ValueError before any run on bad
    input, RunsIncomplete after the runs if some failed or stopped."""
    from experiments.pool import run_pool
    from experiments.ray_runs import ray_connect, ray_module, run_ray
    from experiments.stopping import StopSignals

    if task not in PRIMITIVE:
        raise CompareError(f"task {task!r}: compare runs one stage, crawl, turn-left or "
                           "turn-right")
    if preset_name not in PRESETS:
        raise CompareError(f"--preset {preset_name!r} is unknown; use one of "
                           f"{', '.join(PRESETS)}")
    if not agents or not seeds:
        raise CompareError("give at least one agent and one seed")
    out_dir = Path(out_dir).resolve()
    batches: list[tuple[Agent, list[AgentJob]]] = []
    paths: dict[str, list[Path]] = {}
    for agent in agents:
        todo = []
        for seed in seeds:
            path = run_file(out_dir, task, agent, seed)
            job = AgentJob(seed, str(path), preset_name, task, episodes, step_function,
                           checkpoint_every, command or f"lsf compare {task}", agent.ls,
                           agent.dof)
            config = job.config()  # ValueError on a bad budget
            check_same_run(path, config)  # a foreign run in the way: ValueError, nothing run
            if not is_finished(path, config):
                todo.append(job)
            paths.setdefault(agent.name, []).append(path)
        batches.append((agent, todo))
    n_todo = sum(len(t) for _, t in batches)
    n_all = len(agents) * len(seeds)
    echo(f"{n_all} runs of {task} ({len(agents)} agents x {len(seeds)} seeds, preset "
         f"{preset_name}, {step_function}, {episodes or 'preset'} episodes): {n_all - n_todo} "
         f"finished, {n_todo} to run; run files and logs in {out_dir}")
    if not n_todo:
        return paths
    out_dir.mkdir(parents=True, exist_ok=True)
    stop = StopSignals()
    trackers: list[_Tracker] = []
    connected = ray_connect(ray_address, jobs) if ray_address is not None else False
    try:
        with stop.installed():
            for agent, todo in batches:
                if not todo:
                    continue
                tracker = _Tracker(agent, todo, echo)
                trackers.append(tracker)
                if stop.count:
                    tracker.not_started([j.seed for j in todo])
                elif ray_address is not None:
                    run_ray(todo, tracker, stop)  # type: ignore[arg-type]
                else:
                    workers = min(jobs or os.cpu_count() or 1, len(todo))
                    run_pool(todo, workers, tracker, stop)  # type: ignore[arg-type]
    finally:
        if connected:
            ray_module().shutdown()
    failures = [f for t in trackers for f in t.failures]
    stopped = [s for t in trackers for s in t.stopped]
    if failures or stopped:
        parts = failures + ([f"{', '.join(stopped)} stopped, checkpointed"] if stopped else [])
        interrupted = bool(stopped) and not failures
        raise RunsIncomplete("; ".join(parts) + "; rerun the same command to resume them",
                             interrupted, (stop.exit_code if stop.count else 130)
                             if interrupted else 1)
    return paths


# ----------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class Curves:
    """R per episode of one agent's runs: ``R[s, e]`` for seed ``seeds[s]``, episode e."""

    agent: str
    seeds: tuple[int, ...]
    R: np.ndarray


def _comparable(config: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config.items() if k not in AGENT_KEYS}


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = _first_difference(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
            if d:
                return d
        return ""
    return "" if a == b else f"{prefix} ({a!r} vs {b!r})"


def load_curves(paths: dict[str, Sequence[Path]]) -> tuple[list[Curves], dict[str, Any]]:
    """Each agent's R curves and the configuration the runs share; CompareError (one line) for
    an unreadable file, a run that is not finished, or runs that differ in anything but the
    agent and the seed (step function, preset, task, budget, any parameter)."""
    from experiments.runsets import MixedRuns, check_comparable

    try:  # other step functions, presets or tasks, or one run twice: as `lsf plot` refuses
        check_comparable([p for files in paths.values() for p in files])
    except MixedRuns as e:
        raise CompareError(f"mixed runs: {e}".replace(", or add --allow-mixed", "")) from None
    except (OSError, ValueError):
        pass  # an unreadable file: its one-line error below
    shared: dict[str, Any] | None = None
    first: Path | None = None
    curves = []
    for agent, files in paths.items():
        rows, seeds = [], []
        for path in files:
            try:
                config = read_config(path)
                table = read_table(path)
            except (RecordError, OSError, KeyError, ValueError) as e:
                raise CompareError(str(e).splitlines()[0] if str(e) else f"{path}: unreadable"
                                   ) from None
            if shared is None:
                shared, first = _comparable(config), path
            else:
                diff = _first_difference(shared, _comparable(config))
                if diff:
                    raise CompareError(f"mixed runs: {path} and {first} differ in {diff}; "
                                       "compare runs made with the same options only")
            n = int(config.get("episodes", 0))
            if len(table) != n:
                raise CompareError(f"{path}: {len(table)} of {n} episodes done; finish it "
                                   "first (rerun `lsf compare` with the same options)")
            rows.append(np.asarray(table["R"], dtype=float))
            seeds.append(int(config.get("seed", -1)))
        curves.append(Curves(agent, tuple(seeds), np.vstack(rows)))
    return curves, shared or {}


# ----------------------------------------------------------------------------- statistics
def moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` episodes along the last axis: entry e averages episodes
    e-window+1 … e (fewer at the start); same shape as ``x``."""
    x = np.asarray(x, dtype=float)
    c = np.cumsum(x, axis=-1)
    out = c.copy()
    out[..., window:] = c[..., window:] - c[..., :-window]
    counts = np.minimum(np.arange(1, x.shape[-1] + 1), window)
    return out / counts


def bootstrap_ci(samples: np.ndarray, n_boot: int = BOOTSTRAP_SAMPLES,
                 seed: int = BOOTSTRAP_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Percentile 95 % bootstrap CI of the mean over axis 0 (seeds), for every column."""
    samples = np.asarray(samples, dtype=float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(samples), size=(n_boot, len(samples)))
    means = samples[idx].mean(axis=1)
    return np.percentile(means, 2.5, axis=0), np.percentile(means, 97.5, axis=0)


def mean_ci(values: np.ndarray) -> tuple[list[float] | None, str]:
    """95 % CI of the mean of per-seed values, and how it was made."""
    values = np.asarray(values, dtype=float)
    n = len(values)
    if n < 2:
        return None, "none (one seed)"
    if n >= BOOTSTRAP_FROM:
        lo, hi = bootstrap_ci(values[:, None])
        return [float(lo[0]), float(hi[0])], f"percentile bootstrap over {n} seeds"
    from scipy import stats

    half = float(stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n))
    m = float(values.mean())
    return [m - half, m + half], f"Student's t over {n} seeds"


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed on each side)."""
    from scipy import stats

    return float(stats.trim_mean(np.ravel(values), 0.25))


def episodes_to(R: np.ndarray, threshold: float, window: int = WINDOW) -> int | None:
    """Episodes until the ``window``-episode moving mean of ``R`` first exceeds ``threshold``
    (a count: the episode at the window's end, 1-based), None if it never does. The moving
    mean starts once ``window`` episodes exist (all of them, in a shorter run)."""
    R = np.asarray(R, dtype=float)
    w = min(window, len(R))
    smooth = moving_mean(R, w)[w - 1:]
    hit = np.nonzero(smooth > threshold)[0]
    return int(hit[0]) + w if len(hit) else None


def summarise(curves: Sequence[Curves], shared: dict[str, Any], threshold: float | None = None,
              final: int = FINAL, window: int = WINDOW) -> dict[str, Any]:
    """The comparison table (see the module docstring), as a JSON-ready dict."""
    if final < 1 or window < 1:
        raise CompareError(f"--final {final} and --window {window} must be at least 1")
    agents: dict[str, dict[str, Any]] = {}
    for c in curves:
        tail = c.R[:, -final:]
        per_seed = tail.mean(axis=1)
        ci, how = mean_ci(per_seed)
        agents[c.agent] = {"final_R_mean": float(per_seed.mean()), "final_R_ci95": ci,
                           "ci_method": how, "iqm": iqm(tail),
                           "final_R_per_seed": per_seed.tolist()}
    if threshold is None:
        threshold = 0.5 * max(a["final_R_mean"] for a in agents.values())
    for c in curves:
        a = agents[c.agent]
        a["episodes_to_threshold"] = episodes_to(c.R.mean(axis=0), threshold, window)
        a["episodes_to_threshold_per_seed"] = [episodes_to(r, threshold, window) for r in c.R]
    episodes = int(curves[0].R.shape[1]) if curves else 0
    return {
        "task": shared.get("task"),
        "agents": agents,
        "seeds": sorted({s for c in curves for s in c.seeds}),
        "episodes": episodes,
        "step_function": shared.get("physics", {}).get("step_function"),
        "preset": shared.get("preset"),
        "threshold": threshold,
        "final_window": min(final, episodes),
        "moving_mean_window": window,
    }


# ----------------------------------------------------------------------------- writing
def make_figure(curves: Sequence[Curves], summary: dict[str, Any],
                window: int = WINDOW) -> Figure:
    """Seed-mean R per episode (trailing mean of ``window``) per agent, with a band across
    seeds (95 % bootstrap CI of the mean from 5 seeds on, else the seeds' min–max)."""
    fig = Figure(figsize=(8.0, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for k, c in enumerate(curves):
        smooth = moving_mean(c.R, window)
        episodes = np.arange(1, smooth.shape[1] + 1)
        n = len(c.seeds)
        if n >= BOOTSTRAP_FROM:
            lo, hi = bootstrap_ci(smooth)
            band = "95% bootstrap CI"
        else:
            lo, hi = smooth.min(axis=0), smooth.max(axis=0)
            band = "min-max"
        colour = f"C{k}"
        ax.plot(episodes, smooth.mean(axis=0), "-", color=colour, lw=1.2, gid=f"mean:{c.agent}",
                label=f"{c.agent} (mean of {n} seeds; band: {band})")
        if n > 1:
            ax.fill_between(episodes, lo, hi, color=colour, alpha=0.2, lw=0,
                            gid=f"band:{c.agent}")
    ax.axhline(summary["threshold"], color="0.5", ls=":", lw=0.8, gid="threshold",
               label=f"threshold {summary['threshold']:.3g}")
    ax.set(xlabel="Episode", ylabel=f"R = Σr/T ({window}-episode moving mean)",
           title=f"{summary['task']}: {len(summary['seeds'])} seeds, {summary['episodes']} "
                 f"episodes, step function {summary['step_function']}")
    ax.legend(loc="best", fontsize="small")
    return fig


def _fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:+.3f}"


def markdown(summary: dict[str, Any]) -> str:
    """The table as Markdown."""
    f, w = summary["final_window"], summary["moving_mean_window"]
    lines = [
        f"# {summary['task']}: {', '.join(summary['agents'])}",
        "",
        f"Seeds {', '.join(map(str, summary['seeds']))}; {summary['episodes']} episodes each; "
        f"preset {summary['preset']}; step function {summary['step_function']}; threshold "
        f"{summary['threshold']:.4g} (episodes until the {w}-episode moving mean of the "
        "seed-mean R first exceeds it).",
        "",
        f"| agent | final-{f} R, mean over seeds | 95 % CI | CI method | IQM (final {f}) | "
        "episodes to threshold |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, a in summary["agents"].items():
        ci = a["final_R_ci95"]
        ci_text = "—" if ci is None else f"[{ci[0]:+.3f}, {ci[1]:+.3f}]"
        reach = a["episodes_to_threshold"]
        lines.append(f"| {name} | {_fmt(a['final_R_mean'])} | {ci_text} | {a['ci_method']} | "
                     f"{_fmt(a['iqm'])} | {'not reached' if reach is None else reach} |")
    return "\n".join(lines) + "\n"


def write_outputs(curves: Sequence[Curves], summary: dict[str, Any], out_dir: Path,
                  window: int = WINDOW) -> list[Path]:
    """compare.png, compare.pdf, compare.md and compare.json in ``out_dir``."""
    from experiments.plots import save_figure

    out_dir = Path(out_dir)
    written = save_figure(make_figure(curves, summary, window), out_dir, "compare")
    md, js = out_dir / "compare.md", out_dir / "compare.json"
    md.write_text(markdown(summary))
    js.write_text(json.dumps(summary, indent=2) + "\n")
    return [*written, md, js]
