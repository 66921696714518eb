"""A HumanoidMaze run file summarised for a benchmark report (`lsf bench maze`, issue 8 item 7).

``summarize(run.h5)`` reads one run file of any preset, complete or still running, and gives per
stage of its task sequence the episodes, the mean R and return of the first and last ``window``
episodes, the crawl's displacement and the turns' heading change and early ends, the wall and
simulated seconds and the modules created; for the maze stage also the calibrated subtask
durations, the first goal, the goal rate of the learning episodes, every greedy evaluation point
and the maze success (experiments.analysis.maze_success), and the subtask executions per primitive.
``plot_sequence`` draws R per episode over the whole sequence with the evaluations' goals.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.analysis.curves import unchained
from experiments.analysis.goal_touched import LAST_MAZE
from experiments.analysis.maze_success import final_evaluations, rule_of
from experiments.bench.learn import save_png
from experiments.config import config_from_dict
from experiments.run.runfile import attr_json, open_run, table_in

DEFINITIONS = {
    "R": "Σr/T of an episode (paper §2.2); return: Σr",
    "first_R/last_R": "mean over the stage's first/last `window` episodes (fewer if the stage "
                      "has fewer: see warnings); every per-episode mean of a stage leaves its "
                      "chained episodes (mixed primitive schedule, docs/maze.md §11) out",
    "chained": "a stage's chained episodes (mixed primitive schedule), counted in `episodes`, "
               "left out of its means and windows; their segments are not maze subtasks",
    "displacement_m": "base displacement along the episode's start heading [m], mean",
    "turn_rad": "heading change of the episode [rad], + = left, mean",
    "ended_early": "share of episodes that the Σr < min_return rule ended (return < "
                   "tasks.min_return, -40), i.e. before the max_time time-out (20 s): on "
                   "turn-left-scratch-3dof-quick-s0 this equals duration < 19.9 s episode for "
                   "episode; diverged episodes are counted apart",
    "wall_s/simulated_s": "sum of the stage's episodes' wall_s / duration columns (rows a branch "
                          "copied from its source, copied_from_branch_source, carry the "
                          "source's wall time)",
    "goal": "a maze learning episode whose return reaches the goal reward (10): "
            "experiments.analysis.goal_touched; an evaluation's goal column",
    "maze_success": "the goal in at least maze.success_fraction (today half; 2 of 3 for runs "
                    "made before) of the final greedy evaluations, which come after the last "
                    "maze episode; in progress: the last point, final false "
                    "(experiments.analysis.maze_success)",
    "effect": "a primitive's effect per execution as a maze action, bigger is better: the "
              "crawl's displacement along its own heading [m], a turn's heading change in its "
              "own direction [rad]; per window of 50 maze episodes: mean and SD",
    "connection": "each primitive B's effect per execution as a maze action, grouped by the "
                  "primitive executed before it in the same maze episode (start: B came first)",
    "stuck_ends": "maze learning episodes that the stuck rule ended (the torso on its back, "
                  "or motionless for stuck_time, 30 s): neither the goal nor the time-out nor "
                  "diverged (the episodes table has no end reason); flipped_before_stuck_time: "
                  "those shorter than stuck_time, which only a flip can end; by_last_actions: "
                  "by the episode's last two actions (the last ran when it stuck; start: it was "
                  "the first)",
    "config_durations": "MazeConfig.subtask_durations: the durations of the 'fixed' "
                        "calibration rule (the calibrated rule replaces them when H is built)",
    "evaluation episode": "episodes of the sequence done before the evaluation point; "
                          "maze_episode: maze episodes done before it",
}


#: maze episodes per window of a primitive's effect as a maze action
EFFECT_WINDOW = 50


class MazeBenchError(ValueError):
    """A run file that is not a HumanoidMaze run."""


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if len(x) else None


def _round(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(x, digits)


def _window_stats(rows: np.ndarray, task: str, min_return: float) -> dict[str, Any]:
    out: dict[str, Any] = {
        "episodes": [int(rows["episode"][0]), int(rows["episode"][-1])] if len(rows) else None,
        "R": _round(_mean(rows["R"])),
        "return": _round(_mean(rows["return"])),
    }
    if task != "maze":
        out["displacement_m"] = _round(_mean(rows["displacement"]))
        out["turn_rad"] = _round(_mean(rows["turn"]))
        out["ended_early"] = _round(_mean(rows["return"] < min_return), 3)
    return out


def _modules_created(modules: np.ndarray, start: int, end: int) -> dict[str, Any]:
    mine = modules[(modules["created"] >= start) & (modules["created"] < end)]
    return {
        "count": int(len(mine)),
        "ids": [int(i) for i in mine["id"]],
        "by_ls": {ls: int(np.count_nonzero(mine["ls"] == ls.encode()))
                  for ls in dict.fromkeys(mine["ls"].astype(str))},
        "spaces": sorted({s.decode() for s in mine["u_space"]}),
    }


def _stage(ep: np.ndarray, modules: np.ndarray, task: str, index: int, start: int,
           configured: int, window: int, min_return: float) -> dict[str, Any]:
    end = start + configured
    rows = ep[(ep["episode"] >= start) & (ep["episode"] < end)]
    wrong = rows["task"] != task.encode()
    if np.any(wrong):
        raise MazeBenchError(f"episode {int(rows['episode'][wrong][0])} is recorded as "
                             f"{rows['task'][wrong][0].decode()}, but the sequence has {task} "
                             f"there: the episodes table does not match the config")
    n = len(rows)
    state = "done" if n == configured else ("in progress" if n else "not started")
    everything, rows = rows, unchained(rows)
    out: dict[str, Any] = {
        "index": index,
        "task": task,
        "first_episode": start,
        "configured": configured,
        "episodes": n,
        "chained": n - len(rows),
        "state": state,
        f"first{window}": _window_stats(rows[:window], task, min_return),
        f"last{window}": _window_stats(rows[-window:], task, min_return),
        "mean_R": _round(_mean(rows["R"])),
        "mean_return": _round(_mean(rows["return"])),
        "diverged": int(np.count_nonzero(everything["diverged"])),
        "wall_s": round(float(everything["wall_s"].sum()), 1),
        "simulated_s": round(float(everything["duration"].sum()), 1),
        "modules_created": _modules_created(modules, start, end),
    }
    if task != "maze":
        out["ended_early"] = _round(_mean(rows["return"] < min_return), 3)
    return out


def _evaluation_points(evals: np.ndarray, maze_start: int) -> list[dict[str, Any]]:
    points = []
    for episode in np.unique(evals["episode"]):
        rows = evals[evals["episode"] == episode]
        ends = {e: int(np.count_nonzero(rows["end"] == e.encode()))
                for e in dict.fromkeys(rows["end"].astype(str))}
        points.append({
            "episode": int(episode),
            "maze_episode": int(episode) - maze_start,
            "goals": int(np.count_nonzero(rows["goal"])),
            "of": int(len(rows)),
            "mean_duration_s": _round(_mean(rows["duration"]), 2),
            "mean_actions": _round(_mean(rows["actions"].astype(float)), 1),
            "ends": ends,
        })
    return points


def subtask_effect(task: str, rows: np.ndarray) -> np.ndarray:
    """A primitive's effect per execution, bigger is better: the crawl's displacement along
    its own heading [m], a turn's heading change in its own direction [rad]."""
    if task == "crawl":
        return rows["displacement"]
    return -rows["turn"] if task == "turn-right" else rows["turn"]


