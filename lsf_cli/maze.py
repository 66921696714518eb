"""`lsf maze surrogate`: the maze stage on a kinematic model of the primitives, for fast study
(experiments/maze_study/surrogate.py, docs/maze.md)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from lsf_cli.errors import OneLineGroup, UsageError


def parse_seeds(text: str) -> list[int]:
    """ "0-19", "3" or "0,4,7-9" → the seeds; UsageError on anything else."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a = int(lo)
            b = int(hi) if hi else a
            if a < 0 or b < a:
                raise ValueError
            seeds += range(a, b + 1)
    except ValueError:
        raise UsageError(f"--seeds {text!r}: give non-negative seeds like 0-19 or 0,3,5-7") \
            from None
    return seeds


@click.group("maze", cls=OneLineGroup)
def maze() -> None:
    """Study the maze stage."""


@maze.command("surrogate")
@click.option("--seeds", default="0-19", show_default=True, help="Seeds: 0-19 or 0,3,5-7.")
@click.option("--from", "from_run", type=click.Path(dir_okay=False, path_type=Path),
              default=None, metavar="RUN.h5",
              help="Fit the kinematic model to this run file's primitives (its subtasks table, "
                   "else each primitive task's last episodes); default: the documented model.")
@click.option("--episodes", type=int, default=500, show_default=True,
              help="Maze episodes per seed (the paper's 500).")
@click.option("--jobs", type=int, default=None, help="Processes (default: the CPU count).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON result to this file.")
def surrogate(seeds: str, from_run: Path | None, episodes: int, jobs: int | None,
              as_json: bool, out: Path | None) -> None:
    """Dyna-MG (as LS-planning configures it) and plain Q(λ) (the same module, no planning)
    on the real maze task, BFs, learners and calibration, with a kinematic model of crawl,
    turn-left and turn-right: median episodes to the first goal and the share of seeds whose
    final greedy evaluations reach the goal in at least 2 of 3."""
    from experiments.maze_study.surrogate import DEFAULT_MODEL, SurrogateSettings, fit_model, study

    seed_list = parse_seeds(seeds)
    if episodes < 1:
        raise UsageError(f"--episodes {episodes} must be at least 1")
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs {jobs} must be at least 1")
    if from_run is not None and not from_run.is_file():
        raise UsageError(f"--from {from_run}: no such run file")
    try:
        model = DEFAULT_MODEL if from_run is None else fit_model(from_run)
    except (OSError, ValueError, KeyError) as e:
        raise UsageError(f"--from {from_run}: {' '.join(str(e).split())}") from None
    n_jobs = jobs or os.cpu_count() or 1
    result = study(seed_list, model=model, settings=SurrogateSettings(episodes=episodes),
                   jobs=min(n_jobs, 2 * len(seed_list)))
    result["command"] = " ".join(["lsf", "maze", "surrogate", "--seeds", seeds]
                                 + (["--from", str(from_run)] if from_run else [])
                                 + ([f"--episodes={episodes}"] if episodes != 500 else []))
    text = json.dumps(result, indent=1)
    if out is not None:
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(text + "\n")
        except OSError as e:
            raise UsageError(f"--out {out}: {e.strerror or e}") from None
    if as_json:
        click.echo(text)
        return
    for lr in ("dyna", "qlambda"):
        r = result[lr]
        click.echo(f"{lr:8s} first goal: median {r['first_goal_median']} episodes "
                   f"({r['never_reached']} of {len(seed_list)} never); final greedy "
                   f"evaluations reach the goal: {r['final_eval_success']:.0%} of seeds")
    click.echo(f"model: {model.source}; {result['wall_s']:.0f} s")
