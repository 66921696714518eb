"""The learning strategies (lsf/strategies): when each generator proposes a module, and what the
transfer LSs build (paper §3, docs/algorithms.md §6.4–6.5, A5–A7).

Generators are driven on hand-made pools (``Context``); the transfer LSs run on real WF-DCOB
modules (``scratch_module``) with random wire parameters. Reward statistics, UCB and selection
themselves are covered by test_stats_select.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.config import FusionConfig, LearnerConfig
from lsf.dyna_module import DynaModule
from lsf.learners.dyna import DynaConfig
from lsf.module import WfDcobModule
from lsf.stats import RewardStats
from lsf.strategies.accel import accelerate, gen_accel
from lsf.strategies.base import (
    LS_ACCEL,
    LS_FREE,
    LS_PLANNING,
    LS_SCRATCH,
    BehaviorModule,
    Candidate,
    Context,
)
from lsf.strategies.freeing import free, gen_free
from lsf.strategies.hierarchy import HSpace, gen_hierarchy
from lsf.strategies.planning import gen_planning, maze_bfs
from lsf.strategies.scratch import gen_scratch, scratch_module
from robot.dof import FREEING_DIRECTIONS, dof_config, freeing
from tasks.maze import MazeConfig, maze_state

LC = LearnerConfig()
FC = FusionConfig()
BF_DOFS = (3, 4, 5, 6, 7)  # configurations with a default BF set (16-DoF has none: footnote 2)
REL = 1e-6


def trained() -> RewardStats:
    """σ̄ = 0.1, σ_max = 1: σ̄/σ_max = 0.1 < σ_th = 0.2."""
    return RewardStats(r_mean=1.0, r2_mean=1.01, sigma_max=1.0, n=30)


def converging() -> RewardStats:
    """σ̄ = 0.5, σ_max = 1: seen episodes, but σ̄/σ_max = 0.5 ≥ σ_th."""
    return RewardStats(r_mean=1.0, r2_mean=1.25, sigma_max=1.0, n=30)


def untrained() -> RewardStats:
    """σ_max = 0 (a fresh module): never trained enough."""
    return RewardStats.zero()


def rel_diff(a: np.ndarray | float, b: np.ndarray | float) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.max(np.abs(a))), float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


@pytest.fixture(scope="module")
def sources() -> dict[int, WfDcobModule]:
    """One WF-DCOB module per configuration with a default BF set, with random θ and wire
    targets moved off their BF centres inside their constraint spheres (as learning does)."""
    rng = np.random.default_rng(12345)
    out = {}
    for d in BF_DOFS:
        m = scratch_module(d, LC)
        wf = m.wf
        wf.theta[...] = rng.normal(size=wf.theta.shape)
        direction = rng.normal(size=wf.centres.shape)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = wf.radii * rng.uniform(0.2, 0.99, size=wf.radii.shape)
        wf.U[:, 1:] = wf.centres + direction * radius[:, None]
        wf.U[:, 0] = rng.uniform(wf.g_range[:, 0], wf.g_range[:, 1])
        wf.constrain()  # a no-op here: the source is feasible
        m.learner.n_episodes = 37  # a source that has learned for a while
        out[d] = m
    return out


class Pool:
    """Hand-made behavior modules for a task's pool B_T (ids in creation order)."""

    def __init__(self) -> None:
        self.modules: list[BehaviorModule] = []

    def add(self, ls: str, d: int | str, stats: RewardStats, policy: object = None,
            src: int | None = None) -> BehaviorModule:
        name = d if isinstance(d, str) else dof_config(d).name
        b = BehaviorModule(len(self.modules), "crawl", ls, src, name, name, policy, stats, 0)
        self.modules.append(b)
        return b

    def ctx(self) -> Context:
        return Context("crawl", self.modules, LC, FC)


# ------------------------------------------------------------------ LS-scratch


def test_scratch_proposes_one_module_per_configuration_with_a_default_bf_set() -> None:
    ctx = Pool().ctx()
    for d in BF_DOFS:
        (c,) = gen_scratch(ctx, d)
        name = dof_config(d).name
        assert (c.ls, c.src, c.u_space, c.x_space) == (LS_SCRATCH, None, name, name)
        assert c.tau0 == LC.tau0_scratch == 2.0
    assert gen_scratch(ctx, 16) == []  # footnote 2: no default BF set for 16-DoF


