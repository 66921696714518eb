"""`lsf render`: watch a recorded episode (side and top views) as a GIF or an MP4."""

from __future__ import annotations

from pathlib import Path

import click

from lsf_cli.errors import OneLineErrors, UsageError


@click.command("render", cls=OneLineErrors)
@click.argument("run_file", metavar="RUN.h5", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--episode", type=int, default=None,
              help="Episode to render, counted from 0 as in the run file (default: the last "
                   "one with recorded poses; `lsf show` lists them).")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="F.gif, or F.mp4 where ffmpeg is installed (default RUN-epN.gif).")
@click.option("--fps", type=float, default=10.0, show_default=True,
              help="Frames per second of episode time (10: every recorded pose); the "
                   "animation plays in real time.")
def render(run_file: Path, episode: int | None, out: Path | None, fps: float) -> None:
    """Animate one recorded episode of RUN.h5: a side view and a top view of the robot drawn
    from its recorded body poses, with the time and the episode's return.

    `lsf run` records the poses of one episode in each 100 of a crawl or turn stage and of
    the last maze episode; `--record-poses N` records episode N too."""
    from experiments.analysis.render import RecordError, RenderError, load_episode, render_episode

    if episode is not None and episode < 0:
        raise UsageError(f"--episode {episode}: episodes count from 0")
    try:
        if out is None:
            poses, _ = load_episode(run_file, episode)
            out = run_file.with_name(f"{run_file.stem}-ep{poses.episode}.gif")
        written = render_episode(run_file, out, episode, fps=fps)
    except (RenderError, RecordError) as e:
        raise UsageError(str(e)) from None
    except OSError as e:
        raise UsageError(f"--out {out}: cannot write it ({e.strerror or e})") from None
    click.echo(f"wrote {written}")
