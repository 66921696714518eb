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

from experiments.analysis.curves import unchained
from experiments.run.runfile import open_run, table_in


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def summarize(run_path: Path, window: int = 50) -> dict[str, Any]:
    """The benchmark figures of one run (``window`` episodes at each end; chained episodes of
    the mixed schedule left out: experiments.analysis.curves.unchained)."""
    with open_run(run_path) as f:
        ep = unchained(table_in(f, "episodes"))
        config = json.loads(f.attrs["config"])
        command = str(f.attrs["command"])
        resumes = json.loads(f.attrs.get("resumes", "[]"))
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
        "resumed_with": resumes,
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
        #: heading change per episode [rad], left positive (a turn's measure; a crawl's drift)
        f"first{window}_turn_rad": _mean(ep["turn"][:window]),
        f"last{window}_turn_rad": _mean(ep["turn"][-window:]),
        "best_R": float(np.max(r)) if n else float("nan"),
        "wall_s_per_episode": _mean(wall),
        "simulated_s_per_episode": _mean(ep["duration"]),
        "share_outside_ode": float(1.0 - ode.sum() / wall.sum()) if wall.sum() > 0 else None,
        "diverged_episodes": int(np.count_nonzero(ep["diverged"])),
        "modules": int(len(modules)),
        "machine": {"node": platform.node(), "python": platform.python_version()},
        "summarized": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "warnings": window_warnings(n, window),
    }
    return out


def window_warnings(n: int, window: int) -> list[str]:
    """A warning when the first and last ``window`` episodes of ``n`` overlap (a short run):
    their means then share episodes, and first → last understates the change."""
    if n >= 2 * window:
        return []
    shared = min(n, 2 * window - n)
    fix = f"; give --window {n // 2} or less" if n >= 2 else ""
    return [f"only {n} episodes: the first and last {window}-episode windows overlap "
            f"({shared} episodes in both){fix}"]


def plot_curve(run_path: Path, out_png: Path, title: str | None = None, smooth: int = 10) -> Path:
    """R per episode (and its running mean) and the forward displacement per episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open_run(run_path) as f:
        ep = unchained(table_in(f, "episodes"))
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
    return save_png(fig, out_png)


def save_png(fig: Any, out_png: Path) -> Path:
    """Lay out, write (making the folder) and close a benchmark figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def compare_fusion(fusion_path: Path, baseline_path: Path, window: int = 100) -> dict[str, Any]:
    """The fusion benchmark's figures: the fusion run against the best single-LS baseline."""
    fus = summarize(fusion_path, window)
    base = summarize(baseline_path, window)
    if fus["step_function"] != base["step_function"]:
        raise ValueError(f"step functions differ ({fus['step_function']} vs "
                         f"{base['step_function']}): never compare the two")
    with open_run(fusion_path) as f:
        ep = unchained(table_in(f, "episodes"))
        mods = f["modules"][...]
    behaviour = mods[mods["ls"] != b"hierarchy"]
    created: dict[str, int] = {}
    for ls in behaviour["ls"]:
        created[ls.decode()] = created.get(ls.decode(), 0) + 1
    selected: dict[str, int] = {}
    for ls in ep["ls"]:
        selected[ls.decode()] = selected.get(ls.decode(), 0) + 1
    return {
        "fusion": fus,
        "baseline": base,
        "step_function": fus["step_function"],
        "episodes": fus["episodes"],
        f"first{window}_R": fus[f"first{window}_R"],
        f"last{window}_R": fus[f"last{window}_R"],
        f"baseline_first{window}_R": base[f"first{window}_R"],
        f"baseline_last{window}_R": base[f"last{window}_R"],
        "dof_configs_created": sorted(
            {u.decode() for u in behaviour["u_space"] if u.endswith(b"dof")},
            key=lambda s: int(s[: -len("dof")]),
        ),
        "ls_created": created,
        "ls_selected": selected,
        "modules_created": int(len(behaviour)),
    }


def plot_fusion(fusion_path: Path, baseline_path: Path, out_json: Path) -> list[Path]:
    """Learning curves of both runs, and the module transition of the fusion run (Fig 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments.analysis.plots import load_run, make_fig5, save_figure

    out_json = Path(out_json)
    curve = out_json.with_name(out_json.stem + "-curve.png")
    fig, ax = plt.subplots(figsize=(8, 4))
    for path, label in ((fusion_path, "LS fusion"), (baseline_path, "single LS (baseline)")):
        with open_run(path) as f:
            ep = unchained(table_in(f, "episodes"))
        k = min(20, len(ep))
        ax.plot(ep["episode"], ep["R"], ".", ms=2, alpha=0.3)
        if k:
            ax.plot(ep["episode"][k - 1 :], np.convolve(ep["R"], np.ones(k) / k, "valid"),
                    label=f"{label}, running mean ({k})")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("episode")
    ax.set_ylabel("R = Σr/T [1/s]")
    ax.legend()
    fig.tight_layout()
    fig.savefig(curve, dpi=110)
    plt.close(fig)
    fig5 = save_figure(make_fig5(load_run(fusion_path)), out_json.parent,
                       out_json.stem + "-modules")
    return [curve, *[p for p in fig5 if str(p).endswith(".png")]]
