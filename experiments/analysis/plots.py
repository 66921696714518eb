"""The paper's figures (paper §4.3, Figs. 4–7) from run files; ``lsf plot`` calls :func:`plot_runs`.

Two layers: ``make_fig4`` … ``make_fig7`` build a matplotlib Figure from loaded runs (inspectable,
nothing written); ``write_fig4`` … ``write_fig7`` and :func:`plot_runs` take run-file paths and an
output directory, write each figure as PNG and PDF and return the written paths. Figures are built
on ``matplotlib.figure.Figure`` (no pyplot, no global state; rendered with Agg). The top view of
Fig. 7 is drawn by :mod:`experiments.analysis.topview`.

Every figure says what it shows: its title's second line names the preset, the step function
and the runs with their seeds (:func:`experiments.analysis.runsets.caption`); curves are labelled by
seed. :func:`plot_runs` refuses runs that must not be mixed (other step function, preset or
task; one run twice: :func:`experiments.analysis.runsets.check_comparable`) unless ``allow_mixed``,
which writes the mix into every title.

Artists carry a ``gid`` naming the series: ``return:seed <s>``, ``scratch:seed <s>`` (Fig. 4);
``return``, ``scratch``, ``module`` (Fig. 5); ``mean``, ``band``, ``task-change``,
``task:<name>`` (Fig. 6); ``wall``, ``path``, ``snapshot:<k>``, ``start``, ``goal`` (Fig. 7).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

if TYPE_CHECKING:  # matplotlib is imported by the functions that draw (a fast `lsf` start-up)
    from matplotlib.figure import Figure

from experiments.analysis.curves import (
    BOOTSTRAP,
    bootstrap_band,
    mean_return,
    return_matrix,
    scratch_mask,
    task_segments,
    unchained,
)
from experiments.analysis.runsets import (
    MixedRuns,
    RunId,
    caption,
    check_comparable,
    check_ids,
    run_id,
    seed_labels,
)
from experiments.analysis.topview import have_pillow, link_outline, make_fig7, write_gif
from experiments.run.runfile import PoseRecord, RecordError, open_run, poses_in, table_in

__all__ = ["FIGURES", "MixedRuns", "Run", "bootstrap_band", "check_comparable", "have_pillow",
           "link_outline", "load_poses", "load_run", "make_fig4", "make_fig5", "make_fig6",
           "make_fig7", "mean_return", "plot_runs", "return_matrix", "save_figure",
           "scratch_mask", "task_segments", "write_fig7"]

FIGURES = ("4", "5", "6", "7")
MAX_RUNS_FIG4 = 5  # the paper's Fig. 4 shows the first five runs, ex0 … ex4
EPISODE_COLUMNS = ("episode", "task", "module", "ls", "return", "R")

Echo = Callable[[str], None]


# ----------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class Run:
    """One run file's tables and attributes, read once."""

    path: Path
    episodes: np.ndarray
    modules: np.ndarray
    attrs: dict[str, str]
    config: dict[str, Any] = field(default_factory=dict)
    pose_episodes: tuple[int, ...] = ()

    @property
    def tasks(self) -> np.ndarray:
        return self.episodes["task"].astype(str)


@contextmanager
def open_for_reading(path: Path) -> Iterator[h5py.File]:
    """:func:`open_run` for reading (without HDF5's file lock: also while `lsf run` writes)."""
    with open_run(path) as f:
        yield f


def load_run(path: Path) -> Run:
    """Read a run file; RecordError (one line) for a missing, foreign or damaged file."""
    path = Path(path)
    with open_for_reading(path) as f:
        try:
            episodes = table_in(f, "episodes")  # the current columns (schema.conform)
            modules = f["modules"][...]
            attrs = {k: str(v) for k, v in f.attrs.items()}
            config = json.loads(attrs.get("config", "{}"))
            group = f.get("poses")
            names = list(group) if group is not None else []
        except (OSError, KeyError, ValueError) as e:
            detail = " ".join(str(e).split())
            raise RecordError(f"{path}: damaged run file ({e.__class__.__name__}: {detail}); "
                              "if `lsf run` is writing it, retry") from None
    missing = [c for c in EPISODE_COLUMNS if c not in (episodes.dtype.names or ())]
    if missing:
        raise RecordError(f"{path}: the episodes table lacks the columns {missing}")
    poses = tuple(sorted(int(k[2:]) for k in names if k.startswith("ep") and k[2:].isdigit()))
    return Run(path, episodes, modules, attrs, config if isinstance(config, dict) else {}, poses)


def load_poses(run: Run, episode: int | None = None) -> PoseRecord | None:
    """The run's recorded poses of ``episode`` (None: the last recorded; None if none)."""
    with open_for_reading(run.path) as f:
        return poses_in(f, episode)


def run_ids(runs: Sequence[Run]) -> list[RunId]:
    return [run_id(r.path, r.config, r.attrs) for r in runs]


