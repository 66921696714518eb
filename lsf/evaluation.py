"""Greedy evaluation episodes of the maze (Fusion.evaluate): no exploration and no learning at
either level, on their own random stream, so that evaluating never changes the learning run."""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from lsf.module import DynaModule
from robot.sim import Simulator

if TYPE_CHECKING:
    from lsf.engine import Fusion


def evaluate(self: Fusion, sim: Simulator, seed: int, episode: int,
             n: int = 3) -> list[dict[str, Any]]:
    """See :meth:`lsf.engine.Fusion.evaluate`."""
    from lsf.engine import EVAL_STREAM, planning_task

    st = next((s for s in self.states.values()
               if s.current is not None and isinstance(s.current.policy, DynaModule)), None)
    if st is None:
        return []
    b = st.current
    assert b is not None
    policy = cast(DynaModule, b.policy)
    h_space = self._h_space(st, b.u_space)
    task = planning_task(st.task)
    rng = np.random.default_rng([seed, EVAL_STREAM, episode])
    rows = []
    self._evaluating = True
    try:
        for i in range(n):
            where = task.evaluation_start(rng)  # a varied start (the fixed one draws nothing)
            res = policy.evaluate_episode(
                sim, st.task, rng,
                lambda s, h, r: self.execute_subtask(s, st.task, h_space, h, r),
                start=partial(task.start_from, where=where))
            end = "diverged" if res.diverged else getattr(st.task, "end_reason", "")
            rows.append({"episode": episode, "index": i, "return": res.ret,
                         "goal": bool(res.goal), "duration": res.duration,
                         "actions": res.actions, "end": end, "start_x": where[0],
                         "start_y": where[1], "start_heading": where[2]})
    finally:
        self._evaluating = False
    return rows
