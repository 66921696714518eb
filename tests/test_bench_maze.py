"""`lsf bench maze`: a HumanoidMaze run file summarised per stage (experiments.bench.maze), on the
smoke preset's maze run (tests/conftest.py: smoke_maze, made once per session)."""

from __future__ import annotations

import collections
import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from click.testing import CliRunner

from experiments.bench.maze import summarize
from experiments.bench.paper_summary import best_point
from experiments.run.runfile import open_run, read_table
from lsf_cli.main import cli

WINDOW = 4  # the smoke stages have 16, 8, 8 and 4 episodes


def test_stages_counts_and_evaluations_of_the_smoke_maze(smoke_maze: Any) -> None:
    s = summarize(smoke_maze.path, WINDOW)
    stages = [tuple(x) for x in smoke_maze.config.stages]
    assert [(st["task"], st["configured"]) for st in s["stages"]] == stages
    ep = read_table(smoke_maze.path)
    assert s["episodes_done"] == len(ep) == sum(st["episodes"] for st in s["stages"])
    assert s["episodes_configured"] == smoke_maze.config.episodes and s["complete"]
    assert [st["state"] for st in s["stages"]] == ["done"] * len(stages)
    assert s["preset"] == "smoke" and s["seed"] == 0 and s["branched_from"] is None
    # the windows are the stage's own first and last episodes
    turn_left = s["stages"][1]
    start = turn_left["first_episode"]
    assert start == stages[0][1]
    assert turn_left[f"first{WINDOW}"]["episodes"] == [start, start + WINDOW - 1]
    assert np.isclose(turn_left[f"last{WINDOW}"]["R"],
                      ep["R"][start + stages[1][1] - WINDOW:start + stages[1][1]].mean(),
                      atol=1e-4)
    assert "ended_early" in turn_left and "turn_rad" in turn_left[f"last{WINDOW}"]
    assert np.isclose(sum(st["wall_s"] for st in s["stages"]), ep["wall_s"].sum(), atol=0.3)
    modules = read_table(smoke_maze.path, "modules")
    assert sum(st["modules_created"]["count"] for st in s["stages"]) == len(modules)
    # the maze stage: calibration, evaluations, subtasks
    maze = s["maze"]
    evals = read_table(smoke_maze.path, "evaluations")
    assert len(evals) and maze["evaluations"]
    assert sum(p["of"] for p in maze["evaluations"]) == len(evals)
    last = evals[evals["episode"] == len(ep)]  # after the last maze episode
    assert maze["final_evaluations"]["episode"] == len(ep)
    assert maze["final_evaluations"]["goals"] == int(last["goal"].sum())
    assert maze["final_evaluations"]["of"] == len(last) == smoke_maze.config.maze.final_evaluations
    assert maze["final_evaluations"]["final"] and maze["final_evaluations"]["min_goals"] == 2
    with open_run(smoke_maze.path) as f:
        calibration = json.loads(f.attrs["calibration"])
    assert maze["calibration"]["durations"] == {c["task"]: c["duration"] for c in calibration}
    subtasks = read_table(smoke_maze.path, "subtasks")
    assert sum(v["executions"] for v in maze["subtasks"].values()) == len(subtasks)
    right = subtasks[subtasks["task"] == b"turn-right"]  # the smoke maze: 4 episodes, 1 window
    (window,) = maze["subtasks"]["turn-right"]["effect_per_50_maze_episodes"]
    assert window["maze_episodes"] == [0, 49] and window["executions"] == len(right)
    assert np.isclose(window["effect_mean"], -right["turn"].mean(), atol=1e-4)  # its direction
    goals = ep["return"][ep["task"] == b"maze"] >= 10.0
    assert maze["goals_learning"] == int(goals.sum())
    assert (maze["first_goal"] is None) == (not goals.any())


def test_a_run_in_progress_says_so(smoke_maze: Any, tmp_path: Path) -> None:
    """A copy cut back to 20 episodes, as an interrupted run's file is (rows flushed per
    episode; no calibration, evaluations or subtasks before the maze stage)."""
    path = tmp_path / "cut.h5"
    shutil.copy(smoke_maze.path, path)
    with h5py.File(path, "r+") as f:
        f["episodes"].resize((20,))
        for table in ("evaluations", "subtasks"):
            f[table].resize((0,))
        del f.attrs["calibration"]
    s = summarize(path, WINDOW)
    assert not s["complete"] and s["episodes_done"] == 20
    assert [st["episodes"] for st in s["stages"]] == [16, 4, 0, 0]
    assert [st["state"] for st in s["stages"]] == ["done", "in progress", "not started",
                                                    "not started"]
    assert s["stages"][2][f"first{WINDOW}"]["R"] is None
    assert s["maze"]["state"] == "not started" and s["maze"]["evaluations"] == []
    assert s["maze"]["calibration"]["durations"] is None
    assert s["maze"]["final_evaluations"]["maze_success"] is False


