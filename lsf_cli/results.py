"""`lsf plot` (the paper's Figs. 4–7 from run files) and `lsf show` (a run's summary)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
import numpy as np

from lsf_cli.errors import UsageError

if TYPE_CHECKING:
    from experiments.analysis.plots import Run

FIGURES = ("4", "5", "6", "7")  # experiments.analysis.plots.FIGURES (imported by `lsf plot` only)

LAST_N = 10  # "last R": the mean of R over a task's last 10 episodes


def _first_seen(values: np.ndarray) -> list[str]:
    """Distinct values in order of first appearance."""
    _, first = np.unique(values, return_index=True)
    return [str(values[i]) for i in sorted(first)]


def task_lines(run: Run) -> list[str]:
    """Per task: its episodes and the mean R of its last episodes (chained ones apart)."""
    tasks, chained = run.tasks, run.episodes["chained"]
    lines = []
    for task in _first_seen(tasks):
        mine = tasks == task
        R = run.episodes["R"][mine & ~chained]  # chained episodes: docs/maze.md §11
        last = R[-LAST_N:]
        n_chained = int(np.count_nonzero(chained[mine]))
        lines.append(f"  {task:<12} {int(np.count_nonzero(mine)):>6} episodes   "
                     + (f"last R {last.mean():+.4f} (mean of the last {len(last)}"
                        if len(last) else "last R - (none")
                     + (f" not chained; {n_chained} chained)" if n_chained else ")"))
    return lines or ["  (no episodes yet)"]


def module_lines(run: Run) -> list[str]:
    """Behavior modules by LS: alive (in the pool) and removed."""
    mods = run.modules
    if not len(mods):
        return ["  (no modules)"]
    ls = mods["ls"].astype(str)
    lines = []
    for name in _first_seen(ls):
        mine = mods[ls == name]
        alive = int(np.count_nonzero(mine["removed"] == -1))
        lines.append(f"  {name:<12} {len(mine):>4} ({alive} alive, {len(mine) - alive} removed)")
    return lines


def _stages(config: dict) -> str:
    stages = config.get("stages") or []
    return ", ".join(f"{t} {n}" for t, n in stages) or "?"


def schedule_line(config: dict) -> str:
    """The primitive schedule (docs/maze.md §11); runs made before it: sequential."""
    sched = config.get("schedule") or {}
    if sched.get("primitive_schedule", "sequential") != "mixed":
        return "schedule       sequential (the paper's: every primitive episode lying)"
    return (f"schedule       mixed (chained: {sched.get('mixed_share')} of each later primitive "
            f"stage, segments of {sched.get('chain_segment')} s)")


def _attr_json(attrs: dict, name: str) -> Any:
    raw = attrs.get(name)
    try:
        return json.loads(raw) if raw is not None else None
    except (TypeError, ValueError):
        return None


def calibration_lines(attrs: dict) -> list[str]:
    """The maze's calibrated subtask durations and the figures they came from."""
    cal = _attr_json(attrs, "calibration")
    if not cal:
        return []
    lines = ["calibration    (maze subtask durations, fixed for the run)"]
    for entry in cal if isinstance(cal, list) else [cal]:
        lines.append("  " + "  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                      for k, v in sorted(entry.items())))
    return lines


def evaluation_lines(path: Path) -> list[str]:
    """The final greedy evaluations of the maze and the run's maze success."""
    from experiments.analysis.maze_success import maze_success
    from experiments.run.runfile import read_table

    evals = read_table(path, "evaluations")
    if not len(evals):
        return []
    points = len(np.unique(evals["episode"]))
    return [f"maze success   {maze_success(path).describe()} ({points} evaluation points)"]


def arithmetic_lines(attrs: dict) -> list[str]:
    """The arithmetic fingerprint(s) the run spans (experiments.run.runfile.arithmetic)."""
    from experiments.run.runfile.arithmetic import span_lines

    spans = span_lines(attrs)
    return [f"arithmetic     {spans[0]}", *(f"               {s}" for s in spans[1:])]


def summary_lines(run: Run) -> list[str]:
    """`lsf show`'s text for one run."""
    from experiments.run.status import run_status

    attrs = run.attrs
    config = run.config
    configured = config.get("episodes", "?")
    branch = _attr_json(attrs, "branch")
    lines = [
        f"run file       {run.path}",
        f"status         {run_status(run.path)}",
        f"command        {attrs.get('command', '?')}",
        f"preset         {config.get('preset', '?')}",
        f"sequence       {_stages(config)}",
        f"LS             {config.get('ls', '?')}"
        + (f" (DoF {config.get('dof')})" if config.get("ls") == "scratch" else ""),
        schedule_line(config),
        f"step function  {attrs.get('step_function') or '?'}",
        f"git commit     {attrs.get('git_commit', '?')}",
        f"seed           {config.get('seed', '?')}",
        f"episodes       {len(run.episodes)} done / {configured} configured",
    ]
    if isinstance(branch, dict):
        lines.append(f"branched from  {branch.get('source')} at episode "
                     f"{branch.get('from_episode')} (its seed {branch.get('source_seed')})")
    lines += arithmetic_lines(attrs)
    lines += ["tasks", *task_lines(run), "modules by LS", *module_lines(run)]
    lines += calibration_lines(attrs) + evaluation_lines(run.path)
    if run.pose_episodes:
        lines.append(f"poses          episodes {', '.join(map(str, run.pose_episodes))}")
    return lines


def _load(path: Path) -> Run:
    from experiments.analysis.plots import load_run
    from experiments.run.runfile import RecordError

    try:
        return load_run(path)
    except RecordError as e:
        raise UsageError(str(e)) from None


@click.command("plot")
@click.argument("runs", metavar="RUN.h5...", nargs=-1, required=True,
                type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("figures"),
              show_default=True, help="Directory of the figures (PNG and PDF).")
@click.option("--fig", "figs", multiple=True, type=click.Choice(FIGURES),
              help="A figure to make (repeatable); default: every figure the files support.")
@click.option("--gif", is_flag=True, help="Also animate Fig. 7's poses (needs pillow).")
@click.option("--allow-mixed", is_flag=True,
              help="Draw runs of other step functions, presets or tasks (or one run twice) "
                   "together; every title then says MIXED and how.")
def plot(runs: tuple[Path, ...], out: Path, figs: tuple[str, ...], gif: bool,
         allow_mixed: bool) -> None:
    """Draw the paper's figures 4-7 (PNG and PDF) from run files.

    Fig 4: learning curves of the first five runs; Fig 5: the first run's learning curve and
    module transitions; Fig 6: the mean return over the runs; Fig 7: snapshots of the last
    recorded poses (if any run recorded poses). Every title names the preset, the step
    function and the runs' seeds. Runs of different step functions, presets or tasks, and one
    run given twice, are refused (one line naming the two files) unless --allow-mixed."""
    from experiments.analysis.plots import MixedRuns, plot_runs
    from experiments.run.runfile import RecordError

    try:
        written = plot_runs(runs, out, figs or FIGURES, gif=gif, echo=click.echo,
                            allow_mixed=allow_mixed)
    except (RecordError, MixedRuns) as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"{out}: cannot write the figures ({e.strerror or e})") from None
    if not written:
        raise UsageError("nothing to plot: the run files have no episodes (or poses)")
    for path in written:
        click.echo(f"wrote {path}")


@click.command("show")
@click.argument("run_file", metavar="F.h5", type=click.Path(dir_okay=False, path_type=Path))
def show(run_file: Path) -> None:
    """Summarise a run file: its status (complete, running, interrupted, inconsistent), preset, task
    sequence, LS, primitive schedule, step function, tasks with their last R, modules by LS,
    and for the maze the calibrated subtask durations and the maze success."""
    from experiments.run import checkpoint

    if not run_file.is_file() and not run_file.is_dir() and checkpoint.exists(run_file):
        from experiments.run.status import run_status

        click.echo(f"run file       {run_file} (missing)")
        click.echo(f"status         {run_status(run_file)}")
        return
    try:
        run = _load(run_file)
    except UsageError:
        if not checkpoint.exists(run_file):
            raise
        from experiments.run.status import run_status

        click.echo(f"run file       {run_file} (unreadable)")
        click.echo(f"status         {run_status(run_file)}")
        return
    for line in summary_lines(run):
        click.echo(line)
