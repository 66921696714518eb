"""LS-scratch (paper §3.1): a new WF-DCOB module that learns the task from scratch.

GEN_bhv(LS-scr, Ũ, X, Task) proposes a module when Ũ is a command space, X has a default BF
set (none for 16-DoF: footnote 2) and B_T has no LS-scratch module on the same (Ũ, X).
"""

from __future__ import annotations

from lsf.config import LearnerConfig
from lsf.learners.bfsets import default_bfset
from lsf.learners.qlambda import QLambdaConfig
from lsf.module import WfDcobModule
from lsf.stats import RewardStats
from lsf.strategies.base import LS_SCRATCH, Candidate, Context
from robot.dof import dof_config


def qlambda_config(lc: LearnerConfig, transfer: bool = False) -> QLambdaConfig:
    """Peng's Q(λ) of a module: τ0 = 2 for LS-scratch, 0.1 for LS-accel/free [P §4.2]."""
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
    """WF-DCOB on the default BF set of the d-DoF configuration, wires as WF-DCOB's manner."""
    bfs = default_bfset(d)
    if bfs is None:
        raise ValueError(f"the {d}-DoF configuration has no default BF set, so no LS-scratch "
                         "module (paper footnote 2); choose 3, 4, 5, 6 or 7")
    return WfDcobModule.scratch(
        dof_config(d), bfs, qlambda_config(lc), lc.i_r, lc.wf_c, lc.wf_eps,
        lc.abbreviation, lc.abbreviation_scale,
    )


def gen_scratch(ctx: Context, d: int) -> list[Candidate]:
    """GEN_bhv(LS-scr, Ũ_d, X_d, Task)."""
    name = dof_config(d).name
    if default_bfset(d) is None:
        return []
    if any(b.ls == LS_SCRATCH for b in ctx.on_pair(name, name)):
        return []  # "the same setup": at most one LS-scratch module per (Ũ, X)
    lc = ctx.learner
    return [Candidate(LS_SCRATCH, None, name, name, RewardStats.zero(),
                      lambda: scratch_module(d, lc), lc.tau0_scratch)]
