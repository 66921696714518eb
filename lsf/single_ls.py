"""The single-LS agent: one behavior module learning one task on one DoF configuration.

The baseline of the paper's comparison (LS-scratch alone, WF-DCOB with Peng's Q(λ)); it speaks
the same protocol as the fusion engine, so the runner records and checkpoints both alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lsf.module import EpisodeResult, WfDcobModule
from lsf.protocols import SingleLSSettings
from lsf.strategies.scratch import qlambda_config, scratch_module
from robot.sim import Simulator
from tasks.base import Task

SINGLE_LS = ("scratch",)


class SingleLS:
    """One LS-scratch module, selected at every episode (module id 0); speaks the runner's agent
    protocol (lsf.protocols.Agent).

    :param config: ``ls``, ``dof`` and the learner parameters (a RunConfig)
    :param task: the task it learns
    """

    def __init__(self, config: SingleLSSettings, task: Task) -> None:
        if config.ls not in SINGLE_LS:
            raise ValueError(f"single-LS agent: ls={config.ls!r}; use one of {SINGLE_LS}")
        self.config = config
        self.task = task
        self.module = scratch_module(config.dof, config.learner)
        self.n_episodes = 0

    def modules_table(self) -> list[dict[str, Any]]:
        name = self.module.dof.name
        return [{"id": 0, "task": self.task.name, "ls": "scratch", "source": -1,
                 "u_space": name, "x_space": name, "created": 0, "removed": -1}]

    def drain_events(self) -> list[tuple[str, dict[str, Any]]]:
        return []  # one module, in modules_table(); no selection

    def episode(self, sim: Simulator, rng: np.random.Generator) -> tuple[EpisodeResult, dict]:
        res = self.module.run_episode(sim, self.task, rng)
        row = {"task": self.task.name, "task_episode": self.n_episodes, "module": 0,
               "ls": "scratch", "dof": self.module.dof.name}
        self.n_episodes += 1
        return res, row

    def state_dict(self) -> dict[str, np.ndarray]:
        out = {f"module/{k}": v for k, v in self.module.state_dict().items()}
        out["n_episodes"] = np.array(self.n_episodes)
        return out

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        sub = {k[len("module/"):]: v for k, v in state.items() if k.startswith("module/")}
        self.module = WfDcobModule.from_state_dict(sub, qlambda_config(self.config.learner))
        self.n_episodes = int(state["n_episodes"])
