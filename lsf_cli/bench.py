"""`lsf bench`: benchmarks (the simulator against its pure-C anchor)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click


class BenchCliError(click.ClickException):
    """One line naming the problem; exit code 2."""

    exit_code = 2


@click.group()
def bench() -> None:
    """Benchmarks."""


def _table(results: dict) -> list[str]:
    lines = [
        f"{'scenario':<10}{'step fn':<8}{'python µs':>10}{'C µs':>9}{'ratio':>7}"
        f"{'CPU ratio':>10}{'Py loop µs':>11}{'ratio':>7}{'contacts':>10}  identical"
    ]
    for name, rec in results["scenarios"].items():
        for fn in ("step", "quick"):
            if fn not in rec:
                continue
            r = rec[fn]
            same = "yes" if r["identical"] else "NO"
            loop = (f"{r['python_loop_us']:>11.1f}{r['python_loop_ratio']:>7.3f}"
                    if "python_loop_us" in r else f"{'-':>11}{'-':>7}")
            lines.append(
                f"{name:<10}{fn:<8}{r['python_us']:>10.1f}{r['c_us']:>9.1f}{r['ratio']:>7.3f}"
                f"{r['ratio_cpu']:>10.3f}{loop}{r['contacts']:>10.2f}  {same}"
            )
        soq = rec.get("step_over_quick")
        if soq:
            lines.append(
                f"{name:<10}step/quick: python {soq['python']:.2f}x, C {soq['c']:.2f}x"
            )
    bar = results["meta"]["bar"]
    verdict = "met" if bar["met"] else "NOT met"
    cpu = "met" if bar["met_cpu"] else "NOT met"
    fastest = "met" if bar.get("met_min") else "NOT met"
    lines.append(
        f"bar python/C <= {bar['max_step_ratio']} ({results['meta'].get('loop', '?')} loop, "
        f"every scenario and step function): {verdict} (CPU time: {cpu}; fastest runs: "
        f"{fastest})"
    )
    return lines


def _write_json(path: Path, results: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    os.replace(tmp, path)


@bench.command("sim")
@click.option("--seconds", type=float, default=10.0, show_default=True,
              help="Simulated seconds timed per run (after a warm-up of --warmup s).")
@click.option("--repeats", type=int, default=3, show_default=True,
              help="Python/C pairs per scenario and step function.")
@click.option("--warmup", type=float, default=0.2, show_default=True,
              help="Simulated seconds run before timing.")
@click.option("--scenario", "scenarios", multiple=True,
              type=click.Choice(["lying", "flailing", "crawling"]),
              help="Only this scenario (repeatable); default: all three.")
@click.option("--seed", type=int, default=0, show_default=True, help="Scenario seed.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON results here (make bench: bench/results/sim.json).")
def bench_sim(
    seconds: float, repeats: int, warmup: float, scenarios: tuple[str, ...], seed: int,
    as_json: bool, out: Path | None,
) -> None:
    """µs per physics step of the Python simulator and of the pure-C driver (bench/sim_c.c),
    three scenarios, dWorldStep and QuickStep(20); runs interleaved, ratios pair by pair."""
    if not 0 < seconds <= 3600:
        raise BenchCliError(f"--seconds {seconds:g} must be in (0, 3600]")
    if repeats < 1:
        raise BenchCliError(f"--repeats {repeats} must be at least 1")
    if warmup < 0:
        raise BenchCliError(f"--warmup {warmup:g} must be >= 0")
    from experiments.bench.c_driver import BenchError
    from experiments.bench.scenarios import SCENARIOS
    from experiments.bench.sim import run_benchmark

    def progress(line: str) -> None:
        click.echo(line, err=True)

    try:
        results = run_benchmark(
            seconds, repeats, scenarios or SCENARIOS, warmup_seconds=warmup, seed=seed,
            progress=progress,
        )
    except BenchError as e:
        raise BenchCliError(str(e)) from None
    if out is not None:
        try:
            _write_json(out, results)
        except OSError as e:
            raise BenchCliError(f"cannot write {out}: {e.strerror}") from None
    if as_json:
        click.echo(json.dumps(results, indent=2))
    else:
        click.echo("\n".join(_table(results)))
    if out is not None:
        click.echo(f"results written to {out}", err=True)


@bench.command("learn")
@click.argument("run_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--window", type=int, default=50, show_default=True,
              help="Episodes averaged at each end (first/last).")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="JSON to write; the learning-curve PNG goes beside it.")
def bench_learn(run_file: Path, window: int, out: Path | None) -> None:
    """Summarise a learning run (single-LS agent) as JSON plus a learning-curve PNG."""
    from experiments.bench.learn import plot_curve, summarize
    from experiments.run.runfile import RecordError

    if window < 1:
        raise BenchCliError(f"--window {window} must be at least 1")
    try:
        summary = summarize(run_file, window)
    except RecordError as e:
        raise BenchCliError(str(e)) from None
    for warning in summary["warnings"]:
        click.echo(f"warning: {warning}", err=True)
    if out is not None:
        summary["curve_png"] = str(out.with_suffix(".png"))
        _write_json(out, summary)
        plot_curve(run_file, out.with_suffix(".png"))
    click.echo(json.dumps(summary, indent=2))


@bench.command("maze")
@click.argument("run_file", metavar="RUN.h5", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--window", type=int, default=100, show_default=True,
              help="Episodes averaged at each end (first/last) of every stage.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON here; the PNG of R over the sequence goes beside it.")
def bench_maze(run_file: Path, window: int, as_json: bool, out: Path | None) -> None:
    """Summarise a HumanoidMaze run (any preset, complete or not): per stage first/last R, the
    crawl's displacement, the turns' heading change and early ends, wall time and modules; the
    calibrated durations, first goal, greedy evaluations and maze success of the maze stage."""
    from experiments.bench.maze import MazeBenchError, plot_sequence, summarize, summary_lines
    from experiments.run.runfile import RecordError

    if window < 1:
        raise BenchCliError(f"--window {window} must be at least 1")
    try:
        summary = summarize(run_file, window)
    except (RecordError, MazeBenchError) as e:
        raise BenchCliError(str(e)) from None
    summary["bench_command"] = f"lsf bench maze {run_file} --window {window}" + (
        " --json" if as_json else "") + (f" --out {out}" if out is not None else "")
    for warning in summary["warnings"]:
        click.echo(f"warning: {warning}", err=True)
    if out is not None:
        png = out.with_suffix(".png")
        summary["png"] = str(png)
        _write_or_fail(out, summary)
        try:
            plot_sequence(run_file, png)
        except OSError as e:
            raise BenchCliError(f"cannot write {png}: {e.strerror or e}") from None
    click.echo(json.dumps(summary, indent=2) if as_json else "\n".join(summary_lines(summary)))


@bench.command("connection")
@click.argument("run_file", metavar="RUN.h5", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--episode", type=int, default=None, metavar="N",
              help="The stage snapshot to measure (default: the maze's start).")
@click.option("--n", "n", type=int, default=10, show_default=True,
              help="Executions per pair, each from a varied start.")
@click.option("--seed", type=int, default=0, show_default=True, help="The measure's stream.")
@click.option("--explore", is_flag=True,
              help="Run each module at its current Boltzmann tau instead of greedy.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON here.")
def bench_connection(run_file: Path, episode: int | None, n: int, seed: int, explore: bool,
                     as_json: bool, out: Path | None) -> None:
    """How well the primitives connect: from RUN's stage snapshot, greedy and in the open, each
    primitive B after each primitive A and B alone, its effect per execution, spread, flips and
    score (after A over alone)."""
    from experiments.bench.connection import ConnectionMeasureError, measure

    try:
        result = measure(run_file, episode, n, seed, explore)
    except ConnectionMeasureError as e:
        raise BenchCliError(str(e)) from None
    result["bench_command"] = f"lsf bench connection {run_file} --n {n} --seed {seed}" + (
        f" --episode {episode}" if episode is not None else "") + (" --explore" * explore)
    _write_or_fail(out, result)
    if as_json:
        click.echo(json.dumps(result, indent=2))
        return
    click.echo(f"{run_file} at episode {result['episode']} ({result['h_space']}, "
               f"{result['n']} each):")
    for c in result["alone"] + result["pairs"]:
        score = "" if c.get("score") is None else f"  score {c['score']:.2f}"
        click.echo(f"  {c['before'] or 'lying':>10} -> {c['after']:<10} {c['effect_mean']:+.3f} "
                   f"(sd {c['effect_sd']:.3f}, {c['flips']} flipped){score}")


@bench.command("summary")
@click.argument("run_files", metavar="RUN.h5...", nargs=-1, required=True,
                type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The JSON to write; the Markdown page (.md) and the figure of the maze "
                   "stage by mode (.png, .pdf) go beside it.")
def bench_summary(run_files: tuple[Path, ...], out: Path) -> None:
    """The maze success of HumanoidMaze runs and branches: per run its success (goals of the
    final evaluations), first goal, goal rate and primitives' figures; per mode of the
    primitives the successes over its complete runs, beside the paper's 9/10; and a figure of
    the maze stage by mode: goals per learning episode and each primitive's effect per
    execution, per window of 50 maze episodes (experiments/analysis/modes.py)."""
    from experiments.analysis.modes import make_modes_figure
    from experiments.analysis.plots import save_figure
    from experiments.bench.maze import MazeBenchError
    from experiments.bench.paper_summary import markdown, summarize_runs
    from experiments.run.runfile import RecordError

    command = "lsf bench summary " + " ".join(map(str, run_files)) + f" --out {out}"
    try:
        summary = summarize_runs(run_files, command)
    except (RecordError, MazeBenchError) as e:
        raise BenchCliError(str(e)) from None
    _write_or_fail(out, summary)
    page = markdown(summary)
    try:
        out.with_suffix(".md").write_text(page)
        figures = save_figure(make_modes_figure(summary["runs"]), out.parent, out.stem)
    except OSError as e:
        raise BenchCliError(f"cannot write beside {out}: {e.strerror or e}") from None
    click.echo(page)
    click.echo(f"wrote {', '.join(map(str, figures))}")


@bench.command("fusion")
@click.argument("fusion_file", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("baseline_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--window", type=int, default=100, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="JSON to write; learning-curve and module-transition PNGs go beside it.")
def bench_fusion(fusion_file: Path, baseline_file: Path, window: int, out: Path | None) -> None:
    """Compare a fusion run with a single-LS baseline run of the same length and step function."""
    from experiments.bench.learn import compare_fusion, plot_fusion
    from experiments.run.runfile import RecordError

    try:
        summary = compare_fusion(fusion_file, baseline_file, window)
    except (RecordError, ValueError) as e:
        raise BenchCliError(str(e)) from None
    if out is not None:
        summary["pngs"] = [str(p) for p in plot_fusion(fusion_file, baseline_file, out)]
        _write_json(out, summary)
    click.echo(json.dumps(summary, indent=2))


def _write_or_fail(out: Path | None, results: dict) -> None:
    if out is None:
        return
    try:
        _write_json(out, results)
    except OSError as e:
        raise BenchCliError(f"cannot write {out}: {e.strerror}") from None
    click.echo(f"results written to {out}", err=True)


@bench.command("episode")
@click.option("--episode", "names", multiple=True,
              type=click.Choice(["crawl-scratch-3dof", "crawl-freed-16dof", "maze-planning"]),
              help="Only this episode (repeatable); default: all three.")
@click.option("--step-function", "step_functions", multiple=True,
              type=click.Choice(["step", "quick"]), help="Only this step function (repeatable).")
@click.option("--loop", "loops", multiple=True, type=click.Choice(["python", "c"]),
              help="Only this physics loop (repeatable); default: both.")
@click.option("--seed", type=int, default=0, show_default=True, help="The episodes' seed.")
@click.option("--maze-seconds", type=float, default=20.0, show_default=True,
              help="Simulated seconds of the maze episode (its time-out).")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON here (bench/results/episode-profile.json).")
def bench_episode(names: tuple[str, ...], step_functions: tuple[str, ...], loops: tuple[str, ...],
                  seed: int, maze_seconds: float, as_json: bool, out: Path | None) -> None:
    """Where one episode's time goes (world step, collision, PD, reward, learner, recording,
    other; thread CPU time), for fixed-seed crawl and maze episodes, both step functions and
    both physics loops."""
    if seed < 0:
        raise BenchCliError(f"--seed {seed} must be a non-negative integer")
    if not 0 < maze_seconds <= 300:
        raise BenchCliError(f"--maze-seconds {maze_seconds:g} must be in (0, 300]")
    from experiments.bench.episode import EPISODES, LOOPS, STEP_FUNCTIONS, run_profile

    results = run_profile(names or EPISODES, step_functions or STEP_FUNCTIONS, loops or LOOPS,
                          seed=seed, maze_seconds=maze_seconds,
                          progress=lambda line: click.echo(line, err=True))
    _write_or_fail(out, results)
    if as_json:
        click.echo(json.dumps(results, indent=2))


@bench.command("cost")
@click.argument("run_files", metavar="RUN.h5...", nargs=-1, required=True,
                type=click.Path(dir_okay=False, path_type=Path))
@click.option("--profile", "profile_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Also cost the stages at the CPU µs per physics step of an "
                                 "episode profile (bench/results/episode-profile.json).")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON here.")
def bench_cost(run_files: tuple[Path, ...], profile_file: Path | None, as_json: bool,
               out: Path | None) -> None:
    """CPU-hours of one 4000-episode HumanoidMaze run and of make reproduce-10-runs, from the
    run files' wall seconds per simulated second (per task and step function) and typical
    episode lengths; stages no file measured are extrapolated, and said so."""
    from experiments.bench.cost import CostError, cost_lines, run_cost

    for path in run_files:
        if not path.is_file():
            raise BenchCliError(f"{path}: no such run file")
    profile = None
    if profile_file is not None:
        try:
            profile = json.loads(profile_file.read_text())
        except (OSError, ValueError) as e:
            raise BenchCliError(f"--profile {profile_file}: not a readable JSON ({e})") from None
    try:
        cost = run_cost(run_files, profile=profile)
    except CostError as e:
        raise BenchCliError(str(e)) from None
    if not cost["measured"]:
        raise BenchCliError("the run files have no episodes yet: nothing to measure")
    cost["command"] = "lsf bench cost " + " ".join(map(str, run_files)) + (
        f" --profile {profile_file}" if profile_file is not None else "")
    _write_or_fail(out, cost)
    click.echo(json.dumps(cost, indent=2) if as_json else "\n".join(cost_lines(cost)))


@bench.command("checkpoint")
@click.argument("checkpoint_file", metavar="F.h5.ckpt",
                type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--repeats", type=int, default=3, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the JSON here.")
def bench_checkpoint(checkpoint_file: Path, repeats: int, out: Path | None) -> None:
    """Size and write time of a real checkpoint re-written by experiments.run.checkpoint.save, and
    of its arrays without and with HDF5 compression (lzf, gzip level 1, with/without shuffle)."""
    if repeats < 1:
        raise BenchCliError(f"--repeats {repeats} must be at least 1")
    from experiments.bench.cost import checkpoint_cost

    try:
        res = checkpoint_cost(checkpoint_file, repeats)
    except (OSError, KeyError) as e:
        raise BenchCliError(f"{checkpoint_file}: not a readable lsf checkpoint ({e})") from None
    res["command"] = f"lsf bench checkpoint {checkpoint_file} --repeats {repeats}"
    _write_or_fail(out, res)
    click.echo(json.dumps(res, indent=2))
