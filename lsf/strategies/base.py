"""What every learning strategy shares: the candidate it proposes and the context it reads.

A behavior LS is a function GEN_bhv(LS, U, X, Task) → candidates (paper §2.1): it only
*describes* new modules (LS, source, spaces, initial statistics) with a ``build`` that makes the
learner; the engine builds only the candidate that UCB-Boltzmann selection picks (Algorithm 1,
line 12: "only the selected new behavior module is added"), so unselected candidates cost
nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from lsf.config import FusionConfig, LearnerConfig
from lsf.module import BehaviorModule
from lsf.stats import RewardStats

# The LS labels, as recorded in run files.
LS_SCRATCH = "scratch"
LS_ACCEL = "accel"
LS_FREE = "free"
LS_PLANNING = "planning"
LS_HIERARCHY = "hierarchy"


@dataclass
class Candidate:
    """A module GEN_bhv proposes: enough to compute its UCB and, if selected, to build it."""

    ls: str
    src: int | None
    u_space: str
    x_space: str
    stats: RewardStats
    build: Callable[[], Any]
    tau0: float = 0.0


@dataclass
class Context:
    """What a generator may read: the task's pool B_T and the configs."""

    task: str
    pool: Sequence[BehaviorModule]
    learner: LearnerConfig
    fusion: FusionConfig

    def on_pair(self, u_space: str, x_space: str) -> list[BehaviorModule]:
        return [b for b in self.pool if b.u_space == u_space and b.x_space == x_space]