def test_scratch_builds_an_untrained_wf_dcob_module_on_the_default_bfs() -> None:
    (c,) = gen_scratch(Pool().ctx(), 3)
    m = c.build()
    assert isinstance(m, WfDcobModule)
    assert m.dof.d == 3
    assert m.learner.n_episodes == 0
    assert m.learner.config.tau0 == LC.tau0_scratch
    assert np.all(m.wf.theta == 0.0)
    np.testing.assert_array_equal(m.wf.U[:, 1:], m.wf.centres)  # targets at the BF centres


def test_scratch_never_twice_on_the_same_pair() -> None:
    pool = Pool()
    pool.add(LS_ACCEL, 3, trained())  # another LS on (Ũ3, X3) does not block LS-scratch
    assert len(gen_scratch(pool.ctx(), 3)) == 1
    pool.add(LS_SCRATCH, 3, untrained())
    ctx = pool.ctx()
    assert gen_scratch(ctx, 3) == []
    for d in (4, 5, 6, 7):  # other pairs are unaffected
        assert len(gen_scratch(ctx, d)) == 1


# ------------------------------------------------------------------ LS-accelerating


def test_accel_only_for_trained_sources_on_the_pair(sources: dict[int, WfDcobModule]) -> None:
    pool = Pool()
    a = pool.add(LS_SCRATCH, 3, trained(), sources[3])
    pool.add(LS_SCRATCH, 3, untrained(), sources[3])
    pool.add(LS_SCRATCH, 3, converging(), sources[3])
    pool.add(LS_SCRATCH, 5, trained(), sources[5])  # trained, but on another pair
    cands = gen_accel(pool.ctx(), "3dof", "3dof")
    assert [c.src for c in cands] == [a.id]
    (c,) = cands
    assert (c.ls, c.u_space, c.x_space, c.tau0) == (LS_ACCEL, "3dof", "3dof", 0.1)
    assert [c.src for c in gen_accel(pool.ctx(), "5dof", "5dof")] == [3]


def test_accel_never_twice_for_the_same_source(sources: dict[int, WfDcobModule]) -> None:
    pool = Pool()
    a = pool.add(LS_SCRATCH, 3, trained(), sources[3])
    (c,) = gen_accel(pool.ctx(), "3dof", "3dof")
    child = pool.add(LS_ACCEL, 3, c.stats, c.build(), src=a.id)
    # the child (trained: statistics copied) may be accelerated again (a chain), the source not
    assert [c.src for c in gen_accel(pool.ctx(), "3dof", "3dof")] == [child.id]
    pool.add(LS_ACCEL, 3, untrained(), sources[3], src=child.id)
    assert gen_accel(pool.ctx(), "3dof", "3dof") == []


def test_accelerate_scales_intervals_and_their_ranges_only(
    sources: dict[int, WfDcobModule],
) -> None:
    src = sources[3]
    before = {k: v.copy() for k, v in src.wf.state_dict().items()}
    pool = Pool()
    pool.add(LS_SCRATCH, 3, trained(), src)
    (c,) = gen_accel(pool.ctx(), "3dof", "3dof")
    new = c.build()
    assert FC.f_accel == 0.95
    f = 0.95
    wf, sw = new.wf, src.wf
    np.testing.assert_array_equal(wf.U[:, 0], f * sw.U[:, 0])  # eq. 6: g ← f_accel g
    np.testing.assert_array_equal(wf.g_range, f * sw.g_range)  # both ends of every I_R range
    np.testing.assert_array_equal(wf.theta, sw.theta)  # eq. 5
    np.testing.assert_array_equal(wf.U[:, 1:], sw.U[:, 1:])  # q_trg unchanged
    np.testing.assert_array_equal(wf.centres, sw.centres)
    np.testing.assert_array_equal(wf.radii, sw.radii)
    assert np.all((wf.g_range[:, 0] <= wf.U[:, 0]) & (wf.U[:, 0] <= wf.g_range[:, 1]))
    assert new.bfs is src.bfs and new.dof is src.dof  # K^(B_new) = K^(B_src)
    # a transfer learner: τ0 = 0.1, δτ = 0.02, N_epsB = 0 (α and τ restart)
    assert new.learner.config.tau0 == 0.1 and new.learner.config.tau_decay == 0.02
    assert new.learner.n_episodes == 0 and src.learner.n_episodes == 37
    assert new.learner.tau == pytest.approx(0.1)
    # the source is not modified, now or by later changes to the new module
    wf.theta += 1.0
    wf.U[:, 0] *= 0.5
    wf.g_range *= 0.5
    for k, v in src.wf.state_dict().items():
        np.testing.assert_array_equal(v, before[k], err_msg=k)


