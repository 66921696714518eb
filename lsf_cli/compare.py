"""`lsf compare`: LS fusion and single-LS agents on one task, over seeds, side by side."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import click

from experiments.config import PRESETS
from lsf_cli.errors import OneLineErrors, UsageError
from robot.sim import STEP_FUNCTIONS


@click.command("compare", cls=OneLineErrors)
@click.argument("task", metavar="TASK")
@click.option("--agents", "agents_text", default="fusion,scratch:3", show_default=True,
              help="Comma-separated agents: fusion, scratch:D (the single-LS agent, D-DoF).")
@click.option("--seeds", "seeds_text", default="0-4", show_default=True,
              help="Seeds: a range A-B, a seed, or a comma list of them.")
@click.option("--episodes", type=int, default=None,
              help="Episodes per run, the same for every agent (default: the preset's).")
@click.option("--preset", "preset_name", type=click.Choice(PRESETS), default="paper",
              show_default=True)
@click.option("--step-function", type=click.Choice(STEP_FUNCTIONS), default="step",
              show_default=True, help="dWorldStep (faithful) or QuickStep (fast, different).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Directory of the run files, their logs, the figure and the tables.")
@click.option("--jobs", type=int, default=None,
              help="Runs at a time on this machine (default: one per core).")
@click.option("--ray", "ray_address", metavar="ADDRESS", default=None,
              help="Send the runs to Ray (auto, HOST:PORT or local), as `lsf reproduce` does.")
@click.option("--fusion-from", "fusion_from", metavar="'GLOB'", default=None,
              help="Take the fusion agent's rows from the first crawl episodes of these run "
                   "files (maze or crawl runs, one per seed; quoted), instead of running it.")
@click.option("--threshold", type=float, default=None,
              help="R for 'episodes to threshold' (default: half the best agent's final mean).")
@click.option("--final", type=int, default=100, show_default=True,
              help="Episodes of the final window of each run.")
@click.option("--window", type=int, default=20, show_default=True,
              help="Episodes of the moving mean (threshold and figure).")
def compare(task: str, agents_text: str, seeds_text: str, episodes: int | None,
            preset_name: str, step_function: str, out: Path, jobs: int | None,
            ray_address: str | None, fusion_from: str | None, threshold: float | None,
            final: int, window: int) -> None:
    """Run every agent on TASK (crawl, turn-left or turn-right) for every seed with the same
    step function and episode budget, then write OUT/compare.png (and .pdf): the seed-mean R
    per episode per agent with a band across seeds; and OUT/compare.md and OUT/compare.json:
    per agent the final R (mean, 95 % CI across seeds), its IQM and the episodes until the
    moving mean of R first exceeds the threshold.

    The runs are the jobs of one pool (--jobs at a time, or Ray), seed-major: fusion s0,
    scratch:3 s0, fusion s1, ...; a comparison stopped early has every agent on the same
    seeds, but for the seed in progress. SIGTERM, SIGINT or SIGHUP stop the runs after their
    episode in progress, checkpointed (exit 143, 130, 129); a failed run exits 1.

    Resumable: rerun the same command after a stop; finished runs are skipped, the others
    continue from their checkpoints.

    With --fusion-from 'GLOB' (crawl only) the fusion agent is not run: its rows are the first
    --episodes crawl episodes of the run files GLOB matches, one per seed (the crawl stage of
    `lsf run maze --seed S` is the fusion crawl run of seed S), complete or not, read only (a
    run still being written may be read); a file of another step function, of other crawl
    settings (preset, any parameter), or with too few crawl episodes is refused, before any
    run, with one line naming it and the difference. OUT/compare.json names the files."""
    from experiments.compare.agents import CompareError, RunsIncomplete, parse_agents, run_agents
    from experiments.compare.curves import load_curves
    from experiments.compare.report import write_outputs
    from experiments.compare.reuse import FUSION, reused_fusion
    from experiments.compare.stats import summarise
    from experiments.parallel.ray_runs import RayUnavailable
    from experiments.run.runner import RunExists
    from lsf_cli.reproduce import parse_seeds

    try:
        agents = parse_agents(agents_text)
        seeds = parse_seeds(seeds_text)
    except ValueError as e:
        raise UsageError(str(e)) from None
    for name, value in (("--jobs", jobs), ("--episodes", episodes), ("--final", final),
                        ("--window", window)):
        if value is not None and value < 1:
            raise UsageError(f"{name} {value} must be at least 1")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; give a directory")
    command = shlex.join(["lsf", *sys.argv[1:]])
    try:
        reused = None if fusion_from is None else reused_fusion(
            fusion_from, task, agents, seeds, preset_name, episodes, step_function)
        for line in reused.describe() if reused is not None else []:
            click.echo(line)
        ran = [a for a in agents if reused is None or a != FUSION]
        paths = run_agents(task, ran, seeds, out, preset_name=preset_name, episodes=episodes,
                           step_function=step_function, jobs=jobs, ray_address=ray_address,
                           command=command, echo=click.echo) if ran else {}
        curves, shared = load_curves(paths)
        if reused is not None:
            curves, shared = reused.merged(agents, curves, shared)
        summary = summarise(curves, shared, threshold, final=final, window=window)
        summary.update(command=command, **(reused.summary() if reused is not None else {}))
        written = write_outputs(curves, summary, out, window=window)
    except (CompareError, RunExists, RayUnavailable, ValueError, PermissionError) as e:
        raise UsageError(" ".join(str(e).split())) from None
    except RunsIncomplete as e:
        click.echo(f"lsf compare: {e}", err=True)
        sys.exit(e.exit_code)
    for path in written:
        click.echo(f"wrote {path}")
    for name, a in summary["agents"].items():
        ci = a["final_R_ci95"]
        ci_text = "" if ci is None else f" [{ci[0]:+.3f}, {ci[1]:+.3f}]"
        click.echo(f"{name:<12} final R {a['final_R_mean']:+.3f}{ci_text}  IQM {a['iqm']:+.3f}"
                   f"  episodes to threshold {a['episodes_to_threshold']}")
