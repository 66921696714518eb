"""The maze stage in the engine (lsf/engine.py, docs/maze.md): calibrated subtask durations,
subtask rows, greedy evaluations that leave the learning run unchanged, frozen primitives, and
checkpoints saved before these existed. Real code, real ODE: a tiny smoke HumanoidMaze
sequence (crawl 2, turn-left 2, turn-right 2, maze 3; smoke episode lengths)."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest

import experiments.run.runner as runner
from experiments.config import RunConfig, preset
from lsf.engine import Fusion
from robot.sim import Simulator
from tasks.maze import Maze, placed_pose

STAGES = (("crawl", 2), ("turn-left", 2), ("turn-right", 2), ("maze", 3))
N_PRIMITIVE = 6


def tiny(**maze: Any) -> RunConfig:
    config = preset("smoke", task="maze", seed=3)
    return dataclasses.replace(config, stages=STAGES, episodes=sum(n for _, n in STAGES),
                               maze=dataclasses.replace(config.maze, **maze))


def run(config: RunConfig, evaluate_every: int = 0
        ) -> tuple[Fusion, list[tuple], list[tuple[str, dict]], list[dict], np.random.Generator]:
    f = runner.make_agent(config)
    assert isinstance(f, Fusion)
    sim = Simulator(config.physics.sim_config())
    rng = np.random.default_rng(config.seed)
    results, events, evals = [], [], []
    for _ in range(config.episodes):
        res, row = f.episode(sim, rng)
        results.append((row["task"], row["module"], res.ret, res.R, res.duration, res.actions,
                        res.steps, res.displacement, res.turn, res.goal))
        events += f.drain_events()
        if evaluate_every and row["task"] == "maze" and f.episode_index % evaluate_every == 0:
            evals += f.evaluate(sim, config.seed, f.episode_index, n=2)
            events += f.drain_events()
    return f, results, events, evals, rng


@pytest.fixture(scope="module")
def plain() -> tuple:
    return run(tiny())


def arrays_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_evaluations_leave_the_learning_run_unchanged(plain: tuple) -> None:
    f, results, events, _, rng = plain
    g, results_e, events_e, evals, rng_e = run(tiny(), evaluate_every=1)
    assert results_e == results  # the same learning episodes, bit for bit
    assert rng_e.bit_generator.state == rng.bit_generator.state
    arrays_equal(g.state_dict(), f.state_dict())
    assert events_e == events  # evaluations emit no rows of the learning run
    assert len(evals) == 3 * 2
    assert [(e["episode"], e["index"]) for e in evals] == [
        (N_PRIMITIVE + k, i) for k in (1, 2, 3) for i in (0, 1)]
    for e in evals:
        assert set(e) == {"episode", "index", "return", "goal", "duration", "actions", "end",
                          "start_x", "start_y", "start_heading"}
        assert e["actions"] >= 1 and e["duration"] > 0
        assert e["end"] in ("goal", "time-out", "flipped", "motionless", "diverged")
    # its own stream: the same call gives the same rows, and changes nothing either
    before = g.state_dict()
    sim = Simulator(g.config.physics.sim_config())
    again = g.evaluate(sim, g.config.seed, N_PRIMITIVE + 3, n=2)
    assert again == evals[-2:]
    arrays_equal(g.state_dict(), before)


def test_the_evaluations_of_a_point_start_apart_and_differ(plain: tuple) -> None:
    """Each evaluation starts from its own draw in the disc and heading range around the
    maze's start, so the episodes of one point are a sample, not one episode repeated."""
    f = plain[0]
    m = f.config.maze
    sim = Simulator(f.config.physics.sim_config())
    rows = f.evaluate(sim, f.config.seed, N_PRIMITIVE + 3, n=5)
    starts = {(r["start_x"], r["start_y"], r["start_heading"]) for r in rows}
    assert len(starts) == 5
    for x, y, psi in starts:
        assert math.hypot(x - m.start[0] * m.L, y - m.start[1] * m.L) <= m.eval_start_radius
        assert abs(psi - m.start_heading) <= math.radians(m.eval_start_heading)
    assert len({(r["duration"], r["return"], r["actions"]) for r in rows}) > 1


