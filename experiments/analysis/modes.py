"""The maze stage by mode of the primitives (issue 18 §4): what `lsf bench summary` draws beside
its tables, from the summary's run entries (experiments.bench.paper_summary), so that runs and
branches of the four modes (learning, frozen, fixed, reselect: docs/maze.md §8a) can be read
side by side against the paper's explanation of its failed run (a poor connection between the
crawl and turn policies).

Five panels and the legend, one line per run or branch, its colour its mode, its line style
its source seed (crosses, not dots, where its durations' clamp is not its preset's: ``variant``;
a run's own maze stage paler than the branches, so that it and its seed's learning branch
differ): the share of maze learning episodes that reached the goal, the share the stuck rule
ended (``stuck_ends``: mostly flips), and each primitive's effect per execution as a maze action
(the crawl's displacement along its heading [m], a turn's heading change in its own direction
[rad]: bigger is better), per window of 50 maze episodes. A primitive that gets worse while it
serves shows as a falling effect line.

Artists carry a ``gid``: ``goals:<run>``, ``stuck:<run>`` and ``effect:<task>:<run>``,
``<run>`` the run file's stem.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MODE_COLORS = {"learning": "tab:blue", "frozen": "tab:orange", "fixed": "tab:green",
               "reselect": "tab:red"}
SEED_STYLES = ("-", "--", ":", "-.")
OWN_ALPHA = 0.45  # a run's own maze stage, beside its source seed's learning branch
PRIMITIVES = ("crawl", "turn-left", "turn-right")
UNITS = {"crawl": "displacement per execution [m]", "turn-left": "heading change [rad]",
         "turn-right": "heading change [rad]"}


def window_centres(windows: Sequence[Mapping[str, Any]]) -> list[float]:
    """The middle maze episode of each window ``{"maze_episodes": [a, b], ...}``."""
    return [(w["maze_episodes"][0] + w["maze_episodes"][1]) / 2 for w in windows]


def goal_rates(windows: Sequence[Mapping[str, Any]]) -> list[float]:
    """Goals per learning episode of each window (``goals``, ``episodes``)."""
    return [w["goals"] / w["episodes"] for w in windows]


def source_seed(run: Mapping[str, Any]) -> int:
    """The seed of the run whose primitives the maze used: a branch's source's (the paper
    runs' branches share one branch seed, so their own says nothing), else the run's."""
    branch = run.get("branch")
    return int(branch["source_seed"] if branch else run["seed"])


def caption(runs: Sequence[Mapping[str, Any]]) -> str:
    """The title's second line: the step functions, the source seeds, how many runs."""
    steps = sorted({str(r.get("step_function") or "?") for r in runs})
    names = {"quick": "QuickStep", "step": "dWorldStep"}
    seeds = sorted({source_seed(r) for r in runs})
    return (f"{' + '.join(names.get(s, s) for s in steps)} runs"
            f"{' (MIXED step functions)' if len(steps) > 1 else ''}; source seeds "
            f"{', '.join(map(str, seeds))}; {len(runs)} runs and branches")


def make_modes_figure(runs: Sequence[Mapping[str, Any]]) -> Figure:
    """The five panels from summary run entries (keys ``run_file``, ``mode``, ``seed``,
    ``branch``, ``step_function``, ``goals_per_50_maze_episodes``, ``stuck_ends``,
    ``primitives_in_maze``); a run without a maze stage draws no line."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 7.5), layout="constrained")
    grid = fig.subplots(2, 3).ravel()
    axes, legend_ax = [grid[0], grid[1], grid[3], grid[4], grid[5]], grid[2]
    seeds = sorted({source_seed(r) for r in runs})
    for run in runs:
        name = Path(str(run["run_file"])).stem
        mode = str(run["mode"])
        shown = str(run.get("variant") or mode)  # a clamp's test: its mode's colour, crosses
        style = dict(color=MODE_COLORS.get(mode, "tab:gray"),
                     linestyle=SEED_STYLES[seeds.index(source_seed(run)) % len(SEED_STYLES)],
                     marker="o" if shown == mode else "x", markersize=3 if shown == mode else 5,
                     alpha=1.0 if run.get("branch") else OWN_ALPHA)
        label = f"{name}: {shown}"
        windows = run.get("goals_per_50_maze_episodes") or []
        if windows:
            axes[0].plot(window_centres(windows), goal_rates(windows), gid=f"goals:{name}",
                         label=label, **style)
            stuck = (run.get("stuck_ends") or {}).get("per_50_maze_episodes")
            if stuck:
                axes[1].plot(window_centres(windows), [n / w["episodes"] for n, w in
                                                       zip(stuck, windows, strict=True)],
                             gid=f"stuck:{name}", **style)
        for ax, task in zip(axes[2:], PRIMITIVES, strict=True):
            eff = (run.get("primitives_in_maze") or {}).get(task) or []
            if eff:
                ax.plot(window_centres(eff), [w["effect_mean"] for w in eff],
                        gid=f"effect:{task}:{name}", **style)
    axes[0].set_title("goals per maze learning episode")
    axes[1].set_title("maze learning episodes ended stuck (mostly flipped)")
    for ax in axes[:2]:
        ax.set_ylim(-0.03, 1.03)
    for ax, task in zip(axes[2:], PRIMITIVES, strict=True):
        ax.set_title(f"{task} as a maze action")
        ax.set_ylabel(UNITS[task])
    for ax in axes:
        ax.set_xlabel("maze episode (window of 50)")
        ax.grid(alpha=0.3)
    legend_ax.axis("off")
    if axes[0].lines:
        legend_ax.legend(*axes[0].get_legend_handles_labels(), loc="center", fontsize=8)
    fig.suptitle(f"The maze stage by mode of the primitives\n{caption(runs)}")
    return fig
