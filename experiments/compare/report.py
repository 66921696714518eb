"""`lsf compare`'s outputs: the figure, the Markdown table and the JSON summary.

:func:`make_figure` draws the seed-mean R per episode (a trailing moving mean of ``window``
episodes) per agent with a band across seeds: the 95 % bootstrap CI of the mean from 5 seeds
on, the min–max range of the seeds below that, labelled as such.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from experiments.compare.curves import Curves
from experiments.compare.stats import BOOTSTRAP_FROM, WINDOW, bootstrap_ci, moving_mean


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


def _provenance(summary: dict[str, Any]) -> list[str]:
    """The table's command, and where the fusion rows came from if they were read."""
    lines = ["", f"Command: `{summary['command']}`"] if summary.get("command") else []
    reused = summary.get("fusion_from")
    if reused:
        files = ", ".join(f"`{f}`" for f in reused["files"])
        lines += ["", f"fusion: the first {reused['episodes']} crawl episodes of {files} "
                      "(read, not run)."]
    return lines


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
        *_provenance(summary),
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
    from experiments.analysis.plots import save_figure

    out_dir = Path(out_dir)
    written = save_figure(make_figure(curves, summary, window), out_dir, "compare")
    md, js = out_dir / "compare.md", out_dir / "compare.json"
    md.write_text(markdown(summary))
    js.write_text(json.dumps(summary, indent=2) + "\n")
    return [*written, md, js]
