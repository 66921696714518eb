"""The LS fusion engine (lsf/engine.py, Algorithm 1 of the paper; docs/algorithms.md §6.3–6.5,
A2, A11–A13) on the real code and the real ODE engine.

Selection and the module cap are driven directly through ``Fusion._select`` on hand-made pools;
the rest reads one smoke HumanoidMaze run (``run(preset("smoke", task="maze", seed=0))``, shared
by the module) and a few smoke crawl episodes for the state-dict round trip.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pytest

import experiments.run.runner as runner
from experiments.config import SMOKE_SEQUENCE, FusionConfig, preset
from experiments.run.runfile import read_table
from lsf.engine import Fusion, TaskState
from lsf.module import DynaModule, WfDcobModule
from lsf.select import select, tau_lsd
from lsf.stats import RewardStats
from lsf.strategies.base import (
    LS_ACCEL,
    LS_FREE,
    LS_HIERARCHY,
    LS_PLANNING,
    LS_SCRATCH,
    BehaviorModule,
    Candidate,
)
from robot.dof import FREEING_DIRECTIONS
from robot.sim import Simulator
from tasks.schedule import Schedule

PRIMITIVES = ("crawl", "turn-left", "turn-right")
ALL_LS = {LS_SCRATCH, LS_ACCEL, LS_FREE, LS_PLANNING, LS_HIERARCHY}


def s(x: bytes | str) -> str:
    return x.decode() if isinstance(x, bytes) else x


# ------------------------------------------------------------------ selection on hand-made pools


def stats_with_ucb(ucb: float) -> RewardStats:
    """σ̄ = 0, so UCB = R̄ = ucb."""
    return RewardStats(r_mean=ucb, r2_mean=ucb * ucb, sigma_max=0.0, n=10)


def fusion_with_pool(ucbs: list[float], tau_lsd0: float = 1e-9,
                     policy: object = None) -> tuple[Fusion, TaskState]:
    """A crawl Fusion whose pool holds LS-scratch modules on (Ũ3, X3) with the given UCBs (their
    policies are never run: selection reads only the statistics)."""
    config = preset("smoke", task="crawl", fusion=FusionConfig(tau_lsd0=tau_lsd0))
    f = runner.make_agent(config)
    st = f.states["crawl"]
    for i, u in enumerate(ucbs):
        st.pool.append(BehaviorModule(i, "crawl", LS_SCRATCH, None, "3dof", "3dof", policy,
                                      stats_with_ucb(u), 0))
    f.next_id = len(ucbs)
    return f, st


class Counting:
    """A candidate's build that counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self) -> object:
        self.calls += 1
        return object()


def candidate(ucb: float, ls: str = LS_SCRATCH, u: str = "5dof") -> tuple[Candidate, Counting]:
    build = Counting()
    return Candidate(ls, None, u, u, stats_with_ucb(ucb), build, 2.0), build


def removals(f: Fusion) -> list[dict[str, Any]]:
    return [row for table, row in f._events if table == "removed"]


def test_module_cap_keeps_20_and_removes_the_lowest_ucb_with_real_generators() -> None:
    """20 modules on (Ũ3, X3) with UCB < 0; the generators propose LS-scratch modules on the
    other pairs (UCB 0), which dominate at a tiny τ_lsd."""
    assert FusionConfig().max_modules == 20
    ucbs = [-1.0 - ((7 * i) % 20) for i in range(20)]  # distinct, lowest (−20) at index 7·i ≡ 19
    f, st = fusion_with_pool(ucbs)
    old = list(st.pool)
    f._select(st, np.random.default_rng(0), generate=True)
    new = st.current
    assert new is not None and new not in old
    assert new.ls == LS_SCRATCH and new.u_space in {"4dof", "5dof", "6dof", "7dof"}
    assert isinstance(new.policy, WfDcobModule)  # the selected candidate was built
    assert len(st.pool) == 20 and new in st.pool
    (gone,) = [b for b in old if b not in st.pool]
    assert gone.stats.ucb(2.0) == min(ucbs) == -20.0
    assert removals(f) == [{"id": gone.id, "episode": 0}]
    added = [row for table, row in f._events if table == "modules"]
    assert [r["id"] for r in added] == [new.id] == [20]


