"""What the fusion engine keeps per task (lsf.engine), and how LS-planning sees a task with
subtasks: shared by the engine, its (de)serialisation (lsf.engine_state) and its greedy
evaluations (lsf.evaluation), which the engine uses and which never import it."""

from __future__ import annotations

from dataclasses import dataclass, field

from lsf.module import BehaviorModule
from lsf.protocols import PlanningTask
from lsf.strategies.hierarchy import HSpace
from tasks.base import Task

#: how many recent episodes per task the engine keeps for calibrating subtask durations
RECENT = 100


@dataclass
class TaskState:
    """Per task: B_T, the current module, n_T and the H spaces LS-hierarchy made for it."""

    task: Task
    pool: list[BehaviorModule] = field(default_factory=list)
    current: BehaviorModule | None = None
    n_t: int = 0
    h_spaces: list[HSpace] = field(default_factory=list)
    #: (duration, displacement, heading change) of its last RECENT episodes, for calibration
    recent: list[tuple[float, float, float]] = field(default_factory=list)

    def h_space(self, name: str) -> HSpace:
        """The H space of that name (KeyError if it has none)."""
        for h in self.h_spaces:
            if h.name == name:
                return h
        raise KeyError(name)


def planning_task(task: Task) -> PlanningTask:
    """``task`` as LS-planning sees it; a task with subtasks must provide its state space."""
    if not isinstance(task, PlanningTask):
        raise TypeError(f"task {task.name} has subtasks but no state space for LS-planning "
                        "(x_space, observe_state, state_bf_layout, subtask_duration)")
    return task
