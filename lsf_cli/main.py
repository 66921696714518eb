"""The `lsf` command-line interface (Click)."""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import signal
import sys
from pathlib import Path

import click

from experiments.config import PRESETS, TASKS, PhysicsConfig, preset
from lsf_cli.errors import OneLineErrors, OneLineGroup, UsageError
from robot.dof import all_configs
from robot.model import HEAD, HUMANOID
from robot.sim import STEP_FUNCTIONS
from tasks.maze import MAZE_PRIMITIVES
from tasks.schedule import PRIMITIVE_SCHEDULES


@click.group(cls=OneLineGroup)
def cli() -> None:
    """lsf: Learning Strategy fusion on a simulated ODE humanoid."""


@cli.group()
def robot() -> None:
    """The humanoid model."""


def robot_facts() -> dict:
    """The model's figures, as a user would check them against the paper."""
    from robot.sim import Simulator

    sim = Simulator()
    sim.reset("standing")
    head = sim.bodies[HEAD]
    z_top = head.getPosition()[2] + 0.5 * HUMANOID.links[HEAD].size[2]
    m = HUMANOID
    return {
        "total_mass_kg": sum(b.getMass().mass for b in sim.bodies),
        "head_top_height_m": z_top,
        "torque_limit_Nm": m.pd.tau_max,
        "pd_gains": {"kp": m.pd.kp, "kd": m.pd.kd},
        "time_step_s": m.time_step,
        "control_step_s": m.control_step,
        "n_bodies": len(m.links),
        "joints": [
            {
                "name": j.name,
                "axis": list(j.axis),
                "lo": -math.pi if j.lo is None else j.lo,
                "hi": math.pi if j.hi is None else j.hi,
                "limited": j.lo is not None,
            }
            for j in m.joints
        ],
        "dof_configs": [
            {"name": c.name, "d": c.d, "state_dim": c.state_dim, "C_U": c.C_U.tolist()}
            for c in all_configs()
        ],
    }


@robot.command("info")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def robot_info(as_json: bool) -> None:
    """Print the humanoid's figures (mass, height, torque limit, joints, DoF configurations)."""
    facts = robot_facts()
    if as_json:
        click.echo(json.dumps(facts, indent=2))
        return
    click.echo(f"total mass       {facts['total_mass_kg']:.4f} kg")
    click.echo(f"head top (stand) {facts['head_top_height_m']:.5f} m")
    click.echo(f"torque limit     {facts['torque_limit_Nm']:.3f} Nm  (PD kp 2.5, kd 0.08)")
    click.echo(f"physics step     {facts['time_step_s'] * 1e3:.1f} ms; control step 5 ms")
    click.echo(f"{len(facts['joints'])} hinges:")
    for i, j in enumerate(facts["joints"]):
        lim = f"[{j['lo']:+.3f}, {j['hi']:+.3f}]" if j["limited"] else "unlimited"
        axis = "xyz"[j["axis"].index(1.0)]
        click.echo(f"  J{i:<2} {j['name']:<18} axis {axis}  {lim}")
    click.echo("DoF configurations: " + ", ".join(c["name"] for c in facts["dof_configs"]))


from lsf_cli.bench import bench  # noqa: E402

cli.add_command(bench)


@cli.command("run", cls=OneLineErrors)
@click.argument("task", metavar="TASK")
@click.option("--ls", "ls", default="fusion", show_default=True,
              help="fusion (LS fusion), or scratch (the single-LS agent on --dof).")
@click.option("--dof", type=int, default=None,
              help="DoF configuration of the single-LS agent: 3, 4, 5, 6 or 7 (default 3).")
@click.option("--episodes", type=int, default=None,
              help="Episodes to run (the preset's default; with --resume, the run's own).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (>= 0).")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Run file (HDF5); default runs/TASK-fusion-sSEED.h5, with --ls scratch "
                   "runs/TASK-scratch-DOFdof-sSEED.h5.")
@click.option("--preset", "preset_name", type=click.Choice(PRESETS), default=None,
              help="paper (default: every value the paper's), short or smoke; with --branch, "
                   "the source's.")
@click.option("--step-function", type=click.Choice(STEP_FUNCTIONS), default=None,
              help="step = dWorldStep (default, faithful) or quick = QuickStep (fast, other "
                   "trajectories); with --branch, the source's.")
@click.option("--resume", is_flag=True,
              help="Continue the run in --out from its checkpoint (rebuilding the file if a kill "
                   "damaged it); start it if there is none.")