def test_cli_writes_json_and_png_and_refuses_other_files(smoke_maze: Any,
                                                         tmp_path: Path) -> None:
    out = tmp_path / "bench" / "maze.json"
    res = CliRunner().invoke(cli, ["bench", "maze", str(smoke_maze.path), "--window",
                                   str(WINDOW), "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    written = json.loads(out.read_text())
    assert [st["task"] for st in written["stages"]] == [t for t, _ in smoke_maze.config.stages]
    assert written["maze"]["evaluations"]
    assert out.with_suffix(".png").stat().st_size > 1000
    # a crawl run is a run file, but not a maze run
    crawl = tmp_path / "crawl.h5"
    res = CliRunner().invoke(cli, ["run", "crawl", "--preset", "smoke", "--episodes", "1",
                                   "--out", str(crawl)])
    assert res.exit_code == 0, res.output
    text = tmp_path / "notes.h5"
    text.write_text("not a run\n")
    for path, why in ((crawl, "not a HumanoidMaze run"), (text, "not a readable HDF5 file"),
                      (tmp_path / "missing.h5", "no such run file")):
        res = CliRunner().invoke(cli, ["bench", "maze", str(path)])
        assert res.exit_code == 2, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and why in lines[0], res.output


def test_the_summary_counts_each_mode_from_the_runs(smoke_maze, tmp_path: Path) -> None:
    out = tmp_path / "summary.json"
    res = CliRunner().invoke(cli, ["bench", "summary", str(smoke_maze.path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads(out.read_text())
    (run,) = s["runs"]
    evals = read_table(smoke_maze.path, "evaluations")
    final = evals[evals["episode"] == evals["episode"].max()]
    assert (run["goals"], run["of"]) == (int(final["goal"].sum()), len(final))
    assert run["maze_success"] == (2 * int(final["goal"].sum()) >= len(final))
    ends = collections.Counter(final["end"].astype(str))
    assert run["final_ends"] == dict(ends) and sum(ends.values()) == len(final)
    assert run["stuck_ends"] == summarize(smoke_maze.path)["maze"]["stuck_ends"]
    # every evaluation point on the way, the final one last, and the best of them in the row
    points = [(int(np.count_nonzero(evals[evals["episode"] == ep]["goal"])),
               int(np.count_nonzero(evals["episode"] == ep))) for ep in np.unique(evals["episode"])]
    assert [(g, n) for _, g, n in run["greedy_points"]] == points
    assert run["greedy_points"][-1][1:] == [run["goals"], run["of"]]
    assert s["modes"] == {"learning": {"runs": 1, "successes": int(run["maze_success"]),
                                       "seeds": [0], "not_final": []}}
    assert s["paper"] == {"successes": 9, "runs": 10} and "lsf bench summary" in s["command"]
    md = out.with_suffix(".md").read_text()
    assert "| learning |" in md
    row = next(line for line in md.splitlines() if line.startswith(f"| {smoke_maze.path.name} |"))
    assert all(f"{k} {n}" in row for k, n in ends.items()), row
    assert f"| {best_point(run['greedy_points'])} |" in row


def test_the_best_greedy_point_is_the_earliest_of_the_highest_share() -> None:
    """Seed 3's maze found the path at maze episode 175 (3 of 3) and lost it (0 of 10 at 500):
    the summary's row names the point, by share of its evaluations, not by count."""
    assert best_point([[25, 0, 3], [175, 3, 3], [400, 3, 3], [500, 5, 10]]) == "175: 3/3"
    assert best_point([[25, 2, 3], [500, 6, 10]]) == "25: 2/3"
    assert best_point([[25, 0, 3], [500, 0, 10]]) == best_point([]) == "-"


def test_the_summary_counts_a_mixed_schedule_apart_from_the_modes(smoke_maze: Any,
                                                                 smoke_mixed: Any,
                                                                 tmp_path: Path) -> None:
    """A run with the paper's remedy (--primitive-schedule mixed) learned other primitives: its
    maze is not one more run of its mode, so the summary counts it under its own variant."""
    assert summarize(smoke_maze.path)["maze"]["primitive_schedule"] == "sequential"
    assert summarize(smoke_mixed.path)["maze"]["primitive_schedule"] == "mixed"
    out = tmp_path / "summary.json"
    res = CliRunner().invoke(cli, ["bench", "summary", str(smoke_maze.path),
                                   str(smoke_mixed.path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads(out.read_text())
    assert [r["variant"] for r in s["runs"]] == ["learning", "learning, mixed schedule"]
    assert sorted(s["modes"]) == ["learning", "learning, mixed schedule"]
    assert all(m["runs"] == 1 for m in s["modes"].values())
    assert "| learning, mixed schedule |" in out.with_suffix(".md").read_text()


def test_the_summary_draws_the_maze_stage_by_mode(smoke_maze: Any, tmp_path: Path) -> None:
    """A run, a frozen branch of it and a learning branch with another durations' clamp: the
    figure has each one's goals and stuck ends per learning episode and each primitive's effect
    per execution, per window, as the JSON gives them (a run's own maze stage paler); the
    clamp's branch is counted apart from the learning mode, drawn in its colour with crosses."""
    from experiments.analysis.modes import MODE_COLORS, OWN_ALPHA, make_modes_figure
    from experiments.run.runner import Branch, run
    from tasks.maze_calibration import CalibrationConfig

    branch, clamp = tmp_path / "frozen.h5", tmp_path / "clamp.h5"
    maze = smoke_maze.config.maze
    config = dataclasses.replace(smoke_maze.config, seed=3, maze=dataclasses.replace(
        maze, primitives="frozen"))
    run(config, branch, branch=Branch(smoke_maze.path, 32), command="pytest")
    config = dataclasses.replace(smoke_maze.config, seed=3, maze=dataclasses.replace(
        maze, calibration=CalibrationConfig(duration_range=(0.05, 0.1))))
    run(config, clamp, branch=Branch(smoke_maze.path, 32), command="pytest")
    out = tmp_path / "summary.json"
    res = CliRunner().invoke(cli, ["bench", "summary", str(smoke_maze.path), str(branch),
                                   str(clamp), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.with_suffix(".png").stat().st_size > 0 and out.with_suffix(".pdf").exists()
    s = json.loads(out.read_text())
    assert [r["mode"] for r in s["runs"]] == ["learning", "frozen", "learning"]
    assert [r["variant"] for r in s["runs"]] == ["learning", "frozen",
                                                 "learning, durations 0.05-0.1 s"]
    # the run's own maze stage (the paper's experiment) is counted apart from the branches
    assert {k: m["runs"] for k, m in s["modes"].items()} == {
        "learning": 1, "frozen, branch": 1, "learning, durations 0.05-0.1 s, branch": 1}
    # a branch is counted by its source's seed (0), not its own (3)
    assert {k: m["seeds"] for k, m in s["modes"].items()} == {
        "learning": [0], "frozen, branch": [0], "learning, durations 0.05-0.1 s, branch": [0]}
    assert "| clamp.h5 | learning, durations 0.05-0.1 s |" in out.with_suffix(".md").read_text()
    fig = make_modes_figure(s["runs"])
    lines = {line.get_gid(): line for ax in fig.axes for line in ax.get_lines()}
    for r in s["runs"]:
        name = Path(r["run_file"]).stem
        ep = read_table(Path(r["run_file"]))
        maze = ep[ep["task"] == b"maze"]
        goal = lines[f"goals:{name}"]
        assert list(goal.get_ydata()) == [float(np.mean(maze["return"] >= 10.0))]
        assert goal.get_color() == MODE_COLORS[r["mode"]]
        assert goal.get_marker() == ("o" if r["variant"] == r["mode"] else "x")
        assert goal.get_alpha() == (1.0 if r["branch"] else OWN_ALPHA)
        windows = r["goals_per_50_maze_episodes"]
        stuck = r["stuck_ends"]["per_50_maze_episodes"]
        assert list(lines[f"stuck:{name}"].get_ydata()) == [
            n / w["episodes"] for n, w in zip(stuck, windows, strict=True)]
        assert r["primitives_in_maze"]  # the maze ran its primitives
        for task, windows in r["primitives_in_maze"].items():
            assert list(lines[f"effect:{task}:{name}"].get_ydata()) == [
                w["effect_mean"] for w in windows]
    assert fig.get_suptitle().endswith("runs; source seeds 0; 3 runs and branches")


def test_the_stuck_ends_are_the_episodes_the_stuck_rule_ended() -> None:
    """The episodes table has no end reason; the evaluations table has: on seed 0's paper run
    (mostly flips, some time-outs, one goal), the rule by which `stuck_ends` reads the learning
    episodes picks out exactly the evaluations that ended flipped or motionless."""
    from experiments.bench.maze import stuck_rule_ended

    path = Path(__file__).resolve().parents[1] / "bench/results/paper-quick/maze-s0.h5"
    with open_run(path) as f:
        max_time = json.loads(f.attrs["config"])["maze"]["max_time"]
    evals = read_table(path, "evaluations")
    got = stuck_rule_ended(evals["goal"], evals["duration"], np.zeros(len(evals), bool), max_time)
    stuck = np.isin(evals["end"], [b"flipped", b"motionless"])
    assert 0 < stuck.sum() < len(evals) and np.array_equal(got, stuck)
    s = summarize(path)["maze"]["stuck_ends"]
    assert s["episodes"] == sum(s["per_50_maze_episodes"]) == sum(
        p["episodes"] for p in s["by_last_actions"]) > 0
    assert s["flipped_before_stuck_time"] <= s["episodes"]