def test_a_fixed_start_draws_nothing_and_is_the_learning_episodes_start() -> None:
    """eval_start_radius 0 and eval_start_heading 0 (runs made before: LEGACY_VALUES): every
    evaluation starts at the pose of the learning episodes, bit for bit, and draws nothing."""
    config = tiny(eval_start_radius=0.0, eval_start_heading=0.0)
    maze = Maze(maze=config.maze)
    rng = np.random.default_rng(0)
    where = maze.evaluation_start(rng)
    assert rng.bit_generator.state == np.random.default_rng(0).bit_generator.state
    assert placed_pose(maze.model.pose(maze.config.start_pose), where[:2], where[2]) == \
        maze.start_pose
    f, *_ = run(config)
    rows = f.evaluate(Simulator(config.physics.sim_config()), config.seed, N_PRIMITIVE + 3, n=3)
    assert {(r["start_x"], r["start_y"], r["start_heading"]) for r in rows} == {where}


def test_calibration_sets_each_subtask_duration_once_from_recent_episodes(plain: tuple) -> None:
    f, _, events, _, _ = plain
    cal = [r for k, r in events if k == "calibration"]
    assert [r["task"] for r in cal] == ["crawl", "turn-left", "turn-right"]
    lo, hi = f.config.maze.calibration.duration_range
    h = f.states["maze"].h_spaces
    assert len(h) == 1 and h[0].durations == tuple(r["duration"] for r in cal)
    for r in cal:
        assert lo <= r["duration"] <= hi and r["episodes"] == dict(STAGES)[r["task"]]
        assert r["h_space"] == "H0" and r["episode"] == N_PRIMITIVE
    assert f.calibrations() == [{"h_space": "H0", "task": r["task"], "duration": r["duration"]}
                                for r in cal]


def test_every_subtask_execution_is_a_row(plain: tuple) -> None:
    f, results, events, _, _ = plain
    rows = [r for k, r in events if k == "subtasks"]
    maze = [r for r in results if r[0] == "maze"]
    assert len(rows) == sum(r[5] for r in maze)
    durations = dict(zip(f.states["maze"].h_spaces[0].actions,
                         f.states["maze"].h_spaces[0].durations, strict=True))
    for ep in range(N_PRIMITIVE, N_PRIMITIVE + 3):
        mine = [r for r in rows if r["episode"] == ep]
        assert [r["index"] for r in mine] == list(range(len(mine)))
        total = sum(r["duration"] for r in mine)
        assert total == pytest.approx(results[ep][4], abs=1e-9)  # the maze episode's time
        for r in mine[:-1]:  # all but the last ran their full calibrated time
            assert r["duration"] >= durations[r["task"]] - 1e-9
    for r in rows:
        assert r["learning"] and r["module"] in {b.id for b in f.states[r["task"]].pool}


def test_frozen_primitives_neither_learn_nor_count() -> None:
    config = tiny(primitives="frozen")
    f = runner.make_agent(config)
    sim = Simulator(config.physics.sim_config())
    rng = np.random.default_rng(config.seed)
    for _ in range(N_PRIMITIVE):
        f.episode(sim, rng)
    prims = ("crawl", "turn-left", "turn-right")
    ids = {b.id for p in prims for b in f.states[p].pool}
    keep = tuple(f"modules/{i}/" for i in ids) + tuple(f"tasks/{p}" for p in prims)
    before = {k: np.array(v, copy=True) for k, v in f.state_dict().items() if k.startswith(keep)}
    n_t = {p: f.states[p].n_t for p in prims}
    current = {p: f.states[p].current.id for p in prims}
    f.drain_events()
    actions = 0
    for _ in range(3):
        res, _ = f.episode(sim, rng)
        actions += res.actions
    after = f.state_dict()
    for k, v in before.items():
        np.testing.assert_array_equal(after[k], v, err_msg=k)
    assert {p: f.states[p].n_t for p in prims} == n_t
    assert {p: f.states[p].current.id for p in prims} == current
    rows = [r for k, r in f.drain_events() if k == "subtasks"]
    assert len(rows) == actions > 0 and not any(r["learning"] for r in rows)
    assert all(r["module"] == current[r["task"]] for r in rows)