def _title(ax: Any, text: str, note: str) -> None:
    ax.set_title(f"{text}\n{note}" if note else text, fontsize="medium")


# ----------------------------------------------------------------------------- Figs. 4–6
def _circle_scratch(ax: Any, episodes: np.ndarray, color: Any, gid: str, label: str) -> None:
    m = scratch_mask(episodes)
    ax.plot(episodes["episode"][m], episodes["return"][m], "o", ls="none", ms=5, mfc="none",
            mec=color, mew=0.8, gid=gid, label=label)


def make_fig4(runs: Sequence[Run], names: Sequence[str] | None = None, note: str | None = None
              ) -> Figure:
    """Learning curves of the first five runs, labelled by seed: return per episode (solid
    lines); circles: returns of behaviors generated by the LS-scratch."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    runs = list(runs[:MAX_RUNS_FIG4])
    ids = run_ids(runs)
    names = list(names) if names is not None else seed_labels(ids)
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    ax = fig.add_subplot()
    for run, name in zip(runs, names, strict=False):
        ep = run.episodes
        (line,) = ax.plot(ep["episode"], ep["return"], "-", lw=0.8, label=name,
                          gid=f"return:{name}")
        _circle_scratch(ax, ep, line.get_color(), f"scratch:{name}", "_nolegend_")
    handles, labels = ax.get_legend_handles_labels()
    scratch = Line2D([], [], ls="none", marker="o", mfc="none", mec="0.3", label="LS-scratch")
    ax.set(xlabel="Episode", ylabel="Return")
    _title(ax, "Fig. 4  Learning curves of LSF runs", caption(ids) if note is None else note)
    fig.legend([*handles, scratch], [*labels, "LS-scratch"], loc="outside lower center",
               ncols=min(len(labels) + 1, 6), fontsize="small", frameon=False)
    return fig


def make_fig5(run: Run, name: str | None = None, note: str | None = None) -> Figure:
    """One run: return per episode (dotted), LS-scratch episodes circled, and on a second axis
    the index of the selected behavior module per episode (solid step line); the legend sits
    below the axes, clear of the data."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    ids = run_ids([run])
    name = name if name is not None else seed_labels(ids)[0]
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    ax = fig.add_subplot()
    ep = run.episodes
    ax.plot(ep["episode"], ep["return"], ":", color="k", lw=0.9, label="return", gid="return")
    _circle_scratch(ax, ep, "C0", "scratch", "LS-scratch")
    ax2 = ax.twinx()
    ax2.plot(ep["episode"], ep["module"], "-", drawstyle="steps-post", color="C3", lw=1.0,
             label="module index", gid="module")
    ax2.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(xlabel="Episode", ylabel="Return")
    _title(ax, f"Fig. 5  Learning curve and module transition ({name})",
           caption(ids) if note is None else note)
    ax2.set_ylabel("Index of the selected module")
    handles = ax.get_legend_handles_labels()
    handles2 = ax2.get_legend_handles_labels()
    fig.legend(handles[0] + handles2[0], handles[1] + handles2[1], loc="outside lower center",
               ncols=3, fontsize="small", frameon=False)
    return fig


def make_fig6(runs: Sequence[Run], note: str | None = None) -> Figure:
    """Mean return over the runs per episode with its 95 % bootstrap confidence band across the
    runs, and the task changes (dashed vertical lines)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    ax = fig.add_subplot()
    episodes, mean, _ = mean_return(runs)
    _, returns = return_matrix(runs)
    lo, hi = bootstrap_band(returns)
    n = len(runs)
    if n >= 2:
        ax.fill_between(episodes, lo, hi, color="C0", alpha=0.25, lw=0, gid="band",
                        label=f"95 % bootstrap CI of the mean ({BOOTSTRAP} resamples of the "
                              "runs)")
    ax.plot(episodes, mean, "-", lw=0.9, color="C0", label=f"mean of {n} run{'s' * (n != 1)}",
            gid="mean")
    for i, (start, task) in enumerate(task_segments(runs)):
        if i:
            ax.axvline(start, color="0.4", ls="--", lw=0.8, gid="task-change")
        ax.text(start, 0.98, f" {task}", transform=ax.get_xaxis_transform(), ha="left",
                va="top", fontsize="small", gid=f"task:{task}")
    if any("maze" in r.tasks for r in runs):
        ax.text(0.99, 0.02, success_line(runs), transform=ax.transAxes, ha="right",
                va="bottom", fontsize="small", gid="maze-success")
    ax.set(xlabel="Episode", ylabel="Return (mean over runs)")
    _title(ax, "Fig. 6  Learning curves of the task sequence",
           caption(run_ids(runs)) if note is None else note)
    fig.legend(loc="outside lower center", ncols=2, fontsize="small", frameon=False)
    return fig


def success_line(runs: Sequence[Run]) -> str:
    """'maze success k of n runs (...)': each run judged by its own rule
    (experiments.analysis.maze_success); runs whose final evaluations are still to come are counted
    apart."""
    from experiments.analysis.maze_success import maze_success

    verdicts = [maze_success(r.path) for r in runs]
    done = [v for v in verdicts if v.episode is not None and v.final]
    text = (f"maze success {sum(v.success for v in done)} of {len(done)} runs (the goal in at "
            "least half of the final greedy evaluations)")
    if len(done) < len(runs):
        text += f"; {len(runs) - len(done)} not final yet"
    return text


# ----------------------------------------------------------------------------- writing
def save_figure(fig: Figure, out_dir: Path, name: str) -> list[Path]:
    """Write ``fig`` as ``out_dir/name.png`` and ``.pdf``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}.png", out_dir / f"{name}.pdf"]
    fig.savefig(paths[0], dpi=150)
    fig.savefig(paths[1], metadata={"CreationDate": None})
    return paths