@click.option("--force", is_flag=True, help="Overwrite --out if it exists.")
@click.option("--checkpoint-every", type=int, default=10, show_default=True,
              help="Episodes between checkpoints.")
@click.option("--record-poses", "record_poses", type=int, multiple=True, metavar="EPISODE",
              help="Also record the body poses of EPISODE (Fig. 7; repeatable). The last maze "
                   "episode and one of each 100 crawl or turn episodes are always recorded.")
@click.option("--branch", "branch_from", type=click.Path(dir_okay=False, path_type=Path),
              default=None, metavar="FROM.h5",
              help="Start a new run from FROM's stage snapshot at --from-episode: FROM's first "
                   "episodes, then this run's --seed.")
@click.option("--from-episode", type=int, default=None, metavar="N",
              help="With --branch: the episode (a stage start, e.g. 3500) to branch at.")
@click.option("--maze-primitives", type=click.Choice(MAZE_PRIMITIVES), default=None,
              help="How crawl and turn modules serve as maze actions: learning (default, the "
                   "paper's: they learn and are re-selected), frozen (neither), fixed (the "
                   "module current at the maze's start learns, never re-selected) or reselect "
                   "(re-selected, no learning); with --branch, the source's.")
@click.option("--primitive-schedule", type=click.Choice(PRIMITIVE_SCHEDULES), default=None,
              help="sequential (default, the paper's: every crawl and turn episode from the "
                   "lying start) or mixed (maze only: a quarter of the turn stages' episodes "
                   "chain the primitives learned so far before the stage's own, docs/maze.md "
                   "§11); with --branch, the source's.")
@click.option("--duration-range", type=str, default=None, metavar="LO,HI",
              help="Clamp [s] of the maze's calibrated subtask durations (the preset's: paper "
                   "1,8; docs/maze.md §5); with --branch, the source's.")
