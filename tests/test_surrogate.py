"""The maze surrogate (experiments/maze_study/surrogate.py, lsf maze surrogate; docs/maze.md): the
real maze task, BFs, LS-planning module and calibration with kinematic primitives."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import experiments.maze_study.surrogate as S
from experiments.config import preset
from experiments.run.runfile import Recorder
from lsf_cli.main import cli
from tasks.maze import Maze

CONFIG = preset("paper", task="maze")


def sim_at(x: float, y: float, psi: float) -> S.SurrogateSim:
    maze = Maze(maze=CONFIG.maze)
    sim = S.SurrogateSim(maze.segments, 0.1)
    sim.x, sim.y, sim.psi = x, y, psi
    return sim


def test_the_walls_stop_the_body_at_its_radius_and_let_it_slide() -> None:
    rng = np.random.default_rng(0)
    crawl = S.ActionModel(0.5, 0.0)
    head_on = sim_at(-0.8, 0.0, math.pi)  # towards the left outer wall
    for _ in range(50):
        head_on.advance(crawl, 0.2, rng)
    assert -1.0 + 0.1 - 1e-9 <= head_on.x < -0.85 and head_on.y == pytest.approx(0.0)
    slanted = sim_at(-0.8, 0.0, math.pi - 0.5)  # 29° off the wall: it slides along (+y)
    for _ in range(10):
        slanted.advance(crawl, 0.2, rng)
    assert slanted.x >= -0.9 - 1e-9 and slanted.y > 0.3
    inner = sim_at(-0.3, 0.5, 0.0)  # towards the slanted inner wall at x ≈ 0
    for _ in range(20):
        inner.advance(crawl, 0.2, rng)
    assert inner.x < 0.0  # never through it


def test_the_surrogate_starts_where_the_maze_starts() -> None:
    maze = Maze(maze=CONFIG.maze)
    sim = S.SurrogateSim(maze.segments, 0.1)
    maze.start(sim)  # type: ignore[arg-type]
    x = maze.observe_state(sim)  # type: ignore[arg-type]
    p = maze.start_pose.base_pos
    assert x == pytest.approx([p[0], p[1], 0.0, -1.0], abs=1e-6)  # heading −y
    assert maze.done(sim) == (False, False)  # type: ignore[arg-type]


def test_planning_is_the_only_difference_and_runs_repeat() -> None:
    """With θ starting at 0 and no reward before the goal, Dyna-MG and plain Q(λ) take the same
    actions until the first goal: the same module, only planning differs. Seed 3 reaches the
    goal in its 6th episode with both; after it, planning makes them part."""
    config = dataclasses.replace(CONFIG, dyna=dataclasses.replace(CONFIG.dyna, theta_init=0.0))
    settings = S.SurrogateSettings(episodes=8, eval_every=4, n_eval=1)
    d = S.run_seed(config, S.DEFAULT_MODEL, "dyna", 3, settings)
    q = S.run_seed(config, S.DEFAULT_MODEL, "qlambda", 3, settings)
    assert d["first_goal"] == q["first_goal"] == 6
    assert d["goal_rate"] != q["goal_rate"]  # planning on the goal's reward changes the rest
    assert S.run_seed(config, S.DEFAULT_MODEL, "dyna", 3, settings) == d
    assert [e["episode"] for e in d["evaluations"]] == [4, 8]


def test_calibration_of_the_default_model_is_the_real_one() -> None:
    cal = {c["task"]: c for c in S.study([0], CONFIG, S.DEFAULT_MODEL,
                                        S.SurrogateSettings(episodes=1, eval_every=1, n_eval=1),
                                        learners=("dyna",))["settings"]["durations"]}
    lo, hi = CONFIG.maze.calibration.duration_range
    crawl = S.DEFAULT_MODEL.action("crawl")
    expect = min(hi, max(lo, 0.5 * CONFIG.maze.bf_spacing / crawl.speed))
    assert cal["crawl"]["duration"] == pytest.approx(expect)
    left = S.DEFAULT_MODEL.action("turn-left").turn_rate
    assert cal["turn-left"]["duration"] == pytest.approx(min(hi, max(lo, math.pi / 4 / left)))


def test_the_model_is_fitted_from_a_run_files_primitive_episodes(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    with Recorder.create(path, CONFIG.to_dict()) as rec:
        for i, (task, d, turn) in enumerate([("crawl", 2.0, 0.0), ("crawl", 4.0, 0.0),
                                             ("crawl", 6.0, 0.0), ("turn-left", 0.1, 4.0),
                                             ("turn-right", 0.1, -6.0)]):
            rec.append("episodes", {"episode": i, "task": task, "task_episode": i,
                                    "duration": 20.0, "displacement": d, "turn": turn})
    model = S.fit_model(path)
    assert model.action("crawl").speed == pytest.approx(0.2)
    assert model.action("crawl").speed_sd == pytest.approx(np.std([0.1, 0.2, 0.3]) * math.sqrt(20))
    assert model.action("turn-left").turn_rate == pytest.approx(0.2)
    assert model.action("turn-right").turn_rate == pytest.approx(-0.3)
    assert "last 3 episodes" in model.source
    crawl_only = tmp_path / "crawl.h5"
    with Recorder.create(crawl_only, CONFIG.to_dict()) as rec:
        rec.append("episodes", {"episode": 0, "task": "crawl", "duration": 20.0,
                                "displacement": 8.0, "turn": 0.0})
    partial = S.fit_model(crawl_only)
    assert partial.action("crawl").speed == pytest.approx(0.4)
    assert partial.action("turn-left") == S.DEFAULT_MODEL.action("turn-left")
    assert "turn-left: the default" in partial.source


def test_lsf_maze_surrogate_writes_its_json_and_refuses_bad_seeds(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    r = CliRunner().invoke(cli, ["maze", "surrogate", "--seeds", "0", "--episodes", "2",
                                 "--jobs", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["seeds"] == [0]
    for lr in ("dyna", "qlambda"):
        assert {"first_goal_median", "final_eval_success"} <= set(data[lr])
    assert data["settings"]["dyna"]["n_planning"] == CONFIG.dyna.n_planning
    assert data["settings"]["qlambda"]["n_planning"] == 0
    bad = CliRunner().invoke(cli, ["maze", "surrogate", "--seeds", "5-2"])
    assert bad.exit_code == 2 and len(bad.output.strip().splitlines()) == 1
