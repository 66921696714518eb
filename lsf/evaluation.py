"""Greedy evaluation episodes of the maze (Fusion.evaluate): no exploration and no learning at
either level, on their own random stream, so that evaluating never changes the learning run."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from typing import Any, cast

import numpy as np

from lsf.episode import EpisodeResult
from lsf.module import DynaModule
from lsf.strategies.hierarchy import HSpace
from lsf.task_state import TaskState, planning_task
from robot.sim import Simulator
from tasks.base import Task

#: the random stream of greedy evaluations: default_rng([seed, EVAL_STREAM, episode])
EVAL_STREAM = 0x6576616C

#: how a subtask runs greedily (lsf.engine.Fusion.greedy_subtask): (sim, parent task, H, h,
#: rng, stop) → its result
GreedySubtask = Callable[[Simulator, Task, HSpace, int, np.random.Generator,
                          Callable[[Simulator], bool]], EpisodeResult]


def evaluate(states: Mapping[str, TaskState], sim: Simulator, seed: int, episode: int,
             n: int, greedy: GreedySubtask) -> list[dict[str, Any]]:
    """See :meth:`lsf.engine.Fusion.evaluate`: ``n`` greedy episodes of the task whose current
    module plans, each from a varied start, its subtasks run by ``greedy``."""
    st = next((s for s in states.values()
               if s.current is not None and isinstance(s.current.policy, DynaModule)), None)
    if st is None:
        return []
    b = st.current
    assert b is not None
    policy = cast(DynaModule, b.policy)
    h_space = st.h_space(b.u_space)
    task = planning_task(st.task)
    parent = st.task
    rng = np.random.default_rng([seed, EVAL_STREAM, episode])
    rows = []
    for i in range(n):
        where = task.evaluation_start(rng)  # a varied start (the fixed one draws nothing)
        res = policy.evaluate_episode(
            sim, parent, rng, lambda s, h, r: greedy(s, parent, h_space, h, r, parent.over),
            start=partial(task.start_from, where=where))
        end = "diverged" if res.diverged else getattr(parent, "end_reason", "")
        rows.append({"episode": episode, "index": i, "return": res.ret,
                     "goal": bool(res.goal), "duration": res.duration,
                     "actions": res.actions, "end": end, "start_x": where[0],
                     "start_y": where[1], "start_heading": where[2]})
    return rows
