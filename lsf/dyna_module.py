"""The LS-planning behavior module: Dyna-MG choosing subtasks (paper §3.4, §3.5).

Its episodes run high-level actions, each a sub-episode of a subtask's module that the engine
executes (lsf.engine); docs/maze.md describes the maze it is used on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from lsf.episode import EpisodeResult, Odometer
from lsf.learners.dyna import DynaMG
from lsf.learners.ngnet import NGnet
from robot.sim import Simulator
from tasks.base import Task


@dataclass
class DynaModule:
    """Dyna-MG with Q(λ) on a discrete action space H of subtasks (LS-planning, paper §3.4).

    Its features are an NGnet over the task's own state (the maze: x, y, cos ψ, sin ψ); its
    action h runs subtask ``actions[h]`` through ``execute`` (LS-hierarchy, paper §3.5), which the
    engine supplies, and its reward is the task's reward over that high-level action.
    """

    bfs: NGnet
    dyna: DynaMG
    actions: tuple[str, ...]
    observe_state: Callable[[Simulator], np.ndarray]

    def observe(self, sim: Simulator) -> np.ndarray:
        return self.bfs.features(self.observe_state(sim))

    def run_episode(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        execute: Callable[[Simulator, int, np.random.Generator], EpisodeResult],
        learn: bool = True,
    ) -> EpisodeResult:
        """One episode: choose h, run the subtask, learn from the task's reward, repeat."""
        task.start(sim)
        odo = Odometer(sim)
        phi = self.observe(sim)
        dyna = self.dyna
        h = dyna.start_episode(phi, rng)
        n_actions = 0
        diverged = goal = False
        while True:
            sub = execute(sim, h, rng)
            n_actions += 1
            if sub.diverged:
                dyna.abort_episode()
                diverged = True
                break
            r = task.goal_reward(sim)
            phi = self.observe(sim)
            odo.update()
            over, goal = task.done(sim)
            if over:
                if learn:
                    dyna.end_episode(r, phi, terminal=goal, duration=sub.duration)
                else:
                    dyna.abort_episode()
                break
            h = dyna.step(r, phi, rng, duration=sub.duration) if learn else dyna.select(phi, rng)
        return odo.result(task, n_actions, diverged, goal)

    def evaluate_episode(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        execute: Callable[[Simulator, int, np.random.Generator], EpisodeResult],
        start: Callable[[Simulator], None] | None = None,
    ) -> EpisodeResult:
        """One greedy episode (argmax_h Q, ties by ``rng``) with no call to the learner: nothing
        of the module changes (greedy evaluations, docs/maze.md). ``start``: how the episode
        starts (default ``task.start``)."""
        (start or task.start)(sim)
        odo = Odometer(sim)
        phi = self.observe(sim)
        avf = self.dyna.avf
        n_actions = 0
        diverged = goal = False
        while True:
            sub = execute(sim, avf.choose(phi, 0.0, rng), rng)
            n_actions += 1
            if sub.diverged:
                diverged = True
                break
            task.goal_reward(sim)
            phi = self.observe(sim)
            odo.update()
            over, goal = task.done(sim)
            if over:
                break
        return odo.result(task, n_actions, diverged, goal)

    def state_dict(self) -> dict[str, np.ndarray]:
        out: dict[str, Any] = {f"dyna/{k}": v for k, v in self.dyna.state_dict().items()}
        out.update({f"bfs/{k}": v for k, v in self.bfs.state_dict().items()})
        return out

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.dyna.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("dyna/")})