def connection_matrix(subtasks: np.ndarray) -> list[dict[str, Any]]:
    """B's effect per execution grouped by the subtask executed before it in the same maze
    episode ("start": B was the episode's first action), from a ``subtasks`` table."""
    before = np.array([b"start"] * len(subtasks), dtype="S16")
    same = subtasks["episode"][1:] == subtasks["episode"][:-1]
    before[1:][same] = subtasks["task"][:-1][same]
    out = []
    for b in sorted(set(subtasks["task"].astype(str))):
        for a in ["start", *sorted(set(subtasks["task"].astype(str)))]:
            mine = subtasks[(subtasks["task"] == b.encode()) & (before == a.encode())]
            if len(mine):
                effect = subtask_effect(b, mine)
                out.append({"before": a, "after": b, "executions": int(len(mine)),
                            "effect_mean": float(effect.mean()),
                            "effect_sd": float(effect.std())})
    return out


def _effect_windows(task: str, rows: np.ndarray, maze_start: int,
                    width: int = EFFECT_WINDOW) -> list[dict[str, Any]]:
    """The primitive's mean effect per execution in windows of ``width`` maze episodes (does it
    get worse while it serves?)."""
    k = (rows["episode"] - maze_start) // width
    out = []
    for w in np.unique(k):
        mine = rows[k == w]
        effect = subtask_effect(task, mine)
        out.append({"maze_episodes": [int(w) * width, (int(w) + 1) * width - 1],
                    "executions": int(len(mine)), "effect_mean": _round(_mean(effect)),
                    "effect_sd": _round(float(np.std(effect)))})
    return out


