"""A run's maze success from its greedy evaluations (docs/maze.md).

During the maze stage the runner records, every 25 maze episodes and after the last, 3 greedy
evaluation episodes (no exploration, no learning: ``lsf.engine.Fusion.evaluate``) in the run
file's ``evaluations`` table. A run's *maze success* is: the goal reached in at least
``MIN_GOALS`` = 2 of the 3 evaluations at its last evaluation point. The old measure (the goal
touched once in the last 50 learning episodes, with exploration: experiments.analysis) may be
shown beside it, labelled as such.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

MIN_GOALS = 2  # of the 3 final greedy evaluations


@dataclass(frozen=True)
class EvaluationSuccess:
    """The last evaluation point of a run: its episode, how many evaluations reached the goal
    of how many, and whether that is a maze success."""

    episode: int | None  # None: no evaluation recorded yet
    goals: int
    evaluations: int

    @property
    def success(self) -> bool:
        return self.episode is not None and self.goals >= MIN_GOALS

    def describe(self) -> str:
        if self.episode is None:
            return "no greedy evaluations yet"
        verdict = "maze success" if self.success else "no maze success"
        return (f"{verdict}: goal in {self.goals} of {self.evaluations} greedy evaluations "
                f"after episode {self.episode}")


def final_evaluations(evaluations: np.ndarray) -> EvaluationSuccess:
    """The success of an ``evaluations`` table (rows with ``episode`` and ``goal``)."""
    if evaluations.size == 0:
        return EvaluationSuccess(None, 0, 0)
    last = int(evaluations["episode"].max())
    rows = evaluations[evaluations["episode"] == last]
    return EvaluationSuccess(last, int(np.count_nonzero(rows["goal"])), int(rows.size))


def maze_success(path: Path) -> EvaluationSuccess:
    """The maze success of run file ``path`` (no evaluations table: none yet)."""
    from experiments.runfile import open_run

    with open_run(Path(path)) as f:
        if "evaluations" not in f:
            return EvaluationSuccess(None, 0, 0)
        return final_evaluations(f["evaluations"][()])
