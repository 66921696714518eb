"""LS-accelerating (paper §3.2): a faster copy of a trained module on the same spaces.

For each B_src on (Ũ, X) that is trained enough (σ̄/σ̄_max < σ_th) and has no LS-accel child in
B_T, the new module copies the BFs and wire values and multiplies every interval factor g and
both ends of every range in I_R by f_accel < 1 (eqs. 5–6): it transfers the policy and its
physical limits. Statistics are copied from the source (paper §2.2, A5).
"""

from __future__ import annotations

from functools import partial

from lsf.learners.qlambda import PengQLambda
from lsf.learners.wirefitting import WireFitting
from lsf.module import WfDcobModule
from lsf.strategies.base import LS_ACCEL, Candidate, Context
from lsf.strategies.scratch import qlambda_config


def accelerate(src: WfDcobModule, f_accel: float, ctx: Context) -> WfDcobModule:
    """Eqs. 5–6: θ_i copied; U_i = (f_accel g_i, q_trg,i); I_R scaled by f_accel."""
    state = src.wf.state_dict()  # copies
    state["U"][:, 0] *= f_accel  # eq. 6
    state["g_range"] *= f_accel  # I_R^(B_new) = f_accel I_R^(B_src)
    wf = WireFitting.from_state_dict(state)
    learner = PengQLambda(wf, qlambda_config(ctx.learner, transfer=True))  # N_epsB = 0
    return WfDcobModule(src.dof, src.bfs, learner, src.abbreviation, src.abbreviation_scale)


def gen_accel(ctx: Context, u_space: str, x_space: str) -> list[Candidate]:
    """GEN_bhv(LS-accel, Ũ, X, Task)."""
    fc = ctx.fusion
    pool = ctx.on_pair(u_space, x_space)
    with_child = {b.src for b in ctx.pool if b.ls == LS_ACCEL}
    out = []
    for b in pool:
        if not isinstance(b.policy, WfDcobModule):
            continue
        if b.id in with_child or not b.stats.trained_enough(fc.sigma_th):
            continue
        out.append(Candidate(
            LS_ACCEL, b.id, u_space, x_space, b.stats.copy(),
            partial(accelerate, b.policy, fc.f_accel, ctx),
            ctx.learner.tau0_transfer,
        ))
    return out