def _goal_windows(goals: np.ndarray, width: int = EFFECT_WINDOW) -> list[dict[str, Any]]:
    """The goals of the maze's learning episodes in windows of ``width`` maze episodes."""
    return [{"maze_episodes": [a, a + width - 1], "episodes": int(len(goals[a:a + width])),
             "goals": int(np.count_nonzero(goals[a:a + width]))}
            for a in range(0, len(goals), width)]


def stuck_rule_ended(goal: np.ndarray, duration: np.ndarray, diverged: np.ndarray,
                     max_time: float) -> np.ndarray:
    """Per maze episode, whether the stuck rule ended it (flipped or motionless): neither the
    goal, nor the time-out (which ends at the first action boundary at or past ``max_time``),
    nor a diverged simulation."""
    return ~goal.astype(bool) & (duration < max_time) & ~diverged.astype(bool)


def _stuck_ends(rows: np.ndarray, goals: np.ndarray, subtasks: np.ndarray, max_time: float,
                stuck_time: float, width: int = EFFECT_WINDOW) -> dict[str, Any]:
    """The maze learning episodes that the stuck rule ended (docs/maze.md §3), read from the
    episodes table, which has no end reason: neither the goal nor the time-out (a time-out
    ends at the first action boundary at or past ``max_time``), nor diverged. Before
    ``stuck_time`` only "flipped" can end one. Per window of ``width`` maze episodes, and by the
    episode's last two actions: the last one ran when the robot was found stuck."""
    stuck = stuck_rule_ended(goals, rows["duration"], rows["diverged"], max_time)
    episodes = rows["episode"][stuck]
    of = subtasks["episode"]  # the episode of each execution, in order
    last = np.flatnonzero(np.r_[of[1:] != of[:-1], True]) if len(of) else np.zeros(0, int)
    last_of = dict(zip(of[last].tolist(), last.tolist(), strict=True))  # episode: its last row
    tasks = subtasks["task"].astype(str)
    pairs: dict[tuple[str, str], int] = {}
    for episode in episodes.tolist():
        i = last_of.get(episode)
        if i is None:
            continue
        first = i == 0 or of[i - 1] != episode
        key = ("start" if first else str(tasks[i - 1]), str(tasks[i]))
        pairs[key] = pairs.get(key, 0) + 1
    return {
        "episodes": int(stuck.sum()),
        "share": _round(_mean(stuck), 3),
        "flipped_before_stuck_time": int(np.count_nonzero(stuck & (rows["duration"] < stuck_time))),
        f"per_{width}_maze_episodes": [int(stuck[a:a + width].sum())
                                       for a in range(0, len(stuck), width)],
        "by_last_actions": [{"before": a, "last": b, "episodes": n} for (a, b), n in
                            sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0]))],
    }


