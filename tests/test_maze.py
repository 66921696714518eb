"""The maze task's calibrated subtask durations and stuck rule (tasks/maze.py,
tasks/maze_calibration.py; docs/maze.md), the stuck rule on the real ODE robot."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot.model import HUMANOID, Pose
from robot.sim import Simulator, axis_angle, quat_to_rot, rot_to_quat
from tasks.maze import Maze, MazeConfig
from tasks.maze_calibration import (
    CalibrationConfig,
    SubtaskFigures,
    calibrate,
    episode_rates,
    subtask_figures,
)

FIXED = {"crawl": 3.0, "turn-left": 3.0, "turn-right": 3.0}


def figs(v: float, w_left: float, w_right: float, n: int = 50) -> dict[str, SubtaskFigures]:
    return {"crawl": SubtaskFigures("crawl", n, v, -0.05),
            "turn-left": SubtaskFigures("turn-left", n, 0.01, w_left),
            "turn-right": SubtaskFigures("turn-right", n, 0.01, w_right)}


def test_one_crawl_is_half_a_bf_spacing_and_one_turn_45_degrees() -> None:
    cfg = CalibrationConfig(duration_range=(0.1, 100.0))
    cal = {c.task: c for c in calibrate(cfg, 0.4, figs(0.05, 0.2, -0.25), FIXED)}
    assert cal["crawl"].duration == pytest.approx(0.2 / 0.05)
    assert cal["turn-left"].duration == pytest.approx((math.pi / 4) / 0.2)
    assert cal["turn-right"].duration == pytest.approx((math.pi / 4) / 0.25)
    assert not any(c.clamped for c in cal.values())
    assert cal["crawl"].figure == 0.05 and cal["turn-right"].figure == 0.25
    assert cal["crawl"].target == "0.200 m" and cal["turn-left"].target == "45.0 deg"


def test_barely_moving_or_wrong_way_primitives_get_the_clamp() -> None:
    cfg = CalibrationConfig(duration_range=(1.0, 8.0))
    cal = {c.task: c for c in calibrate(cfg, 0.4, figs(1e-5, -0.3, 0.3), FIXED)}
    assert all(c.duration == 8.0 and c.clamped for c in cal.values())  # none absurd
    fast = {c.task: c for c in calibrate(cfg, 0.4, figs(5.0, 10.0, -10.0), FIXED)}
    assert all(c.duration == 1.0 and c.clamped for c in fast.values())


def test_fixed_rule_and_missing_figures_keep_the_configured_durations() -> None:
    fixed = CalibrationConfig(rule="fixed")
    assert [c.duration for c in calibrate(fixed, 0.4, figs(0.1, 0.3, -0.3), FIXED)] == [3.0] * 3
    cal = calibrate(CalibrationConfig(), 0.4, {}, FIXED)
    assert [c.duration for c in cal] == [3.0] * 3 and all(c.target == "configured" for c in cal)


def test_path_speed_undoes_the_arc_of_the_start_heading_displacement() -> None:
    v, w, t = 0.3, 0.1, 20.0  # an arc: displacement along the start heading is v sin(wT)/w
    d = v * math.sin(w * t) / w
    speed, rate = episode_rates([t, 0.0], [d, 1.0], [w * t, 0.0])
    assert speed == pytest.approx([v]) and rate == pytest.approx([w])  # T = 0 left out
    f = subtask_figures("crawl", [10.0, 10.0, 10.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    assert (f.episodes, f.speed, f.turn_rate) == (3, pytest.approx(0.2), 0.0)


def test_maze_calibrates_from_the_last_window_episodes() -> None:
    maze = Maze(maze=MazeConfig(calibration=CalibrationConfig(window=2,
                                                              duration_range=(0.1, 50.0))))
    history = {"crawl": [(20.0, 100.0, 0.0), (20.0, 2.0, 0.0), (20.0, 2.0, 0.0)],
               "turn-left": [(20.0, 0.0, 4.0)] * 3, "turn-right": []}
    cal = {c.task: c for c in maze.calibrate(("crawl", "turn-left", "turn-right"), history)}
    assert maze.maze.bf_spacing == pytest.approx(0.4)
    assert cal["crawl"].duration == pytest.approx(0.2 / 0.1) and cal["crawl"].episodes == 2
    assert cal["turn-left"].duration == pytest.approx((math.pi / 4) / 0.2)
    assert cal["turn-right"].duration == 3.0  # no episodes: the configured duration


def test_bad_maze_options_are_refused() -> None:
    with pytest.raises(ValueError, match="primitives"):
        MazeConfig(primitives="sometimes")
    with pytest.raises(ValueError, match="stuck_rule"):
        MazeConfig(stuck_rule="maybe")
    with pytest.raises(ValueError, match="duration_range"):
        CalibrationConfig(duration_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="rule"):
        CalibrationConfig(rule="guess")


# ----------------------------------------------------------------------------- stuck rule
def test_a_motionless_robot_ends_the_episode_as_a_time_out() -> None:
    maze = Maze(maze=MazeConfig(stuck_time=0.2))
    sim = Simulator()
    maze.start(sim)
    hold = HUMANOID.pose("lying").q
    sim.step_control(hold, 500)  # 0.1 s of holding the start pose
    assert maze.done(sim) == (False, False)
    sim.step_control(hold, 600)  # 0.22 s in all, the base still within 5 cm and 20°
    assert maze.done(sim) == (True, False) and maze.end_reason == "motionless"
    off = Maze(maze=MazeConfig(stuck_time=0.2, stuck_rule="none"))
    off.start(sim)
    sim.step_control(hold, 1100)
    assert off.done(sim) == (False, False)


def test_a_flipped_robot_ends_the_episode_as_a_time_out() -> None:
    maze = Maze()
    p = maze.start_pose
    r = quat_to_rot(np.asarray(p.base_quat) / np.linalg.norm(p.base_quat))
    head = np.array([r[0, 2], r[1, 2], 0.0]) / math.hypot(r[0, 2], r[1, 2])
    flipped = Pose("on its back", (p.base_pos[0], p.base_pos[1], 0.06),
                   rot_to_quat(axis_angle(head, math.pi) @ r), p.q)
    sim = Simulator()
    sim.reset(flipped, walls=maze.walls)
    maze.attach(sim)
    assert maze.done(sim) == (True, False) and maze.end_reason == "flipped"
    maze.start(sim)  # prone: not flipped
    assert maze.done(sim) == (False, False)


# ----------------------------------------------------------------------------- success
def test_maze_success_is_at_least_half_of_the_final_greedy_evaluations() -> None:
    from experiments.analysis.maze_success import SuccessRule, final_evaluations

    dtype = np.dtype([("episode", "i8"), ("index", "i4"), ("goal", "?")])
    rows = np.array([(25, i, True) for i in range(3)]
                    + [(60, i, i < 4) for i in range(10)], dtype=dtype)
    rule = SuccessRule(0.5, final_episode=60)
    last = final_evaluations(rows, rule)
    assert (last.episode, last.goals, last.evaluations, last.success) == (60, 4, 10, False)
    rows["goal"][-6] = True  # 5 of 10: half
    assert final_evaluations(rows, rule).success
    assert "5 of 10" in final_evaluations(rows, rule).describe()
    # a run in progress: its last point is shown, not judged
    early = final_evaluations(rows[:3], rule)
    assert not early.final and not early.success and "not final" in early.describe()
    none = final_evaluations(rows[:0], rule)
    assert none.episode is None and not none.success


def test_a_run_made_before_the_rule_keeps_its_two_of_three() -> None:
    """Old configs lack the evaluation fields: LEGACY_VALUES give them 3 final evaluations and
    2 of 3, the rule they were made with (the committed short runs, lsf-run/2)."""
    from experiments.analysis.maze_success import maze_success, rule_of

    old = {"task": "maze", "episodes": 100, "stages": [["maze", 100]]}
    rule = rule_of(old)
    assert (rule.min_goals(3), rule.final_episode) == (2, 100)
    runs = Path(__file__).resolve().parents[1] / "bench" / "results" / "runs"
    frozen = maze_success(runs / "maze-short-quick-s0-t1000-frozen.h5")
    learning = maze_success(runs / "maze-short-quick-s0-t1000.h5")
    assert (frozen.episode, frozen.goals, frozen.evaluations, frozen.success) == (3000, 3, 3, True)
    assert (learning.goals, learning.evaluations, learning.success) == (0, 3, False)
    assert "at least 2 needed" in frozen.describe()