def run_cmd(task: str, ls: str, dof: int | None, episodes: int | None, seed: int, out: Path | None,
            preset_name: str | None, step_function: str | None, resume: bool, force: bool,
            checkpoint_every: int, record_poses: tuple[int, ...], branch_from: Path | None,
            from_episode: int | None, maze_primitives: str | None,
            primitive_schedule: str | None, duration_range: str | None) -> None:
    """Run TASK and record it to an HDF5 run file.

    TASK is crawl, turn-left or turn-right (one stage), or maze: the whole HumanoidMaze
    sequence (crawl 0–1499, turn-left 1500–2499, turn-right 2500–3499, maze 3500–3999).

    Ctrl-C or SIGTERM stops after the episode in progress, checkpointed (exit 130, or 143
    for SIGTERM); a second one stops at once. Continue with the same command and --resume.
    """
    from experiments.run.resume import with_source_sections
    from experiments.run.runner import (
        AlreadyComplete,
        Branch,
        Interrupted,
        Progress,
        RunExists,
        RunWriteFailed,
        run,
        saved_config,
    )

    if task not in TASKS:
        raise UsageError(f"unknown task {task!r}; use one of: {', '.join(TASKS)}")
    if resume and force:
        raise UsageError("--resume and --force conflict: resume continues a run, force "
                         "restarts it")
    if checkpoint_every < 1:
        raise UsageError(f"--checkpoint-every {checkpoint_every} must be at least 1")
    if dof is not None and ls == "fusion":
        raise UsageError("--dof applies to the single-LS agent only: add --ls scratch")
    if episodes is not None and episodes < 1:
        raise UsageError(f"--episodes {episodes} must be at least 1")
    if seed < 0:
        raise UsageError(f"--seed {seed} must be a non-negative integer")
    if (branch_from is None) != (from_episode is None):
        raise UsageError("--branch and --from-episode go together: --branch FROM.h5 "
                         "--from-episode N")
    if branch_from is not None and resume:
        raise UsageError("--branch starts a new run; to continue a branch, drop --branch and "
                         "--from-episode and use --resume")
    branch, source = None, None
    if branch_from is not None:
        assert from_episode is not None
        source = saved_config(branch_from)
        if source is None:
            raise UsageError(f"--branch {branch_from}: not an lsf run with a checkpoint")
        preset_name = preset_name or str(source.get("preset", "paper"))
        step_function = step_function or str(source.get("physics", {}).get("step_function",
                                                                            "step"))
        branch = Branch(branch_from, from_episode)
    preset_name = preset_name or "paper"
    step_function = step_function or "step"
    dof = 3 if dof is None else dof
    tag = f"{ls}-{dof}dof" if ls != "fusion" else "fusion"
    if out is None:
        out = (branch_from.with_name(f"{branch_from.stem}-branch{from_episode}-s{seed}.h5")
               if branch_from is not None else Path("runs") / f"{task}-{tag}-s{seed}.h5")
    if resume and episodes is None:
        saved = saved_config(out)
        if saved is not None and isinstance(saved.get("episodes"), int):
            episodes = saved["episodes"]
    try:
        config = preset(preset_name, task=task, episodes=episodes, ls=ls, dof=dof, seed=seed,
                        physics=PhysicsConfig(step_function=step_function))
        if source is not None:  # a branch keeps the source's maze, Dyna and schedule settings
            config = with_source_sections(config, source)
        if maze_primitives is not None:
            config = dataclasses.replace(config, maze=dataclasses.replace(
                config.maze, primitives=maze_primitives))
        if primitive_schedule is not None:
            config = dataclasses.replace(config, schedule=dataclasses.replace(
                config.schedule, primitive_schedule=primitive_schedule))
        if duration_range is not None:
            config = dataclasses.replace(config, maze=dataclasses.replace(
                config.maze, calibration=dataclasses.replace(
                    config.maze.calibration, duration_range=_duration_range(duration_range))))
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    stopped, code = "", 130
    try:
        run(config, out, resume=resume, force=force, checkpoint_every=checkpoint_every,
            command=" ".join(["lsf", *sys.argv[1:]]), progress=Progress(config.episodes),
            record_poses=record_poses, notify=click.echo, branch=branch)
    except AlreadyComplete as e:
        click.echo(str(e))
        return
    except Interrupted as e:
        stopped, code = str(e), e.exit_code
    except KeyboardInterrupt:  # Ctrl-C before the runner took SIGINT over
        stopped = "interrupted before the first episode"
    except _Terminated:
        stopped, code = "terminated before the first episode", 143
    except RunWriteFailed as e:
        # HDF5 would try again to write the failed file while Python frees it (noise, even a
        # segfault): the checkpoint is what counts, so leave now.
        sys.stdout.flush()
        os.write(2, f"Error: {' '.join(str(e).split())}\n".encode())
        os._exit(2)
    except (RunExists, ValueError, FileNotFoundError, PermissionError) as e:
        raise UsageError(" ".join(str(e).split())) from None
    except OSError as e:
        if e.errno == errno.EPIPE:
            raise
        raise click.ClickException(f"{out}: {e.strerror or e}") from None
    if stopped:  # outside the except clause: the traceback (and the simulator) are freed
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # exiting anyway: no traceback on Ctrl-C
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        click.echo(f"lsf run: {stopped}", err=True)
        sys.exit(code)
    click.echo(f"wrote {out}")


def _duration_range(text: str) -> tuple[float, float]:
    """``--duration-range LO,HI`` as seconds: CalibrationConfig's bounds (0 < LO <= HI) and a
    finite HI, refused in words that name the option."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--duration-range {text!r}: give two numbers of seconds, "
                         "LO,HI, e.g. 0.2,8") from None
    if not (math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"--duration-range {text!r}: needs 0 < LO <= HI, finite, e.g. 0.2,8")
    return lo, hi


class _Terminated(Exception):  # noqa: N818
    """SIGTERM before the runner installed its own handler (start-up)."""


def _terminate(signum: int, frame: object) -> None:
    raise _Terminated


from lsf_cli.results import plot, show  # noqa: E402

cli.add_command(plot)
cli.add_command(show)

from lsf_cli.reproduce import reproduce  # noqa: E402

cli.add_command(reproduce)

from lsf_cli.render import render  # noqa: E402

cli.add_command(render)

from lsf_cli.compare import compare  # noqa: E402

cli.add_command(compare)

from lsf_cli.maze import maze  # noqa: E402

cli.add_command(maze)


def main() -> None:
    """The console script: a signal during start-up ends it with one line, no traceback."""
    try:
        signal.signal(signal.SIGTERM, _terminate)
        cli()
    except KeyboardInterrupt:
        click.echo("lsf: interrupted", err=True)
        sys.exit(130)
    except _Terminated:
        click.echo("lsf: terminated", err=True)
        sys.exit(143)


if __name__ == "__main__":
    main()
