"""The interfaces between the layers, as typing Protocols (checked by mypy, not at run time).

- :class:`Agent`: what the runner (experiments.run.runner) drives, one episode at a time, records
  and checkpoints: :class:`lsf.engine.Fusion` and :class:`lsf.single_ls.SingleLS`.
- :class:`Policy`: what a behavior module (lsf.module.BehaviorModule) holds, its learner;
  :class:`MotorPolicy` (WF-DCOB on a command space) and :class:`PlanningPolicy` (Dyna-MG on a
  space H of subtasks).
- :class:`FusionSettings` / :class:`SingleLSSettings`: the configuration the agents read
  (``experiments.config.RunConfig`` provides both).
- :class:`PlanningTask`: what a task with subtasks (the maze) gives LS-planning: its state space
  X, the map from the robot to x ∈ X, the default BFs of X and its subtasks' durations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from lsf.config import FusionConfig, LearnerConfig
from lsf.learners.dyna import DynaConfig
from robot.sim import Simulator
from tasks.base import Task
from tasks.schedule import ScheduleConfig

if TYPE_CHECKING:
    from lsf.episode import EpisodeResult

Row = dict[str, Any]
#: action h of H from the robot's current state: a sub-episode of subtask ``actions[h]``
SubtaskExecutor = Callable[[Simulator, int, np.random.Generator], "EpisodeResult"]


class Agent(Protocol):
    """What the runner drives: episodes, the rows of the run file, and the state to resume."""

    def episode(self, sim: Simulator, rng: np.random.Generator) -> tuple[EpisodeResult, Row]:
        """Run the next episode; its result and the run file's row fields of the agent (task,
        task_episode, module, ls, dof)."""
        ...

    def modules_table(self) -> list[Row]:
        """The modules known before the first episode (rows of the run file's modules table)."""
        ...

    def drain_events(self) -> list[tuple[str, Row]]:
        """Rows since the last call: ("modules", row), ("selection", row), ("removed", row)."""
        ...

    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything to continue bit-identically, as named arrays (the checkpoint's)."""
        ...

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state_dict` gave."""
        ...


class Policy(Protocol):
    """What a behavior module holds: a learner run on the robot, saved as named arrays."""

    def state_dict(self) -> dict[str, np.ndarray]: ...


class MotorPolicy(Policy, Protocol):
    """A policy on a command space Ũ (lsf.module.WfDcobModule): episodes and sub-episodes."""

    def run_episode(self, sim: Simulator, task: Task, rng: np.random.Generator,
                    learn: bool = True) -> EpisodeResult: ...

    def run_segment(self, sim: Simulator, task: Task, rng: np.random.Generator, duration: float,
                    stop: Callable[[Simulator], bool] | None = None,
                    learn: bool = True, tau: float | None = None) -> EpisodeResult: ...


class PlanningPolicy(Policy, Protocol):
    """A policy on a space H of subtasks (lsf.module.DynaModule): its actions are sub-episodes
    that ``execute`` runs."""

    def run_episode(self, sim: Simulator, task: Task, rng: np.random.Generator,
                    execute: SubtaskExecutor, learn: bool = True) -> EpisodeResult: ...

    def evaluate_episode(self, sim: Simulator, task: Task, rng: np.random.Generator,
                         execute: SubtaskExecutor,
                         start: Callable[[Simulator], None] | None = None) -> EpisodeResult: ...

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None: ...


class FusionSettings(Protocol):
    """What LS fusion (lsf.engine.Fusion) reads of a run's configuration."""

    @property
    def stages(self) -> tuple[tuple[str, int], ...]: ...

    @property
    def learner(self) -> LearnerConfig: ...

    @property
    def fusion(self) -> FusionConfig: ...

    @property
    def dyna(self) -> DynaConfig: ...

    @property
    def schedule(self) -> ScheduleConfig: ...


class SingleLSSettings(Protocol):
    """What the single-LS agent (lsf.single_ls.SingleLS) reads of a run's configuration."""

    @property
    def ls(self) -> str: ...

    @property
    def dof(self) -> int: ...

    @property
    def learner(self) -> LearnerConfig: ...


@runtime_checkable
class PlanningTask(Protocol):
    """A task with subtasks, as LS-planning and LS-hierarchy see it (tasks.maze.Maze)."""

    name: str
    #: the name of its state space X (as recorded in the modules table)
    x_space: str

    def observe_state(self, sim: Simulator) -> np.ndarray:
        """x ∈ X of the robot as it is."""
        ...

    def state_bf_layout(self) -> tuple[np.ndarray, np.ndarray]:
        """The default BFs of X: centres (K × dim X) and one diagonal of widths σ (dim X)."""
        ...

    def subtask_duration(self, name: str) -> float:
        """T_sub of subtask ``name`` [s]."""
        ...

    @property
    def subtasks_learn(self) -> bool:
        """Whether its subtasks' modules go on learning while they serve as its actions."""
        ...

    @property
    def subtasks_reselect(self) -> bool:
        """Whether its subtasks' modules are re-selected (every N_LSBh executions) meanwhile."""
        ...

    def evaluation_start(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """The start (x, y, ψ) of a greedy evaluation episode, drawn from ``rng``."""
        ...

    def start_from(self, sim: Simulator, where: tuple[float, float, float]) -> None:
        """Start an episode at ``where`` = (x, y, ψ) instead of the task's own start."""
        ...

    def calibrate(self, actions: tuple[str, ...],
                  history: dict[str, list[tuple[float, float, float]]]) -> list[Any]:
        """The subtask durations of a new H from each subtask's recent episodes (duration,
        displacement, heading change): tasks.maze_calibration.Calibration rows."""
        ...

    def goal_reward(self, sim: Simulator) -> float:
        """The task's reward of a finished high-level action."""
        ...
