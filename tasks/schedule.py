"""The HumanoidMaze task sequence (paper §4): crawl 0–1499, turn-left 1500–2499,
turn-right 2500–3499, maze 3500–3999. Module pools persist per task across the sequence.

The primitive schedule (docs/maze.md §11): "sequential", the paper's, runs every primitive
episode from the lying pose; "mixed", its remedy (paper §4.3), makes a fixed share of each later
primitive stage's episodes chained episodes (:func:`chained`)."""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

Stages = tuple[tuple[str, int], ...]

PAPER_SEQUENCE: Stages = (("crawl", 1500), ("turn-left", 1000), ("turn-right", 1000),
                          ("maze", 500))


PRIMITIVE_SCHEDULES = ("sequential", "mixed")


@dataclass(frozen=True)
class ScheduleConfig:
    """How the primitive stages run their episodes (docs/maze.md §11)."""

    #: [P] "sequential": every primitive episode from the lying start (paper §4); "mixed": the
    #: paper's remedy (paper §4.3), chained episodes in the primitive stages after the first
    primitive_schedule: str = "sequential"
    mixed_share: float = 0.25  # [D] the share of a stage's episodes that are chained
    chain_segment: float = 2.0  # [D] [s] each segment of a chained episode

    def __post_init__(self) -> None:
        if self.primitive_schedule not in PRIMITIVE_SCHEDULES:
            raise ValueError(f"primitive_schedule={self.primitive_schedule!r} is unknown; use "
                             f"one of: {', '.join(PRIMITIVE_SCHEDULES)}")
        if not 0 < self.mixed_share <= 1:
            raise ValueError(f"mixed_share={self.mixed_share!r} must be in (0, 1]")
        if not self.chain_segment > 0:
            raise ValueError(f"chain_segment={self.chain_segment!r} must be positive [s]")

    @property
    def mixed(self) -> bool:
        return self.primitive_schedule == "mixed"


def chained(k: int, share: float) -> bool:
    """Whether episode ``k`` (0-based within its stage) of a mixed stage is chained:
    ⌊(k+1)·share⌋ > ⌊k·share⌋, evenly spread and fixed by the share (exact rationals)."""
    q = Fraction(share).limit_denominator(10**6)
    return math.floor((k + 1) * q) > math.floor(k * q)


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
        return self.stages[self.position(episode)[0]][0]

    def position(self, episode: int) -> tuple[int, int]:
        """(stage index, episode index within that stage) of a run's episode."""
        n = 0
        for i, (_, k) in enumerate(self.stages):
            if episode < n + k:
                return i, episode - n
            n += k
        raise IndexError(f"episode {episode} is past the schedule's {self.total} episodes")

    def chained(self, episode: int, config: ScheduleConfig, primitives: Collection[str]) -> bool:
        """Whether ``episode`` is a chained episode: ``config`` mixed, a stage of a primitive
        task after the first stage, and :func:`chained` of its index within the stage."""
        if not config.mixed:
            return False
        stage, k = self.position(episode)
        return stage > 0 and self.stages[stage][0] in primitives and chained(k, config.mixed_share)

    def introduced(self, episode: int) -> tuple[str, ...]:
        """The tasks of the stages begun by ``episode`` (its own included), in order."""
        stage, _ = self.position(episode)
        return tuple(dict.fromkeys(t for t, _ in self.stages[:stage + 1]))
