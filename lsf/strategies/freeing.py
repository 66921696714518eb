"""LS-freeing (paper §3.3): a trained module moved to a configuration with more DoF.

For each freeing direction F (robot.dof.FREEING_DIRECTIONS, A7) whose destination is (Ũ, X),
and each trained-enough B_src on F's source spaces with no LS-free child on (Ũ, X) in B_T, the
new module gets the freeing matrices D_U = C_U,dst^# C_U,src and D_X = C_X,dst C_X,src^# (eq. 7),
BFs μ' = D_X μ, Σ' = D_X Σ D_X^T (eq. 8) regularised along the new directions (A6), and wires
θ' = θ, U' = (g, D_U q_trg) (eqs. 9–10); I_R is unchanged and statistics are copied (A5).
Two choices make the transfer exact rather than "almost" [D]: the wire-fitting action metric is
carried over (``freed_metric``), and the constraint radii cover the stretched targets.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from lsf.learners.ngnet import NGnet
from lsf.learners.qlambda import PengQLambda
from lsf.learners.wirefitting import WireFitting
from lsf.module import WfDcobModule
from lsf.strategies.base import LS_FREE, Candidate, Context
from lsf.strategies.scratch import qlambda_config
from robot.dof import FREEING_DIRECTIONS, DofConfig, dof_config, freeing


def free_bfs(bfs: NGnet, d_x: np.ndarray, src: DofConfig, dst: DofConfig) -> NGnet:
    """Eq. 8 with A6's regulariser: μ' = D μ, Σ' = D Σ D^T + σ⊥² (I − D D^#).

    The BFs read the state dims S of the source; D = D_X restricted to S maps them onto the
    destination dims T: those it reaches plus every joint angle of the destination (the freed
    ones get variance σ⊥² only). σ⊥ is the RMS source σ over the joint-angle dims. Every BF
    then has the same variance across the new directions and its centre in the old subspace, so
    φ'(x') = φ_src(D^# x') exactly on the states the source can represent.
    """
    s = np.asarray(bfs.dims)
    m = d_x[:, s]  # (n_dst, |S|)
    reached = np.any(m != 0.0, axis=1)
    reached[dst.cp] = True
    t = np.flatnonzero(reached)
    d = m[t]  # (|T|, |S|)
    mu = bfs.mu @ d.T  # eq. 8, μ'_k = D μ_k
    sigma = bfs.covariances()  # (K, |S|, |S|)
    cov = np.einsum("ts,ksr,ur->ktu", d, sigma, d)  # D Σ_k D^T
    joint = np.isin(s, np.arange(src.cp.start, src.cp.stop))
    var = np.einsum("kii->ki", sigma)[:, joint]
    sigma_perp2 = float(np.mean(var))  # σ⊥² = (RMS source σ)²
    complement = np.eye(len(t)) - d @ np.linalg.pinv(d)
    complement[np.abs(complement) < 1e-12] = 0.0
    cov += sigma_perp2 * complement[None]
    return NGnet(mu=mu, dims=t, inv_sigma=np.linalg.inv(cov))


def freed_metric(metric: np.ndarray | None, d_u: np.ndarray) -> np.ndarray:
    """The destination's action metric [D]: M' = P^T M P + (I − D D^#) on the target block, with
    P = D^# (D = D_U), so that ||D_U Δ||_M' = ||Δ||_M: the wire-fitting distances, hence Q, of
    mapped actions equal the source's; the new directions get the identity."""
    n_src, n_dst = d_u.shape[1], d_u.shape[0]
    m = np.eye(1 + n_src) if metric is None else np.asarray(metric, dtype=float)
    p = np.linalg.pinv(d_u)  # (n_src, n_dst)
    out = np.zeros((1 + n_dst, 1 + n_dst))
    out[0, 0] = m[0, 0]  # g
    out[0, 1:] = m[0, 1:] @ p
    out[1:, 0] = out[0, 1:]
    out[1:, 1:] = p.T @ m[1:, 1:] @ p + (np.eye(n_dst) - d_u @ p)
    out[np.abs(out) < 1e-12] = 0.0
    return out


def free(src: WfDcobModule, dst: DofConfig, ctx: Context) -> WfDcobModule:
    """Eqs. 7–10 for one source module and one destination configuration."""
    d_u, d_x = freeing(src.dof.d, dst.d)
    bfs = free_bfs(src.bfs, d_x, src.dof, dst)
    state = src.wf.state_dict()
    n_wires = state["U"].shape[0]
    u = np.empty((n_wires, 1 + dst.d))
    u[:, 0] = state["U"][:, 0]  # eq. 10: g unchanged
    u[:, 1:] = state["U"][:, 1:] @ d_u.T  # q_trg' = D_U q_trg
    centres = state["centres"] @ d_u.T
    d_k = bfs.neighbour_distances(range(dst.cp.start, dst.cp.stop))  # in the dest C_p space
    n_i = n_wires // len(d_k)
    # D_U may stretch offsets (3→5: by √2 along the coupled joints): keep every transferred
    # target inside its sphere, since ||D_U v|| <= ||D_U||_2 ||v||.
    radii = np.maximum(np.repeat(d_k, n_i), np.linalg.norm(d_u, 2) * state["radii"])
    wf = WireFitting(
        theta=state["theta"],  # eq. 9
        u=u,
        g_range=state["g_range"],  # I_R unchanged
        centres=centres,
        radii=radii,
        c=float(state["c"]),
        eps=float(state["eps"]),
        metric=freed_metric(state.get("metric"), d_u),
    )
    learner = PengQLambda(wf, qlambda_config(ctx.learner, transfer=True))  # N_epsB = 0
    return WfDcobModule(dst, bfs, learner, src.abbreviation, src.abbreviation_scale)


def gen_free(ctx: Context, d: int) -> list[Candidate]:
    """GEN_bhv(LS-free, Ũ_d, X_d, Task)."""
    dst = dof_config(d)
    fc = ctx.fusion
    children = {b.src for b in ctx.on_pair(dst.name, dst.name) if b.ls == LS_FREE}
    out = []
    for s, t in FREEING_DIRECTIONS:
        if t != d:
            continue
        name = dof_config(s).name
        for b in ctx.on_pair(name, name):
            if not isinstance(b.policy, WfDcobModule):
                continue
            if b.id in children or not b.stats.trained_enough(fc.sigma_th):
                continue
            out.append(Candidate(
                LS_FREE, b.id, dst.name, dst.name, b.stats.copy(),
                partial(free, b.policy, dst, ctx),
                ctx.learner.tau0_transfer,
            ))
    return out
