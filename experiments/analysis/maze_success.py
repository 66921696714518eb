"""A run's maze success from its greedy evaluations (docs/maze.md §8).

During the maze stage the runner records greedy evaluation episodes (no exploration, no
learning: ``lsf.engine.Fusion.evaluate``), each from a varied start, in the run file's
``evaluations`` table: ``maze.eval_episodes`` every ``maze.eval_every`` maze episodes and
``maze.final_evaluations`` after the last. A run's *maze success* is the goal reached in at least
``maze.success_fraction`` of its final evaluations (today: at least half of 10; a run made before
these fields existed keeps its own rule, 2 of its 3 final evaluations, through LEGACY_VALUES). A
run still in progress shows its last evaluation point, marked as not final. The old measure (the
goal touched once in the last 50 learning episodes, with exploration:
experiments.analysis.goal_touched) may
be shown beside it, labelled as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.config import RunConfig, config_from_dict


@dataclass(frozen=True)
class SuccessRule:
    """How a run is judged: the goal in at least ``fraction`` of its final evaluations, which
    come after episode ``final_episode`` (the maze stage's end)."""

    fraction: float = 0.5
    final_episode: int | None = None  # None: unknown (every point is taken as final)

    @classmethod
    def of(cls, config: RunConfig) -> SuccessRule:
        """The rule a run was made with (its config, legacy values filled)."""
        return cls(config.maze.success_fraction, config.episodes if config.task == "maze" else None)

    def min_goals(self, evaluations: int) -> int:
        """The goals that make a success among ``evaluations`` (2 of 3, 5 of 10 ...)."""
        return math.ceil(self.fraction * evaluations - 1e-9)

    def describe(self) -> str:
        return f"the goal in at least {self.fraction:.0%} of the final greedy evaluations"


@dataclass(frozen=True)
class EvaluationSuccess:
    """The last evaluation point of a run: its episode, how many evaluations reached the goal
    of how many, whether it is the final point, and whether that is a maze success."""

    episode: int | None  # None: no evaluation recorded yet
    goals: int
    evaluations: int
    final: bool = True
    min_goals: int = 2

    @property
    def success(self) -> bool:
        return self.episode is not None and self.final and self.goals >= self.min_goals

    @property
    def fraction(self) -> float:
        return self.goals / self.evaluations if self.evaluations else 0.0

    def describe(self) -> str:
        if self.episode is None:
            return "no greedy evaluations yet"
        where = (f"goal in {self.goals} of {self.evaluations} greedy evaluations after episode "
                 f"{self.episode}")
        if not self.final:
            return f"not final yet: {where} (the last point so far)"
        verdict = "maze success" if self.success else "no maze success"
        return f"{verdict}: {where} (at least {self.min_goals} needed)"


def final_evaluations(evaluations: np.ndarray,
                      rule: SuccessRule | None = None) -> EvaluationSuccess:
    """The success of an ``evaluations`` table (rows with ``episode`` and ``goal``) by ``rule``
    (default: at least half, every point final)."""
    rule = rule or SuccessRule()
    if evaluations.size == 0:
        return EvaluationSuccess(None, 0, 0)
    last = int(evaluations["episode"].max())
    rows = evaluations[evaluations["episode"] == last]
    final = rule.final_episode is None or last >= rule.final_episode
    return EvaluationSuccess(last, int(np.count_nonzero(rows["goal"])), int(rows.size), final,
                             rule.min_goals(int(rows.size)))


def rule_of(config: dict[str, Any]) -> SuccessRule:
    """The success rule of a run's saved config dict (LEGACY_VALUES for fields it lacks)."""
    return SuccessRule.of(config_from_dict(config))


def maze_success(path: Path) -> EvaluationSuccess:
    """The maze success of run file ``path`` by its own rule (no evaluations table: none yet)."""
    from experiments.run.runfile import attr_json, open_run, table_in

    with open_run(Path(path)) as f:
        return final_evaluations(table_in(f, "evaluations"), rule_of(attr_json(f, "config", {})))