def test_module_cap_never_removes_b_next_even_with_the_lowest_ucb() -> None:
    ucbs = [float(i) for i in range(20)]
    f, st = fusion_with_pool(ucbs, tau_lsd0=1e6)  # near-uniform selection
    c, build = candidate(-100.0)  # far below every module of the pool
    f._generate = lambda st: [c]  # type: ignore[method-assign]
    # the first seed whose draw picks the candidate (index 20) at this temperature
    tau = tau_lsd(0, 1e6, f.config.fusion.delta_tau_lsd)
    seed = next(k for k in range(10_000)
                if select([*ucbs, -100.0], tau, np.random.default_rng(k))[0] == 20)
    f._select(st, np.random.default_rng(seed), generate=True)
    assert build.calls == 1
    new = st.current
    assert new is not None and new.stats is c.stats and new in st.pool
    assert len(st.pool) == 20
    assert removals(f) == [{"id": 0, "episode": 0}]  # UCB 0: the lowest except B_next
    assert [b.id for b in st.pool] == [*range(1, 20), 20]


def test_only_the_selected_candidate_is_built_and_joins_the_pool() -> None:
    f, st = fusion_with_pool([-3.0, -2.0])
    (c1, b1), (c2, b2), (c3, b3) = candidate(-1.0, u="4dof"), candidate(5.0), candidate(0.0)
    c2.src = 1
    c2.ls = LS_ACCEL
    f._generate = lambda st: [c1, c2, c3]  # type: ignore[method-assign]
    f._select(st, np.random.default_rng(0), generate=True)
    assert (b1.calls, b2.calls, b3.calls) == (0, 1, 0)
    assert len(st.pool) == 3 and removals(f) == []
    new = st.pool[-1]
    assert st.current is new
    assert (new.id, new.ls, new.src, new.u_space, new.x_space) == (2, LS_ACCEL, 1, "5dof", "5dof")
    assert new.created == 0 and new.tau0 == 2.0
    # at the next selection an existing module wins: nothing is built, nothing joins
    (c4, b4) = candidate(-10.0, u="6dof")
    f._generate = lambda st: [c4]  # type: ignore[method-assign]
    f._select(st, np.random.default_rng(1), generate=True)
    assert b4.calls == 0 and st.current is new and len(st.pool) == 3


def test_selection_without_generation_picks_from_the_pool_only() -> None:
    """Subtask re-selection (A11) never generates: _generate must not even be called."""
    f, st = fusion_with_pool([1.0, 3.0, 2.0])

    def no_generation(st: TaskState) -> list[Candidate]:
        raise AssertionError("generated")

    f._generate = no_generation  # type: ignore[method-assign]
    f._select(st, np.random.default_rng(0), generate=False)
    assert st.current is st.pool[1] and len(st.pool) == 3


def test_selection_events_hold_every_option_with_its_probability() -> None:
    f, st = fusion_with_pool([-3.0, -2.0], tau_lsd0=1.0)
    cands = [candidate(u)[0] for u in (-1.0, 0.5)]
    f._generate = lambda st: cands  # type: ignore[method-assign]
    f._select(st, np.random.default_rng(3), generate=True)
    rows = [row for table, row in f._events if table == "selection"]
    assert len(rows) == 4 and {r["event"] for r in rows} == {0}
    np.testing.assert_allclose([r["ucb"] for r in rows], [-3.0, -2.0, -1.0, 0.5])
    p = np.exp(np.array([-3.0, -2.0, -1.0, 0.5]) - 0.5)
    np.testing.assert_allclose([r["probability"] for r in rows], p / p.sum(), rtol=1e-12)
    (chosen,) = [r for r in rows if r["chosen"]]
    assert chosen["module"] == st.current.id
    assert all(r["module"] == -1 for r in rows[2:] if not r["chosen"])  # unselected candidates