def primitives_through_the_maze(mode: str) -> tuple[Fusion, dict, dict, dict, list[dict]]:
    """The tiny sequence in ``mode``: (agent, its primitives' arrays, n_t and current module at
    the maze's start, the maze stage's subtask rows and the primitives' selection rows)."""
    config = tiny(primitives=mode)
    f = runner.make_agent(config)
    assert isinstance(f, Fusion)
    sim = Simulator(config.physics.sim_config())
    rng = np.random.default_rng(config.seed)
    for _ in range(N_PRIMITIVE):
        f.episode(sim, rng)
    ids = {b.id for p in PRIMS for b in f.states[p].pool}
    before = {k: np.array(v, copy=True) for k, v in f.state_dict().items()
              if k.startswith(tuple(f"modules/{i}/" for i in ids))}
    n_t = {p: f.states[p].n_t for p in PRIMS}
    current = {p: f.states[p].current.id for p in PRIMS}  # type: ignore[union-attr]
    f.drain_events()
    for _ in range(3):
        f.episode(sim, rng)
    events = f.drain_events()
    rows = [r for k, r in events if k == "subtasks"]
    picks = [r for k, r in events if k == "selection" and r["task"] in PRIMS]
    return f, before, n_t, current, rows + picks


PRIMS = ("crawl", "turn-left", "turn-right")


def changed(f: Fusion, before: dict[str, np.ndarray]) -> set[str]:
    after = f.state_dict()
    return {k for k, v in before.items() if not np.array_equal(after[k], v)}


def test_fixed_primitives_learn_but_keep_their_module() -> None:
    f, before, n_t, current, rows = primitives_through_the_maze("fixed")
    assert not [r for r in rows if "ucb" in r]  # no selection
    rows = [r for r in rows if "learning" in r]
    assert rows and all(r["learning"] for r in rows)
    assert all(r["module"] == current[r["task"]] for r in rows)  # never re-selected
    assert {p: f.states[p].current.id for p in PRIMS} == current  # type: ignore[union-attr]
    assert any("/learner/" in k or "/wf/" in k for k in changed(f, before)), changed(f, before)
    served = {r["task"] for r in rows}
    assert all(f.states[p].n_t == n_t[p] + sum(r["task"] == p for r in rows) for p in served)


def test_reselect_primitives_switch_modules_by_statistics_but_do_not_learn() -> None:
    f, before, n_t, _, rows = primitives_through_the_maze("reselect")
    picks = [r for r in rows if "ucb" in r]
    rows = [r for r in rows if "learning" in r]
    assert rows and not any(r["learning"] for r in rows)
    learned = {k for k in changed(f, before) if "/stats" not in k}
    assert not learned, learned  # only the statistics move
    assert any("/stats" in k for k in changed(f, before))
    served = {r["task"] for r in rows}
    assert all(f.states[p].n_t == n_t[p] + sum(r["task"] == p for r in rows) for p in served)
    # re-selected every N_LSBh executions (smoke: 2): from the statistics the executions update
    due = sum(1 for p in served for k in range(n_t[p], f.states[p].n_t)
              if k % f.config.fusion.n_lsbh == 0)
    assert len({r["event"] for r in picks}) == due > 0


def test_a_checkpoint_from_before_calibration_keeps_the_configured_durations(
        plain: tuple) -> None:
    f, results, _, _, _ = plain
    state = {k: np.array(v, copy=True) for k, v in f.state_dict().items()}
    for key in [k for k in state if k.startswith("tasks/")]:  # strip the new fields
        info = json.loads(bytes(state[key]).decode())
        info["h_spaces"] = [h[:2] for h in info["h_spaces"]]
        del info["recent"]
        state[key] = np.array(json.dumps(info).encode())
    g = runner.make_agent(f.config)
    g.load_state_dict(state)
    assert g.states["maze"].h_spaces[0].durations == ()
    assert g.states["maze"].h_spaces[0].duration(0) is None  # → MazeConfig.subtask_durations
    assert g.needs_recent
    rows = [{"task": r[0], "duration": r[4], "displacement": r[7], "turn": r[8]}
            for r in results]
    g.fill_recent(rows)
    assert not g.needs_recent
    for name, st in f.states.items():
        assert g.states[name].recent == st.recent
