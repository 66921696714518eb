"""`lsf reproduce`: the paper's ten maze runs on every core (or a Ray cluster), figures, success."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from experiments.config import PRESETS
from lsf_cli.errors import OneLineErrors, UsageError
from robot.sim import STEP_FUNCTIONS

MAX_SEEDS = 10_000


def parse_seeds(text: str) -> list[int]:
    """"0-9", "3", "0,2,5-7" → the seeds in order; ValueError with a one-line reason."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo, dash, hi = part.partition("-")
        if not lo.strip().isdigit() or (dash and not hi.strip().isdigit()):
            raise ValueError(f"--seeds {text!r}: give seeds >= 0 as A-B, N or a comma list "
                             "of them (e.g. 0-9 or 0,3,5-7)")
        a, b = int(lo), int(hi) if dash else int(lo)
        if b < a:
            raise ValueError(f"--seeds {text!r}: the range {part} is empty; write it low-high")
        if len(seeds) + b - a + 1 > MAX_SEEDS:
            raise ValueError(f"--seeds {text!r}: more than {MAX_SEEDS} seeds")
        seeds.extend(range(a, b + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"--seeds {text!r} gives seed {repeated[0]} twice")
    return seeds


@click.command("reproduce", cls=OneLineErrors)
@click.option("--seeds", "seeds_text", default="0-9", show_default=True,
              help="Seeds: a range A-B, a seed, or a comma list of them.")
@click.option("--jobs", type=int, default=None,
              help="Runs at a time on this machine (default: one per core); with --ray "
                   "local, the CPUs of that Ray instance; ignored by a Ray cluster.")
@click.option("--ray", "ray_address", metavar="ADDRESS", default=None,
              help="Send the runs to Ray: auto (the cluster `ray start` set up), HOST:PORT of "
                   "its head, or local (a Ray instance started here). Needs the `ray` extra "
                   "and a file system shared by every node.")
@click.option("--preset", "preset_name", type=click.Choice(PRESETS), default="paper",
              show_default=True)
@click.option("--step-function", type=click.Choice(STEP_FUNCTIONS), default="step",
              show_default=True, help="dWorldStep (faithful) or QuickStep (fast, different).")
@click.option("--episodes", type=int, default=None,
              help="The first N episodes of the sequence (default: the preset's).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("runs"),
              show_default=True, help="Directory of the run files maze-s<seed>.h5 and logs.")
@click.option("--figures", type=click.Path(file_okay=False, path_type=Path),
              default=Path("figures"), show_default=True, help="Directory of the figures.")
def reproduce(seeds_text: str, jobs: int | None, ray_address: str | None, preset_name: str,
              step_function: str, episodes: int | None, out: Path, figures: Path) -> None:
    """Run `lsf run maze` for every seed, all cores busy, then plot them all and print each
    run's maze success: the goal in at least half of its final greedy evaluations (10 after the
    last maze episode, from varied starts; runs made before: 2 of 3), and beside it, labelled,
    the goal touched in one of its last 50 learning episodes.

    Resumable: rerun the same command after a stop; finished runs are skipped and the others
    continue from their checkpoints. Each run writes its episode lines to OUT/maze-s<seed>.log.

    SIGTERM, SIGINT (Ctrl-C) or SIGHUP stop every run after its episode in progress,
    checkpointed, then exit 128 + the signal (143, 130, 129); a second one stops them at once.
    If this process is killed (SIGKILL), its workers stop by themselves, checkpointed.

    A run of the paper preset (4000 episodes) takes many CPU-hours: docs/reproduce.md."""
    from experiments.analysis.plots import plot_runs
    from experiments.parallel.batch import (
        LAST_MAZE,
        RayUnavailable,
        RunsFailed,
        RunsInterrupted,
        run_many,
        success_count,
    )
    from experiments.run.runfile import RecordError
    from experiments.run.runner import RunExists

    try:
        seeds = parse_seeds(seeds_text)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs {jobs} must be at least 1")
    if episodes is not None and episodes < 1:
        raise UsageError(f"--episodes {episodes} must be at least 1")
    if ray_address is not None and not ray_address.strip():
        raise UsageError("--ray needs an address: auto, local or HOST:PORT")
    try:
        paths = run_many(seeds, out, preset_name=preset_name, task="maze", jobs=jobs,
                         ray_address=ray_address, step_function=step_function,
                         episodes=episodes,
                         command=" ".join(["lsf", *sys.argv[1:]]), echo=click.echo)
    except (ValueError, RunExists, RayUnavailable, PermissionError) as e:
        raise UsageError(str(e)) from None
    except RunsInterrupted as e:
        click.echo(f"lsf reproduce: {e}", err=True)
        sys.exit(128 + e.signum)
    except RunsFailed as e:
        raise click.ClickException(str(e)) from None
    except KeyboardInterrupt:
        click.echo("lsf reproduce: interrupted; rerun the same command to resume the runs",
                   err=True)
        sys.exit(130)
    try:
        for path in plot_runs(paths, figures, echo=click.echo):
            click.echo(f"wrote {path}")
    except RecordError as e:
        raise click.ClickException(str(e)) from None
    except OSError as e:
        raise UsageError(f"{figures}: cannot write the figures ({e.strerror or e})") from None
    except KeyboardInterrupt:
        click.echo("lsf reproduce: interrupted while drawing the figures; the runs are done: "
                   "`lsf plot` draws them", err=True)
        sys.exit(130)
    from experiments.analysis.maze_success import maze_success as evaluation_success

    greedy = 0
    for path in paths:
        s = evaluation_success(path)
        greedy += s.success
        click.echo(f"{path}: {s.describe()}")
    click.echo(f"maze success (the goal in at least half of the final greedy evaluations, "
               f"each run by its own rule): {greedy}/{len(paths)}")
    k = success_count(paths, last=LAST_MAZE, echo=click.echo)
    click.echo(f"goal touched in the last {LAST_MAZE} learning episodes (with exploration): "
               f"{k}/{len(paths)}")
