"""What many runs of the HumanoidMaze reached: the maze success count of `lsf reproduce`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LAST_MAZE = 50  # success: the goal reached in one of the last 50 maze episodes


@dataclass(frozen=True)
class MazeSuccess:
    """A run's last maze episodes: how many there were, and how many reached the goal."""

    path: Path
    maze_episodes: int  # in the whole run
    considered: int  # the last ones looked at (at most ``last``)
    goals: int  # among those, episodes whose return reached the goal reward

    @property
    def reached(self) -> bool:
        return self.goals > 0

    def describe(self) -> str:
        if not self.maze_episodes:
            return "no maze episodes yet"
        return f"goal in {self.goals} of the last {self.considered} maze episodes"


def maze_success(path: Path, last: int = LAST_MAZE) -> MazeSuccess:
    """The goal count of ``path``'s last ``last`` maze episodes (the maze's return is its goal
    reward, 10, at the goal and 0 otherwise)."""
    from experiments.analysis.plots import load_run
    from experiments.config import config_from_dict

    if last < 1:
        raise ValueError(f"last={last} must be at least 1")
    run = load_run(Path(path))
    goal_reward = config_from_dict(run.config).maze.goal_reward  # its own (or legacy) value
    returns = run.episodes["return"][run.tasks == "maze"]
    tail = returns[-last:]
    goals = int(np.count_nonzero(tail >= goal_reward))
    return MazeSuccess(Path(path), len(returns), len(tail), goals)


def success_count(paths: Sequence[Path], last: int = LAST_MAZE,
                  echo: Callable[[str], None] | None = print) -> int:
    """How many runs reached the maze's goal in at least one of their last ``last`` maze
    episodes; one line per run to ``echo`` (None: quiet)."""
    count = 0
    for path in paths:
        s = maze_success(path, last)
        count += s.reached
        if echo is not None:
            echo(f"{path}: {'reached' if s.reached else 'not reached'} ({s.describe()})")
    return count
