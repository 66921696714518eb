"""The HumanoidMaze task sequence (paper §4): crawl 0–1499, turn-left 1500–2499,
turn-right 2500–3499, maze 3500–3999. Module pools persist per task across the sequence."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

Stages = tuple[tuple[str, int], ...]

PAPER_SEQUENCE: Stages = (("crawl", 1500), ("turn-left", 1000), ("turn-right", 1000),
                          ("maze", 500))


@dataclass(frozen=True)
class Schedule:
    """Consecutive stages (task, number of episodes)."""

    stages: Stages

    def __post_init__(self) -> None:
        if not self.stages:
            raise ValueError("a schedule needs at least one stage")
        for task, n in self.stages:
            if n < 1:
                raise ValueError(f"stage {task!r} has {n} episodes; give at least 1")

    @classmethod
    def of(cls, stages: Sequence[Sequence[Any]]) -> Schedule:
        return cls(tuple((str(t), int(n)) for t, n in stages))

    @property
    def total(self) -> int:
        return sum(n for _, n in self.stages)

    @property
    def tasks(self) -> tuple[str, ...]:
        """Task names in order of first appearance."""
        return tuple(dict.fromkeys(t for t, _ in self.stages))

    @property
    def boundaries(self) -> list[int]:
        """Episode indices where a new stage starts (1500, 2500, 3500 for the paper)."""
        out, n = [], 0
        for _, k in self.stages[:-1]:
            n += k
            out.append(n)
        return out

    def task_at(self, episode: int) -> str:
        n = 0
        for task, k in self.stages:
            n += k
            if episode < n:
                return task
        raise IndexError(f"episode {episode} is past the schedule's {self.total} episodes")
