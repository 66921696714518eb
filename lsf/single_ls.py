"""The single-LS agent: one behavior module learning one task on one DoF configuration.

The baseline of the paper's comparison (LS-scratch alone, WF-DCOB with Peng's Q(λ)); it speaks
the same protocol as the fusion engine, so the runner records and checkpoints both alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from experiments.config import LearnerConfig, RunConfig
from lsf.learners.bfsets import default_bfset
from lsf.learners.qlambda import QLambdaConfig
from lsf.module import EpisodeResult, WfDcobModule
from robot.dof import dof_config
from robot.sim import Simulator
from tasks.base import Task

SINGLE_LS = ("scratch",)


def qlambda_config(lc: LearnerConfig, transfer: bool = False) -> QLambdaConfig:
    """Peng's Q(λ) parameters of a module (τ0 2 for LS-scratch, 0.1 for transfers [P §4.2])."""
    return QLambdaConfig(
        gamma=lc.gamma,
        lam=lc.lam,
        alpha0=lc.alpha0,
        alpha_decay=lc.alpha_decay,
        alpha_min=lc.alpha_min,
        alpha_form=lc.alpha_form,  # type: ignore[arg-type]
        tau0=lc.tau0_transfer if transfer else lc.tau0_scratch,
        tau_decay=lc.delta_tau,
        grad_max=lc.grad_max,
    )


def scratch_module(d: int, lc: LearnerConfig) -> WfDcobModule:
    """LS-scratch: WF-DCOB on the default BF set of the d-DoF configuration."""
    bfs = default_bfset(d)
    if bfs is None:
        raise ValueError(f"the {d}-DoF configuration has no default BF set, so no LS-scratch "
                         "module (paper footnote 2); choose 3, 4, 5, 6 or 7")
    return WfDcobModule.scratch(
        dof_config(d), bfs, qlambda_config(lc), lc.i_r, lc.wf_c, lc.wf_eps,
        lc.abbreviation, lc.abbreviation_scale,
    )


class SingleLS:
    """One LS-scratch module, selected at every episode (module id 0)."""

    def __init__(self, config: RunConfig, task: Task) -> None:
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