def _goal(run: Run, episode: int) -> tuple[str, tuple[float, float, float] | None]:
    """The task of ``episode`` and, for a maze episode, its goal (x, y, radius) in metres."""
    rows = run.episodes[run.episodes["episode"] == episode]
    task = str(rows["task"][0].decode() if len(rows) else "")
    maze = run.config.get("maze") or {}
    if task != "maze" or "goal" not in maze:
        return task, None
    L = float(maze.get("L", 1.0))  # noqa: N806  (the arena's half-width, as tasks/maze.py)
    gx, gy = maze["goal"]
    return task, (L * gx, L * gy, L * float(maze.get("goal_radius", 0.2)))


def write_fig7(path: Path, out_dir: Path, episode: int | None = None, gif: bool = False,
               echo: Echo = print, note: str | None = None) -> list[Path]:
    """Fig. 7 of the run's poses of ``episode`` (None: the last recorded); [] without poses."""
    run = load_run(path)
    poses = load_poses(run, episode)
    if poses is None:
        echo(f"fig7: {path} has no recorded poses; skipped")
        return []
    task, goal = _goal(run, poses.episode)
    note = caption(run_ids([run])) if note is None else note
    written = save_figure(make_fig7(poses, goal=goal, task=task, caption=note), out_dir, "fig7")
    if gif:
        if have_pillow():
            written.append(write_gif(poses, Path(out_dir) / "fig7.gif"))
        else:
            echo("fig7: pillow is not installed; skipped the GIF (pip install pillow)")
    return written


def _learning_curve(run: Run, echo: Echo) -> Run:
    """``run`` without its chained episodes (docs/maze.md §11), said if it had any."""
    kept = unchained(run.episodes)
    if len(kept) < len(run.episodes):
        echo(f"{run.path}: {len(run.episodes) - len(kept)} chained episodes (mixed primitive "
             "schedule) left out of Figs. 4-6")
    return dataclasses.replace(run, episodes=kept)


def plot_runs(paths: Sequence[Path], out_dir: Path, figs: Sequence[str] = FIGURES,
              gif: bool = False, echo: Echo = print, allow_mixed: bool = False) -> list[Path]:
    """Every figure in ``figs`` the run files support: Figs. 4 and 6 of all runs (Fig. 4: the
    first five), Fig. 5 of the first run, Fig. 7 of the first run with recorded poses.

    Raises RecordError (a file), MixedRuns (runs that must not be mixed, unless
    ``allow_mixed``: then the mix is written into every figure's title) before writing."""
    unknown = sorted(set(figs) - set(FIGURES))
    if unknown:
        raise ValueError(f"unknown figures {unknown}; use some of {', '.join(FIGURES)}")
    runs = [load_run(p) for p in paths]  # every file checked before anything is written
    runs = [_learning_curve(r, echo) for r in runs]
    ids = run_ids(runs)
    mix = check_ids(ids, allow_mixed)
    for r in runs:
        if not len(r.episodes):
            echo(f"{r.path}: no episodes recorded yet; left out of Figs. 4-6")
    kept = [i for i, r in enumerate(runs) if len(r.episodes)]
    with_episodes = [runs[i] for i in kept]
    labels = seed_labels(ids)

    def note(chosen: Sequence[int]) -> str:
        return caption([ids[i] for i in chosen], mix)

    written: list[Path] = []
    if "4" in figs and with_episodes:
        first = kept[:MAX_RUNS_FIG4]
        fig4 = make_fig4([runs[i] for i in first], [labels[i] for i in first], note(first))
        written += save_figure(fig4, out_dir, "fig4")
    if "5" in figs and runs and len(runs[0].episodes):
        written += save_figure(make_fig5(runs[0], labels[0], note([0])), out_dir, "fig5")
    if "6" in figs and with_episodes:
        written += save_figure(make_fig6(with_episodes, note(kept)), out_dir, "fig6")
    if "7" in figs:
        posed = [i for i, r in enumerate(runs) if r.pose_episodes]
        if posed:
            written += write_fig7(runs[posed[0]].path, out_dir, gif=gif, echo=echo,
                                  note=note(posed[:1]))
        else:
            echo("fig7: no run file has recorded poses; skipped")
    return written