def _subtask_table(subtasks: np.ndarray, order: list[str], maze_start: int) -> dict[str, Any]:
    """Per primitive (in ``order``, then any other): its executions as a maze action."""
    out: dict[str, Any] = {}
    recorded = set(subtasks["task"].astype(str))
    for task in [t for t in order if t in recorded] + sorted(recorded - set(order)):
        rows = subtasks[subtasks["task"] == task.encode()]
        out[task] = {
            "executions": int(len(rows)),
            "mean_duration_s": _round(_mean(rows["duration"])),
            "mean_displacement_m": _round(_mean(rows["displacement"])),
            "mean_turn_rad": _round(_mean(rows["turn"])),
            "mean_R": _round(_mean(rows["R"])),
            "learning_share": _round(_mean(rows["learning"]), 3),
            f"effect_per_{EFFECT_WINDOW}_maze_episodes": _effect_windows(task, rows, maze_start),
        }
    return out


def _maze(ep: np.ndarray, evals: np.ndarray, subtasks: np.ndarray, stage: dict[str, Any],
          config: dict[str, Any], calibration: Any, window: int) -> dict[str, Any]:
    maze_cfg = config.get("maze", {})  # as recorded, for the settings shown as they are
    parsed = config_from_dict(config)  # its own (or legacy) values
    own = parsed.maze
    start = stage["first_episode"]
    subtasks = subtasks[subtasks["episode"] >= start]  # not the chained episodes' segments
    rows = ep[(ep["episode"] >= start) & (ep["task"] == b"maze")]
    goals = rows["return"] >= own.goal_reward
    first = int(np.argmax(goals)) if np.any(goals) else None
    final = final_evaluations(evals, rule_of(config))
    tail = goals[-LAST_MAZE:]
    return {
        "state": stage["state"],
        "episodes": stage["episodes"],
        "primitives": own.primitives,
        "primitive_schedule": parsed.schedule.primitive_schedule,
        "calibration": {
            "durations": ({c["task"]: c["duration"] for c in calibration}
                          if isinstance(calibration, list) else None),
            "figures": calibration,
            "settings": maze_cfg.get("calibration"),
            "effect": ("a primitive's effect per execution as a maze action, bigger is better: the"
                       " crawl's displacement along its own heading [m], a turn's heading change "
                       "in its own direction [rad]; per window of 50 maze episodes: mean and SD"),
            "connection": ("each primitive B's effect per execution as a maze action, grouped by "
                           "the primitive executed before it in the same maze episode (start: B "
                           "came first)"),
            "config_durations": dict(own.subtask_durations),
            "bf_grid": own.bf_grid,
            "time_out_s": own.max_time,
        },
        "first_goal": None if first is None else {
            "episode": int(rows["episode"][first]), "maze_episode": first},
        "goals_learning": int(np.count_nonzero(goals)),
        "goal_rate_learning": _round(_mean(goals), 3),
        f"goal_rate_last{window}_learning": _round(_mean(goals[-window:]), 3),
        f"goals_per_{EFFECT_WINDOW}_maze_episodes": _goal_windows(goals),
        f"goals_last{LAST_MAZE}_learning": int(np.count_nonzero(tail)),
        "mean_duration_s": _round(_mean(rows["duration"]), 2),
        "mean_actions": _round(_mean(rows["actions"].astype(float)), 1),
        "stuck_ends": _stuck_ends(rows, goals, subtasks, own.max_time, own.stuck_time),
        "evaluations": _evaluation_points(evals, start),
        "final_evaluations": {
            "episode": final.episode,
            "maze_episode": None if final.episode is None else final.episode - start,
            "goals": final.goals,
            "of": final.evaluations,
            "fraction": _round(final.fraction, 3),
            "final": final.final,
            "min_goals": final.min_goals,
            "maze_success": final.success,
            "describe": final.describe(),
        },
        "subtasks": _subtask_table(subtasks, [t for t, _ in maze_cfg.get("subtask_durations",
                                                                         [])], start),
        "connection": connection_matrix(subtasks),
    }