def test_an_empty_pool_with_no_applicable_ls_is_an_error() -> None:
    f = runner.make_agent(preset("smoke", task="maze"))
    with pytest.raises(RuntimeError, match="maze"):
        f._select(f.states["maze"], np.random.default_rng(0), generate=True)


# ------------------------------------------------------------------ the smoke HumanoidMaze run


@pytest.fixture(scope="module")
def smoke(smoke_maze: Any) -> dict[str, Any]:
    """One smoke HumanoidMaze run (seed 0, the session's: tests/conftest.py): its tables, its
    config and the Fusion that ran it."""
    config, path, fusion = smoke_maze.config, smoke_maze.path, smoke_maze.agent
    assert config == preset("smoke", task="maze", seed=0)
    return {
        "config": config, "path": path, "fusion": fusion,
        "episodes": read_table(path, "episodes"), "modules": read_table(path, "modules"),
        "selection": read_table(path, "selection"),
    }


def test_smoke_sequence_runs_end_to_end_with_every_ls(smoke: dict[str, Any]) -> None:
    config = smoke["config"]
    assert config.stages == SMOKE_SEQUENCE and config.fusion.n_lsbh == config.fusion.n_lssp == 2
    ep = smoke["episodes"]
    assert len(ep) == config.episodes == 36
    assert not ep["diverged"].any()
    assert np.all(np.isfinite(ep["return"])) and np.all(np.isfinite(ep["R"]))
    used = {s(x) for x in smoke["modules"]["ls"]}
    assert used == ALL_LS, f"missing: {ALL_LS - used}"


def test_episodes_follow_the_schedule(smoke: dict[str, Any]) -> None:
    ep = smoke["episodes"]
    schedule = Schedule.of(smoke["config"].stages)
    np.testing.assert_array_equal(ep["episode"], np.arange(schedule.total))
    counts: Counter[str] = Counter()
    for row in ep:
        task = s(row["task"])
        assert task == schedule.task_at(int(row["episode"]))
        assert row["task_episode"] == counts[task]
        counts[task] += 1
    assert dict(counts) == dict(SMOKE_SEQUENCE)


def test_every_episode_runs_a_module_of_its_own_task(smoke: dict[str, Any]) -> None:
    mods = {int(m["id"]): m for m in smoke["modules"]}
    for row in smoke["episodes"]:
        m = mods[int(row["module"])]
        assert s(m["task"]) == s(row["task"]) and s(m["ls"]) == s(row["ls"])
        assert s(m["u_space"]) == s(row["dof"])
        assert m["created"] <= row["episode"]
        assert s(m["ls"]) != LS_HIERARCHY  # a supplementary module is never run


def test_transfer_modules_come_from_a_module_of_the_same_task(smoke: dict[str, Any]) -> None:
    mods = {int(m["id"]): m for m in smoke["modules"]}
    for m in mods.values():
        ls = s(m["ls"])
        if ls in (LS_SCRATCH, LS_PLANNING, LS_HIERARCHY):
            assert m["source"] == -1
            continue
        src = mods[int(m["source"])]
        assert s(src["task"]) == s(m["task"]) and src["created"] <= m["created"]
        if ls == LS_ACCEL:
            assert s(src["u_space"]) == s(m["u_space"])
        else:
            d_src, d_dst = (int(s(x).removesuffix("dof")) for x in (src["u_space"], m["u_space"]))
            assert (d_src, d_dst) in FREEING_DIRECTIONS


