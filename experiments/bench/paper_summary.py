"""The paper runs' result in one file (issue 18 §4): per run and branch its maze success, first
goal, goal rate and primitives' figures (from :func:`experiments.bench.maze.summarize`), and per
mode of the primitives in the maze the successes over the runs it has, the runs' own maze stages
(the paper's experiment, beside its 9/10) apart from the branches.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.analysis.modes import source_seed
from experiments.bench.maze import summarize
from experiments.config import preset

#: the paper's Fig. 6 result: 9 of its 10 runs found the path
PAPER_SUCCESSES = (9, 10)
WINDOW = 100


def variant(mode: str, preset_name: str | None, calibration: Any,
            schedule: str | None = "sequential") -> str:
    """What a run's maze is counted as: its mode, its durations' clamp where it is not its
    preset's (``lsf run --duration-range``: a test of the clamp, not one of the four modes) and
    its primitive schedule where it is not the paper's (``--primitive-schedule mixed``, the
    paper's remedy: other primitives, not another mode)."""
    out = mode
    got = calibration.get("duration_range") if isinstance(calibration, dict) else None
    own = preset(preset_name or "paper", task="maze").maze.calibration.duration_range
    if got is not None and tuple(map(float, got)) != tuple(own):
        out += f", durations {float(got[0]):g}-{float(got[1]):g} s"
    if schedule not in (None, "sequential"):
        out += f", {schedule} schedule"
    return out


def group(run: dict[str, Any]) -> str:
    """The modes table's row of a run entry: its variant, marked ", branch" for a branch's maze
    (a replicate from a stage snapshot with a new stream), so that the runs' own maze stages,
    the paper's experiment, are counted apart from the branches of the same mode."""
    return run["variant"] + (", branch" if run["branch"] else "")


def _run_entry(path: Path) -> dict[str, Any]:
    s = summarize(path, WINDOW)
    maze = s["maze"] or {}
    final = maze.get("final_evaluations", {})
    branch = s["branched_from"]
    stages = {st["task"]: {
        "state": st["state"], "episodes": st["episodes"],
        f"first{WINDOW}_R": st[f"first{WINDOW}"]["R"], f"last{WINDOW}_R": st[f"last{WINDOW}"]["R"],
        **({f"last{WINDOW}_turn_rad": st[f"last{WINDOW}"].get("turn_rad")}
           if st["task"].startswith("turn") else {}),
        **({f"last{WINDOW}_displacement_m": st[f"last{WINDOW}"].get("displacement_m")}
           if st["task"] == "crawl" else {}),
    } for st in s["stages"]}
    return {
        "run_file": str(path),
        "seed": s["seed"],
        "branch": None if not isinstance(branch, dict) else {
            "source": branch.get("source"), "from_episode": branch.get("from_episode"),
            "source_seed": branch.get("source_seed")},
        "mode": maze.get("primitives"),
        "variant": variant(str(maze.get("primitives")), s.get("preset"),
                           (maze.get("calibration") or {}).get("settings"),
                           maze.get("primitive_schedule")),
        "step_function": s["step_function"],
        "complete": s["complete"],
        "episodes": [s["episodes_done"], s["episodes_configured"]],
        "maze_success": final.get("maze_success"),
        "final": final.get("final"),
        "goals": final.get("goals"),
        "of": final.get("of"),
        "final_ends": next((pt["ends"] for pt in maze.get("evaluations", [])
                            if pt["episode"] == final.get("episode")), None),
        "stuck_ends": maze.get("stuck_ends"),
        "first_goal_maze_episode": (maze.get("first_goal") or {}).get("maze_episode"),
        "greedy_points": [[pt["maze_episode"], pt["goals"], pt["of"]]
                          for pt in maze.get("evaluations", [])],
        f"goal_rate_last{WINDOW}": maze.get(f"goal_rate_last{WINDOW}_learning"),
        "calibrated_durations_s": (maze.get("calibration") or {}).get("durations"),
        "stages": stages,
        "goals_per_50_maze_episodes": maze.get("goals_per_50_maze_episodes"),
        "primitives_in_maze": {task: v.get("effect_per_50_maze_episodes")
                               for task, v in (maze.get("subtasks") or {}).items()},
    }