def summarize(run_path: Path, window: int = 100) -> dict[str, Any]:
    """The report of HumanoidMaze run file ``run_path`` (``window`` episodes at each end of
    every stage). Raises RecordError (not a run file) or MazeBenchError (not a maze run)."""
    if window < 1:
        raise ValueError(f"window={window} must be at least 1")
    with open_run(run_path) as f:
        config = json.loads(f.attrs["config"])
        if config.get("task") != "maze" or not config.get("stages"):
            raise MazeBenchError(f"{run_path}: not a HumanoidMaze run (its task is "
                                 f"{config.get('task')!r}); lsf bench learn summarises it")
        ep = table_in(f, "episodes")
        modules = table_in(f, "modules")
        evals = table_in(f, "evaluations")
        subtasks = table_in(f, "subtasks")
        attrs = {
            "command": str(f.attrs.get("command", "")),
            "resumed_with": attr_json(f, "resumes", []),
            "branched_from": attr_json(f, "branch"),
            "calibration": attr_json(f, "calibration"),
            "git_commit": str(f.attrs.get("git_commit", "")),
            "step_function": str(f.attrs.get("step_function", "")),
            "physics_loop": str(f.attrs.get("physics_loop", "")),
        }
    from experiments.run.status import run_status

    min_return = float(config.get("tasks", {}).get("min_return", -40.0))
    configured = int(config["episodes"])
    stages, warnings, start = [], [], 0
    for i, (task, n) in enumerate(config["stages"]):
        stage = _stage(ep, modules, task, i, start, int(n), window, min_return)
        if isinstance(attrs["branched_from"], dict):
            copied = int(attrs["branched_from"].get("from_episode", 0))
            stage["copied_from_branch_source"] = max(0, min(stage["episodes"], copied - start))
        if 0 < stage["episodes"] < 2 * window:
            warnings.append(f"{task}: only {stage['episodes']} episodes, the first and last "
                            f"{window}-episode windows overlap")
        stages.append(stage)
        start += int(n)
    maze_stage = next((s for s in stages if s["task"] == "maze"), None)
    out: dict[str, Any] = {
        "run_file": str(run_path),
        **{k: attrs[k] for k in ("command", "resumed_with", "branched_from", "git_commit")},
        "preset": config.get("preset"),
        "sequence": [[t, int(n)] for t, n in config["stages"]],
        "seed": config.get("seed"),
        "step_function": attrs["step_function"],
        "physics_loop": attrs["physics_loop"],
        "episodes_done": int(len(ep)),
        "episodes_configured": configured,
        "complete": len(ep) >= configured,
        "status": run_status(Path(run_path)),
        "window": window,
        "stages": stages,
        "maze": (None if maze_stage is None else
                 _maze(ep, evals, subtasks, maze_stage, config, attrs["calibration"], window)),
        "wall_s": round(float(ep["wall_s"].sum()), 1),
        "simulated_s": round(float(ep["duration"].sum()), 1),
        "definitions": {**DEFINITIONS, "ended_early": DEFINITIONS["ended_early"].replace(
            "-40", f"{min_return:g}")},
        "summarized": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "warnings": warnings,
    }
    return out