def test_selection_events_are_distributions_with_one_choice(smoke: dict[str, Any]) -> None:
    sel = smoke["selection"]
    events = np.unique(sel["event"])
    np.testing.assert_array_equal(events, np.arange(events.size))  # numbered 0, 1, ...
    for e in events:
        rows = sel[sel["event"] == e]
        assert len({s(t) for t in rows["task"]}) == 1 and len(set(rows["episode"])) == 1
        assert rows["probability"].sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(rows["probability"] >= 0)
        assert rows["chosen"].sum() == 1
        assert rows["module"][rows["chosen"]][0] >= 0
        # existing modules appear with their id; unselected candidates with −1
        ids = rows["module"][rows["module"] >= 0]
        assert len(set(ids)) == len(ids)


def test_selections_happen_every_n_lsbh_task_episodes(smoke: dict[str, Any]) -> None:
    """Lines 4–12 at n_T mod N_LSBh = 0 only; B_cur is kept in between."""
    ep, sel = smoke["episodes"], smoke["selection"]
    n_lsbh = smoke["config"].fusion.n_lsbh
    chosen = sel[sel["chosen"]]
    own = {(int(r["episode"]), s(r["task"])): int(r["module"]) for r in chosen}
    for row in ep:
        key = (int(row["episode"]), s(row["task"]))
        if row["task_episode"] % n_lsbh == 0:
            assert own[key] == row["module"], key  # selected at this episode, and run
        else:
            assert key not in own, key
            assert row["module"] == ep["module"][row["episode"] - 1]  # B_cur kept
    n_own = sum(1 for row in ep if row["task_episode"] % n_lsbh == 0)
    n_own_events = sum(1 for r in chosen if s(r["task"]) == s(ep["task"][r["episode"]]))
    assert n_own_events == n_own


def test_hierarchy_is_made_for_the_maze_at_its_first_episode(smoke: dict[str, Any]) -> None:
    mods, ep = smoke["modules"], smoke["episodes"]
    maze_start = int(ep["episode"][ep["task"] == b"maze"][0])
    assert maze_start == 32
    hier = mods[mods["ls"] == LS_HIERARCHY.encode()]
    assert len(hier) == 1  # the subtasks never changed during the maze: no H'
    (h,) = hier
    assert (s(h["task"]), s(h["u_space"]), s(h["x_space"])) == ("maze", "H0", "maze")
    assert h["created"] == maze_start and h["source"] == -1
    st = smoke["fusion"].states["maze"]
    assert [(x.name, x.actions) for x in st.h_spaces] == [("H0", PRIMITIVES)]
    for name in PRIMITIVES:
        assert smoke["fusion"].states[name].h_spaces == []


def test_maze_episodes_all_use_a_planning_module_on_h0(smoke: dict[str, Any]) -> None:
    ep, mods = smoke["episodes"], smoke["modules"]
    maze = ep[ep["task"] == b"maze"]
    assert len(maze) == dict(SMOKE_SEQUENCE)["maze"]
    assert set(maze["ls"]) == {LS_PLANNING.encode()} and set(maze["dof"]) == {b"H0"}
    (pid,) = set(maze["module"])
    (p,) = mods[mods["id"] == pid]
    assert (s(p["task"]), s(p["u_space"]), s(p["x_space"])) == ("maze", "H0", "maze")
    st = smoke["fusion"].states["maze"]
    assert [b.id for b in st.pool] == [pid] and isinstance(st.pool[0].policy, DynaModule)
    assert st.pool[0].policy.actions == PRIMITIVES
    assert st.pool[0].policy.dyna.n_episodes == len(maze)
    # no motor-level module was ever proposed for the maze
    sel = smoke["selection"]
    assert set(sel["ls"][sel["task"] == b"maze"]) == {LS_PLANNING.encode()}