def test_accelerating_twice_gives_f_accel_squared(sources: dict[int, WfDcobModule]) -> None:
    ctx = Pool().ctx()
    twice = accelerate(accelerate(sources[4], 0.95, ctx), 0.95, ctx)
    np.testing.assert_allclose(twice.wf.U[:, 0], 0.95**2 * sources[4].wf.U[:, 0], rtol=1e-15)
    np.testing.assert_allclose(twice.wf.g_range, 0.95**2 * sources[4].wf.g_range, rtol=1e-15)


# ------------------------------------------------------------------ LS-freeing


def test_free_proposes_exactly_along_the_freeing_directions(
    sources: dict[int, WfDcobModule],
) -> None:
    pool = Pool()
    ids = {d: pool.add(LS_SCRATCH, d, trained(), sources[d]).id for d in BF_DOFS}
    for d in BF_DOFS:  # untrained ones on every pair: never a source
        pool.add(LS_SCRATCH, d, untrained(), sources[d])
        pool.add(LS_SCRATCH, d, converging(), sources[d])
    ctx = pool.ctx()
    for dest in (3, 4, 5, 6, 7, 16):
        cands = gen_free(ctx, dest)
        expected = sorted(ids[s] for s, t in FREEING_DIRECTIONS if t == dest)
        assert sorted(c.src for c in cands) == expected, dest
        name = dof_config(dest).name
        for c in cands:
            assert (c.ls, c.u_space, c.x_space, c.tau0) == (LS_FREE, name, name, 0.1)
    assert gen_free(ctx, 3) == [] and gen_free(ctx, 4) == []  # nothing frees into them
    assert {s for s, t in FREEING_DIRECTIONS if t == 16} == {4, 7}  # A7: 3→4 is no inclusion


def test_free_never_twice_for_the_same_destination_and_source(
    sources: dict[int, WfDcobModule],
) -> None:
    pool = Pool()
    s5 = pool.add(LS_SCRATCH, 5, trained(), sources[5])
    s6 = pool.add(LS_SCRATCH, 6, trained(), sources[6])
    assert sorted(c.src for c in gen_free(pool.ctx(), 7)) == [s5.id, s6.id]
    pool.add(LS_FREE, 6, untrained(), sources[6], src=s5.id)  # 5→6 child of s5
    ctx = pool.ctx()
    assert gen_free(ctx, 6) == []  # (6dof, s5) exists
    assert sorted(c.src for c in gen_free(ctx, 7)) == [s5.id, s6.id]  # (7dof, s5) does not
    pool.add(LS_FREE, 7, untrained(), sources[7], src=s5.id)
    assert [c.src for c in gen_free(pool.ctx(), 7)] == [s6.id]


# the freeing experiment: (source, destination) for every direction of A7
DIRECTIONS = [(3, 5), (5, 6), (5, 7), (6, 7), (7, 16), (4, 16)]


@pytest.fixture(scope="module")
def freed(sources: dict[int, WfDcobModule]) -> dict[tuple[int, int], WfDcobModule]:
    assert sorted(DIRECTIONS) == sorted(FREEING_DIRECTIONS)
    ctx = Pool().ctx()
    return {(s, t): free(sources[s], dof_config(t), ctx) for s, t in DIRECTIONS}