def summarize_runs(paths: Sequence[Path], command: str = "") -> dict[str, Any]:
    """The summary of run files ``paths`` (complete or not; the incomplete are listed, not
    counted)."""
    runs = [_run_entry(Path(p)) for p in paths]
    modes: dict[str, dict[str, Any]] = {}
    for r in runs:
        m = modes.setdefault(group(r), {"runs": 0, "successes": 0, "seeds": [],
                                              "not_final": []})
        if r["complete"] and r["final"]:
            m["runs"] += 1
            m["successes"] += bool(r["maze_success"])
            m["seeds"].append(source_seed(r))
        else:
            m["not_final"].append(r["run_file"])
    return {
        "command": command,
        "summarized": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "paper": {"successes": PAPER_SUCCESSES[0], "runs": PAPER_SUCCESSES[1]},
        "modes": modes,
        "runs": runs,
        "definitions": {
            "maze_success": "the goal in at least half of the run's final greedy evaluations "
                            "(experiments.analysis.maze_success; its own rule)",
            "modes": "per row, the complete runs counted: a variant (below), with \", branch\" "
                     "for branches, so that the runs' own maze stages (the paper's "
                     "experiment) are not counted with the branches of their mode",
            "mode": "maze.primitives of the run's maze stage: learning (the paper's), frozen, "
                    "fixed, reselect (docs/maze.md §8a)",
            "seeds": "per mode, the seed of each run whose primitives the maze used (a "
                     "branch's source seed)",
            "final_ends": "how the final greedy evaluations ended, by Maze.end_reason: goal, "
                          "time-out, flipped (the torso on its back), motionless (docs/maze.md "
                          "§3)",
            "stuck_ends": "the maze learning episodes the stuck rule ended, mostly flips "
                          "(lsf bench maze's stuck_ends)",
            "variant": "what the modes count: the mode, with the calibrated durations' clamp "
                       "where it is not the preset's (lsf run --duration-range) and the "
                       "primitive schedule where it is not sequential (--primitive-schedule)",
            "greedy_points": "every evaluation point of the maze stage: [maze episode, goals, "
                             "evaluations] (a policy can find the path on the way and lose it)",
            f"goal_rate_last{WINDOW}": f"share of the last {WINDOW} maze learning episodes "
                                       "that reached the goal",
        },
    }


def ends(counts: dict[str, int] | None) -> str:
    """A row's end reasons, most first: "flipped 9, time-out 1"."""
    if not counts:
        return "-"
    return ", ".join(f"{k} {n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def stuck(stuck_ends: dict[str, Any] | None) -> str:
    """A row's stuck ends: "354 (0.708; turn-right -> turn-left 163)"."""
    if not stuck_ends:
        return "-"
    pairs = stuck_ends["by_last_actions"]
    top = f"; {pairs[0]['before']} -> {pairs[0]['last']} {pairs[0]['episodes']}" if pairs else ""
    return f"{stuck_ends['episodes']} ({stuck_ends['share']}{top})"


def best_point(points: list[list[int]] | None) -> str:
    """A row's best evaluation point on the way, the earliest of the best: "175: 3/3"."""
    best = max(points or [], key=lambda p: (p[1] / p[2] if p[2] else 0.0, -p[0]), default=None)
    return f"{best[0]}: {best[1]}/{best[2]}" if best and best[1] else "-"


def markdown(summary: dict[str, Any]) -> str:
    """The summary as a Markdown page: the modes' counts, then one row per run."""
    p = summary["paper"]
    lines = ["# Paper runs: maze success", "", f"Made by `{summary['command']}` on "
             f"{summary['summarized']}.", "",
             "| mode (branch: from a run's snapshot) | successes | runs (source seeds) | paper |",
             "| --- | --- | --- | --- |"]
    for row, m in summary["modes"].items():
        paper = f"{p['successes']}/{p['runs']}" if row == "learning" else "-"
        lines.append(f"| {row} | {m['successes']} | {m['runs']} ({', '.join(map(str, m['seeds']))}"
                     f") | {paper} |")
    lines += ["", "| run | mode | episodes | maze success | goals | final ends | first goal "
              f"(maze ep.) | best greedy point (maze ep.: goals) | goal rate last {WINDOW} | "
              "stuck (learning; most after) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in summary["runs"]:
        verdict = ("yes" if r["maze_success"] else "no") if r["final"] else "not final"
        first = r["first_goal_maze_episode"]
        lines.append(f"| {Path(r['run_file']).name} | {r['variant']} | {r['episodes'][0]}/"
                     f"{r['episodes'][1]} | {verdict} | {r['goals']} of {r['of']} | "
                     f"{ends(r['final_ends'])} | "
                     f"{'-' if first is None else first} | "
                     f"{best_point(r['greedy_points'])} | "
                     f"{r[f'goal_rate_last{WINDOW}']} | "
                     f"{stuck(r['stuck_ends'])} |")
    return "\n".join(lines) + "\n"