def test_maze_actions_run_primitive_sub_episodes_that_learn(smoke: dict[str, Any]) -> None:
    """Every high-level action runs one sub-episode of a primitive (§6.5, A11): its n_T grows
    beyond its own stage, its modules learn and are re-selected every N_LSBh sub-episodes."""
    ep, sel, fusion = smoke["episodes"], smoke["selection"], smoke["fusion"]
    maze = ep[ep["task"] == b"maze"]
    stage = dict(SMOKE_SEQUENCE)
    extra = {name: fusion.states[name].n_t - stage[name] for name in PRIMITIVES}
    assert all(v >= 0 for v in extra.values())
    assert sum(extra.values()) == maze["actions"].sum() > 0
    for name in PRIMITIVES:
        st = fusion.states[name]
        assert sum(b.policy.learner.n_episodes for b in st.pool) == st.n_t  # each one learned
    # sub-episode selections: primitive tasks, during the maze stage, never with candidates
    in_maze = sel[sel["episode"] >= maze["episode"][0]]
    sub = in_maze[in_maze["task"] != b"maze"]
    assert len(sub) > 0 and set(s(t) for t in sub["task"]) <= set(PRIMITIVES)
    assert np.all(sub["module"] >= 0)
    mods = smoke["modules"]
    assert np.all(mods["created"][mods["task"] != b"maze"] < maze["episode"][0])


# ------------------------------------------------------------------ state-dict round trip


def run_episodes(f: Fusion, sim: Simulator, rng: np.random.Generator, n: int) -> list[tuple]:
    out = []
    for _ in range(n):
        res, row = f.episode(sim, rng)
        out.append((row["module"], row["ls"], row["dof"], res.ret, res.R, res.duration,
                    res.actions, res.steps))
    return out


def test_state_dict_round_trip_continues_identically() -> None:
    config = preset("smoke", task="crawl", seed=0)
    rng = np.random.default_rng(config.seed)
    a = runner.make_agent(config)
    sim_a = Simulator(config.physics.sim_config())
    k = 3  # mid-way between two selections (n_lsbh = 2): the restored B_cur runs next
    run_episodes(a, sim_a, rng, k)
    state = {key: np.array(v, copy=True) for key, v in a.state_dict().items()}
    rng_b = np.random.default_rng()
    rng_b.bit_generator.state = rng.bit_generator.state
    b = runner.make_agent(config)
    b.load_state_dict(state)
    assert b.states["crawl"].n_t == k and b.episode_index == k
    for ma, mb in zip(a.states["crawl"].pool, b.states["crawl"].pool, strict=True):
        assert (mb.id, mb.task, mb.ls, mb.src, mb.u_space, mb.x_space, mb.created, mb.tau0) == \
            (ma.id, ma.task, ma.ls, ma.src, ma.u_space, ma.x_space, ma.created, ma.tau0)
        assert mb.stats == ma.stats and mb.stats is not ma.stats
        assert mb.policy.learner.config == ma.policy.learner.config  # τ0 0.1 for transfers
        assert mb.policy.learner.n_episodes == ma.policy.learner.n_episodes
    assert b.states["crawl"].current.id == a.states["crawl"].current.id
    assert {m.ls for m in a.states["crawl"].pool} == {LS_SCRATCH, LS_ACCEL}  # seed 0
    sim_b = Simulator(config.physics.sim_config())
    n = config.episodes - k
    after_a = run_episodes(a, sim_a, rng, n)
    after_b = run_episodes(b, sim_b, rng_b, n)
    assert after_b == after_a
    assert rng_b.bit_generator.state == rng.bit_generator.state
    pool_a, pool_b = a.states["crawl"].pool, b.states["crawl"].pool
    assert [(m.id, m.ls, m.src, m.u_space) for m in pool_b] == \
        [(m.id, m.ls, m.src, m.u_space) for m in pool_a]
    for ma, mb in zip(pool_a, pool_b, strict=True):
        assert mb.stats == ma.stats
        sa, sb = ma.policy.state_dict(), mb.policy.state_dict()
        assert sorted(sb) == sorted(sa)
        for key in sa:
            np.testing.assert_array_equal(sb[key], sa[key], err_msg=key)