def source_states(m: WfDcobModule, rng: np.random.Generator, n: int = 8) -> np.ndarray:
    """Random states of the source's configuration near its BF centres."""
    d = m.dof
    xs = np.zeros((n, d.state_dim))
    xs[:, 0] = rng.uniform(0.05, 0.2, n)
    quat = rng.normal(size=(n, 4))
    xs[:, 1:5] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    centres = m.bfs.centres(d.cp)[rng.integers(m.bfs.K, size=n)]
    xs[:, d.cp] = centres + 0.2 * rng.normal(size=centres.shape)
    xs[:, d.cp.stop:] = rng.normal(size=(n, d.state_dim - d.cp.stop))
    return xs


def mapped(d_u: np.ndarray, a: np.ndarray) -> np.ndarray:
    """a' = (g, D_U q_trg)."""
    return np.concatenate([a[:1], d_u @ a[1:]])


@pytest.mark.parametrize(("s", "t"), DIRECTIONS, ids=[f"{s}to{t}" for s, t in DIRECTIONS])
def test_freed_module_has_the_source_features_wire_values_and_policy(
    sources: dict[int, WfDcobModule], freed: dict, s: int, t: int,
) -> None:
    """Eqs. 7–10 with A6: on every state the source can represent, x' = D_X x, the freed
    module's features, wire values, V, greedy action and wire distribution are the source's."""
    src, dst = sources[s], freed[(s, t)]
    d_u, d_x = freeing(s, t)
    assert dst.dof.d == t
    rng = np.random.default_rng(s * 100 + t)
    for x in source_states(src, rng):
        x_new = d_x @ x
        phi, phi_new = src.bfs.features(x), dst.bfs.features(x_new)
        assert rel_diff(phi_new, phi) < REL
        assert rel_diff(dst.wf.wire_values(phi_new), src.wf.wire_values(phi)) < REL
        assert dst.wf.value(phi_new) == pytest.approx(src.wf.value(phi), rel=REL)
        assert dst.wf.greedy_wire(phi_new) == src.wf.greedy_wire(phi)
        a_src, _ = src.wf.greedy(phi)
        a_new, _ = dst.wf.greedy(phi_new)
        assert rel_diff(a_new, mapped(d_u, a_src)) < REL
        p_src = src.wf.boltzmann_probabilities(phi, 0.1)
        assert rel_diff(dst.wf.boltzmann_probabilities(phi_new, 0.1), p_src) < REL


@pytest.mark.parametrize(("s", "t"), DIRECTIONS, ids=[f"{s}to{t}" for s, t in DIRECTIONS])
def test_freed_module_q_at_mapped_wire_actions_equals_the_source(
    sources: dict[int, WfDcobModule], freed: dict, s: int, t: int,
) -> None:
    """Q'(D_X x, (g_i, D_U q_trg,i)) = Q(x, U_i) for every wire i (relative difference < 1e-6),
    in every direction, those where D_U is not an isometry included (3→5: singular values √2,
    √2, 1; 7→16: all √2; 4→16: √3, √3, √2, √2): free() carries the wire-fitting action metric
    over (lsf/strategies/freeing.py, ``freed_metric``: ||D_U Δ||_M' = ||Δ||_M), so the distances
    ||a − U_i||_M of wire-fitting's interpolator (lsf/learners/wirefitting.py, ``interpolate``)
    and hence Q are the source's."""
    src, dst = sources[s], freed[(s, t)]
    d_u, d_x = freeing(s, t)
    rng = np.random.default_rng(s * 100 + t + 1)
    worst = 0.0
    for x in source_states(src, rng, n=4):
        phi, phi_new = src.bfs.features(x), dst.bfs.features(d_x @ x)
        wires = [src.wf.greedy_wire(phi), *rng.integers(src.wf.n_wires, size=10)]
        for i in wires:
            q_src = src.wf.q(phi, src.wf.U[i])
            q_new = dst.wf.q(phi_new, mapped(d_u, src.wf.U[i]))
            worst = max(worst, abs(q_new - q_src) / max(abs(q_src), 1e-12))
    assert worst < REL, f"max relative difference of Q at mapped wire actions: {worst:.3g}"