def summary_lines(s: dict[str, Any]) -> list[str]:
    """A few lines of text for a terminal (the JSON holds everything)."""
    w = s["window"]
    lines = [f"{s['run_file']}: preset {s['preset']}, seed {s['seed']}, {s['step_function']}, "
             f"{s['episodes_done']}/{s['episodes_configured']} episodes "
             f"({'complete' if s['complete'] else 'not complete'})"]
    for st in s["stages"]:
        first, last = st[f"first{w}"], st[f"last{w}"]
        r = (f"R first {first['R']:+.3f} last {last['R']:+.3f}  " if st["episodes"] else "")
        lines.append(f"  {st['task']:<11}{st['episodes']:>5}/{st['configured']:<5} "
                     f"{st['state']:<12}{r}wall {st['wall_s'] / 3600:.2f} h")
    m = s["maze"]
    if m is not None:
        cal = m["calibration"]["durations"]
        lines.append("  calibrated durations " + (", ".join(f"{k} {v:.2f} s" for k, v in
                                                          cal.items()) if cal else "none"))
        fg = m["first_goal"]
        lines.append("  first goal " + ("none yet" if fg is None else
                                        f"at episode {fg['episode']} (maze episode "
                                        f"{fg['maze_episode']})")
                     + f"; {m['final_evaluations']['describe']}")
        st = m["stuck_ends"]
        top = st["by_last_actions"][:1]
        lines.append(f"  stuck ends {st['episodes']} of {m['episodes']} learning episodes"
                     + (f", most after {top[0]['before']} -> {top[0]['last']} "
                        f"({top[0]['episodes']})" if top else ""))
        if m["connection"]:
            lines.append("  connection while learning (B's mean effect by the subtask before it):")
            lines += [f"    {c['before']:>10} -> {c['after']:<10} {c['effect_mean']:+.3f} "
                      f"(sd {c['effect_sd']:.3f}, {c['executions']} executions)"
                      for c in m["connection"]]
    return lines


def plot_sequence(run_path: Path, out_png: Path, smooth: int = 25) -> Path:
    """R per episode over the whole sequence (stage boundaries marked; chained episodes marked
    apart) and the goals of the greedy evaluations on a second axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open_run(run_path) as f:
        ep = table_in(f, "episodes")
        evals = table_in(f, "evaluations")
        config = json.loads(f.attrs["config"])
        step_function = str(f.attrs.get("step_function", ""))
    fig, ax = plt.subplots(figsize=(10, 4.5))
    x, ch = ep["episode"], ep["chained"]
    ax.plot(x[~ch], ep["R"][~ch], ".", ms=2, alpha=0.4, color="C0", label="R = Σr/T per episode")
    if ch.any():  # marked, and left out of the running means
        ax.plot(x[ch], ep["R"][ch], "x", ms=3, alpha=0.6, color="C2",
                label="chained episodes (R of B's segments)")
    start, label = 0, f"running mean ({smooth}, within each stage)"
    for task, n in config["stages"]:
        ax.axvline(start, color="k", lw=0.6, ls="--")
        ax.text(start, 1.0, f" {task}", transform=ax.get_xaxis_transform(), va="top",
                fontsize=8)
        mine = (x >= start) & (x < start + int(n)) & ~ch
        k = min(smooth, int(np.count_nonzero(mine)) // 3)
        if k >= 2:
            ax.plot(x[mine][k - 1:], np.convolve(ep["R"][mine], np.ones(k) / k, mode="valid"),
                    "-", color="C1", lw=1.2, label=label)
            label = "_"
        start += int(n)
    ax.set_xlim(-0.5, start + 1)
    ax.set_xlabel("episode of the sequence")
    ax.set_ylabel("R [1/s]")
    if len(evals):
        ax2 = ax.twinx()
        pts = np.unique(evals["episode"])
        goals = [int(np.count_nonzero(evals["goal"][evals["episode"] == p])) for p in pts]
        ax2.plot(pts, goals, "s-", color="C3", ms=4, clip_on=False,
                 label="greedy evaluations: goals of 3")
        ax2.set_ylim(-0.2, 3.2)
        ax2.set_yticks([0, 1, 2, 3])
        ax2.set_ylabel("goals in the 3 evaluations", color="C3")
        ax2.legend(loc="lower right", fontsize=8)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(f"{Path(run_path).stem}: preset {config.get('preset')}, seed "
                 f"{config.get('seed')}, {step_function}, {len(ep)}/{config['episodes']} episodes")
    return save_png(fig, out_png)
