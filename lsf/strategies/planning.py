"""LS-planning (paper §3.4): a Dyna-MG module with Q(λ) on a discrete action space.

GEN_bhv(LS-pln, U, X, Task) proposes a module when U is discrete (an H built by LS-hierarchy)
and B_T has no LS-planning module on (U, X). It uses the default BFs of X, whose layout the task
gives (:meth:`lsf.protocols.PlanningTask.state_bf_layout`; the maze's 200 BFs), for the value
function and the reward and dynamics models. Statistics start at 0 ([D], as
LS-scratch).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from lsf.config import LearnerConfig
from lsf.learners.dyna import DynaConfig, DynaMG
from lsf.learners.ngnet import NGnet
from lsf.learners.qlambda import QLambdaConfig
from lsf.module import DynaModule
from lsf.stats import RewardStats
from lsf.strategies.base import LS_PLANNING, Candidate, Context
from lsf.strategies.scratch import qlambda_config
from robot.sim import Simulator
from tasks.maze import MazeConfig, bf_layout


def state_bfs(centres: np.ndarray, widths: np.ndarray) -> NGnet:
    """The default BFs of a state space X: Gaussians at ``centres`` (K × dim X) sharing one
    diagonal covariance with standard deviations ``widths`` (dim X)."""
    return NGnet(mu=centres, dims=np.arange(centres.shape[1]),
                 inv_sigma_diag=np.broadcast_to(1 / widths**2, centres.shape))


def maze_bfs(cfg: MazeConfig) -> NGnet:
    """Dyna's 200 BFs of X_maze (5×5 positions × 8 headings, docs/maze.md §4) as an NGnet."""
    return state_bfs(*bf_layout(cfg))


def planning_qlambda(learner: LearnerConfig, dyna: DynaConfig) -> QLambdaConfig:
    """Peng's Q(λ) of an LS-planning module: LS-scratch's (τ0 = 2, δτ = 0.02, [D]
    docs/algorithms.md §5), with Dyna's maze-level τ0 and δτ where it sets them."""
    q = qlambda_config(learner)
    return replace(q, tau0=q.tau0 if dyna.tau0 is None else dyna.tau0,
                   tau_decay=q.tau_decay if dyna.tau_decay is None else dyna.tau_decay)


def planning_module(
    actions: tuple[str, ...],
    bfs: NGnet,
    observe_state: Callable[[Simulator], np.ndarray],
    dyna: DynaConfig,
    qcfg: QLambdaConfig,
) -> DynaModule:
    return DynaModule(bfs, DynaMG(len(actions), bfs.K, dyna, qcfg), actions, observe_state)


def gen_planning(
    ctx: Context,
    u_space: str,
    x_space: str,
    actions: tuple[str, ...],
    bfs: NGnet,
    observe_state: Callable[[Simulator], np.ndarray],
    dyna: DynaConfig,
) -> list[Candidate]:
    """GEN_bhv(LS-pln, H, X, Task) for a discrete space ``u_space`` of ``actions``."""
    if any(b.ls == LS_PLANNING for b in ctx.on_pair(u_space, x_space)):
        return []
    qcfg = planning_qlambda(ctx.learner, dyna)
    return [Candidate(
        LS_PLANNING, None, u_space, x_space, RewardStats.zero(),
        lambda: planning_module(actions, bfs, observe_state, dyna, qcfg),
        qcfg.tau0,
    )]