@pytest.mark.parametrize(("s", "t"), DIRECTIONS, ids=[f"{s}to{t}" for s, t in DIRECTIONS])
def test_freed_wires_map_targets_keep_intervals_and_values(
    sources: dict[int, WfDcobModule], freed: dict, s: int, t: int,
) -> None:
    src, dst = sources[s], freed[(s, t)]
    d_u, _ = freeing(s, t)
    np.testing.assert_array_equal(dst.wf.theta, src.wf.theta)  # eq. 9
    np.testing.assert_array_equal(dst.wf.U[:, 0], src.wf.U[:, 0])  # eq. 10: g unchanged
    np.testing.assert_allclose(dst.wf.U[:, 1:], src.wf.U[:, 1:] @ d_u.T, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(dst.wf.g_range, src.wf.g_range)  # I_R unchanged
    np.testing.assert_allclose(dst.wf.centres, src.wf.centres @ d_u.T, rtol=0, atol=1e-12)
    # the wire centres are the freed BF centres in the destination's C_p space
    n_i = len(LC.i_r)
    cp = dst.dof.cp
    np.testing.assert_allclose(
        dst.wf.centres, np.repeat(dst.bfs.centres(cp), n_i, axis=0), rtol=0, atol=1e-12)
    # a transfer learner, starting afresh; the source keeps its own
    assert dst.learner.config.tau0 == 0.1 and dst.learner.n_episodes == 0
    assert src.learner.n_episodes == 37 and src.dof.d == s


@pytest.mark.parametrize(("s", "t"), DIRECTIONS, ids=[f"{s}to{t}" for s, t in DIRECTIONS])
def test_freed_module_satisfies_its_own_constraints(
    sources: dict[int, WfDcobModule], freed: dict, s: int, t: int,
) -> None:
    """The freed wires are feasible: g_i in I_R[j] and ||q_trg,i − C_p μ'_k|| ≤ d'_k, so the
    first Q(λ) update's ``constrain()`` leaves the transferred targets where they are. D_U
    stretches the target offsets q_trg,i − C_p μ_k (by up to √2, √3 for 3→5 and 4→16) more than
    the d'_k recomputed from the freed BFs grow: free() (lsf/strategies/freeing.py) takes as
    radii the larger of d'_k and ||D_U||₂ times the source's radii."""
    dst = freed[(s, t)]
    wf = dst.wf
    assert np.all((wf.g_range[:, 0] <= wf.U[:, 0]) & (wf.U[:, 0] <= wf.g_range[:, 1]))
    excess = np.linalg.norm(wf.U[:, 1:] - wf.centres, axis=1) - wf.radii
    n_bad = int(np.sum(excess > 1e-9))
    assert n_bad == 0, (f"{n_bad}/{wf.n_wires} targets outside their sphere, by up to "
                        f"{excess.max():.3f} rad")
    before = wf.U.copy()
    wf.constrain()
    np.testing.assert_array_equal(wf.U, before)


def test_free_builds_a_16_dof_module_without_a_default_bf_set(
    sources: dict[int, WfDcobModule], freed: dict,
) -> None:
    for s in (4, 7):
        m = freed[(s, 16)]
        assert m.dof.d == 16 and m.bfs.K == sources[s].bfs.K
        assert m.d_k.shape == (m.bfs.K,) and np.all(np.isfinite(m.d_k)) and np.all(m.d_k > 0)


# ------------------------------------------------------------------ statistics of candidates


def test_transfer_candidates_copy_the_source_statistics(
    sources: dict[int, WfDcobModule],
) -> None:
    pool = Pool()
    b = pool.add(LS_SCRATCH, 5, trained(), sources[5])
    cands: list[Candidate] = [*gen_accel(pool.ctx(), "5dof", "5dof"), *gen_free(pool.ctx(), 6),
                              *gen_free(pool.ctx(), 7)]
    assert sorted(c.ls for c in cands) == [LS_ACCEL, LS_FREE, LS_FREE]
    for c in cands:
        assert c.stats is not b.stats
        assert (c.stats.r_mean, c.stats.r2_mean, c.stats.sigma_max) == (1.0, 1.01, 1.0)
        assert c.stats.ucb(FC.f_ucb) == b.stats.ucb(FC.f_ucb)
        c.stats.update(-5.0, FC.alpha_r)  # the child learns on its own
    assert (b.stats.r_mean, b.stats.r2_mean, b.stats.sigma_max, b.stats.n) == (1.0, 1.01, 1.0, 30)
    stats = [c.stats for c in cands]
    assert len({id(x) for x in stats}) == len(stats)


def planning_candidates(ctx: Context, h: str = "H0") -> list[Candidate]:
    return gen_planning(ctx, h, "maze", ("crawl", "turn-left", "turn-right"),
                        maze_bfs(MazeConfig()), maze_state, DynaConfig())


def test_scratch_and_planning_candidates_start_from_zero_statistics() -> None:
    ctx = Pool().ctx()
    for c in [*gen_scratch(ctx, 3), *planning_candidates(ctx)]:
        assert (c.stats.r_mean, c.stats.r2_mean, c.stats.sigma_max, c.stats.n) == (0, 0, 0, 0)
        assert c.stats.ucb(FC.f_ucb) == 0.0
    a, b = gen_scratch(ctx, 3)[0].stats, gen_scratch(ctx, 3)[0].stats
    assert a is not b


# ------------------------------------------------------------------ LS-planning


def test_planning_once_per_discrete_space_and_state_space() -> None:
    pool = Pool()
    (c,) = planning_candidates(pool.ctx())
    assert (c.ls, c.src, c.u_space, c.x_space) == (LS_PLANNING, None, "H0", "maze")
    m = c.build()
    assert isinstance(m, DynaModule)
    assert m.actions == ("crawl", "turn-left", "turn-right")
    assert m.dyna.theta.shape == (3, maze_bfs(MazeConfig()).K) and m.dyna.n_episodes == 0
    b = BehaviorModule(0, "maze", LS_PLANNING, None, "H0", "maze", m, c.stats, 0, c.tau0)
    ctx = Context("maze", [b], LC, FC)
    assert planning_candidates(ctx, "H0") == []  # the same setup: never twice
    assert len(planning_candidates(ctx, "H1")) == 1  # a new H gets its own planning module


# ------------------------------------------------------------------ LS-hierarchy

SEQUENCE = {"crawl": "locomotion", "turn-left": "locomotion", "turn-right": "locomotion",
            "maze": "maze"}


def test_hierarchy_collects_the_subtasks_that_have_modules_in_sequence_order() -> None:
    # pools given in another order than the sequence: H follows the sequence
    pools = {"turn-right": [object()], "maze": [], "turn-left": [], "crawl": [object()]}
    h = gen_hierarchy("locomotion", SEQUENCE, pools, [], 0)
    assert h == HSpace("H0", ("crawl", "turn-right"))
    assert gen_hierarchy("locomotion", SEQUENCE, pools, [h], 1) is None  # nothing changed
    pools["turn-left"] = [object()]
    h1 = gen_hierarchy("locomotion", SEQUENCE, pools, [h], 1)
    assert h1 == HSpace("H1", ("crawl", "turn-left", "turn-right"))  # the set changed: a new H'
    assert gen_hierarchy("locomotion", SEQUENCE, pools, [h, h1], 2) is None


def test_hierarchy_needs_a_subtask_category_with_trained_subtasks() -> None:
    pools = {t: [object()] for t in SEQUENCE}
    assert gen_hierarchy(None, SEQUENCE, pools, [], 0) is None  # a primitive task
    empty = {t: [] for t in SEQUENCE}
    assert gen_hierarchy("locomotion", SEQUENCE, empty, [], 0) is None
    assert gen_hierarchy("swimming", SEQUENCE, pools, [], 0) is None


def test_hand_made_statistics_and_paper_values() -> None:
    assert (FC.sigma_th, FC.f_accel, LC.tau0_transfer, LC.delta_tau) == (0.2, 0.95, 0.1, 0.02)
    assert math.isclose(trained().sigma, 0.1) and trained().trained_enough(FC.sigma_th)
    assert not converging().trained_enough(FC.sigma_th)
    assert not untrained().trained_enough(FC.sigma_th)
