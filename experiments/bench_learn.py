"""Learning benchmarks on the real robot: a run file summarised as JSON plus a learning curve.

``summarize(run.h5)`` gives the figures the issues ask for (mean R of the first and last
episodes, forward displacement, wall time per episode, the share of it outside ODE's world step,
the step function, the exact command); ``plot_curve`` draws R and the displacement per episode.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.record import open_run


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def summarize(run_path: Path, window: int = 50) -> dict[str, Any]:
    """The benchmark figures of one run (``window`` episodes at each end)."""
    with open_run(run_path) as f:
        ep = f["episodes"][...]
        config = json.loads(f.attrs["config"])
        command = str(f.attrs["command"])
        commit = str(f.attrs["git_commit"])
        step_function = str(f.attrs["step_function"])
        modules = f["modules"][...]
    r = ep["R"]
    wall = ep["wall_s"]
    ode = ep["ode_s"]
    n = len(ep)
    out: dict[str, Any] = {
        "run_file": str(run_path),
        "command": command,
        "git_commit": commit,
        "task": config["task"],
        "ls": config["ls"],
        "dof": config["dof"] if config["ls"] != "fusion" else None,
        "seed": config["seed"],
        "episodes": n,
        "step_function": step_function,
        f"first{window}_R": _mean(r[:window]),
        f"last{window}_R": _mean(r[-window:]),
        f"first{window}_return": _mean(ep["return"][:window]),
        f"last{window}_return": _mean(ep["return"][-window:]),
        f"first{window}_displacement_m": _mean(ep["displacement"][:window]),
        f"last{window}_displacement_m": _mean(ep["displacement"][-window:]),
        f"last{window}_duration_s": _mean(ep["duration"][-window:]),
        "best_R": float(np.max(r)) if n else float("nan"),
        "wall_s_per_episode": _mean(wall),
        "simulated_s_per_episode": _mean(ep["duration"]),
        "share_outside_ode": float(1.0 - ode.sum() / wall.sum()) if wall.sum() > 0 else None,
        "diverged_episodes": int(np.count_nonzero(ep["diverged"])),
        "modules": int(len(modules)),
        "machine": {"node": platform.node(), "python": platform.python_version()},
        "summarized": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    return out


def plot_curve(run_path: Path, out_png: Path, title: str | None = None, smooth: int = 10) -> Path:
    """R per episode (and its running mean) and the forward displacement per episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open_run(run_path) as f:
        ep = f["episodes"][...]
        step_function = str(f.attrs["step_function"])
    x = ep["episode"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax1.plot(x, ep["R"], ".", ms=3, alpha=0.5, label="R = Σr/T per episode")
    if len(x) >= smooth:
        k = np.ones(smooth) / smooth
        ax1.plot(x[smooth - 1 :], np.convolve(ep["R"], k, mode="valid"), "-",
                 label=f"running mean ({smooth})")
    ax1.axhline(0.0, color="k", lw=0.5)
    ax1.set_ylabel("R [1/s]")
    ax1.legend(loc="lower right")
    ax2.plot(x, ep["displacement"], ".", ms=3, alpha=0.6)
    ax2.axhline(0.0, color="k", lw=0.5)
    ax2.set_ylabel("forward displacement [m]")
    ax2.set_xlabel("episode")
    ax1.set_title(title or f"{Path(run_path).stem} ({step_function})")
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def write_summary(run_path: Path, out_json: Path, window: int = 50) -> dict[str, Any]:
    summary = summarize(run_path, window)
    out_json = Path(out_json)
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(summary, indent=2) + "\n")
    return summary
