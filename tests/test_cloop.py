"""The compiled physics loop (robot/cloop.c) against the Python loop, its reference: the same
trajectories, contacts, touch masks, torques and rewards bit for bit, on the real ODE engine."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings

import numpy as np
import pytest

from experiments.bench import sim as bs
from experiments.config import preset
from experiments.run.runner import make_agent
from robot import cloop
from robot.model import HUMANOID
from robot.sim import SimConfig, SimulationDiverged, Simulator
from tasks.base import TaskConfig

STEP_FUNCTIONS = ("step", "quick")


@pytest.fixture(scope="module")
def lib() -> object:
    lib = cloop.library()
    assert lib is not None, "robot/cloop.c did not build or load (gcc and libode-dev?)"
    return lib


def _finish(sim: Simulator) -> tuple:
    """Everything a run leaves: body states, contact count, filtered contacts, last torques."""
    return (bs.body_state(sim), sim.contact_points, sim.touched_since_mark().tolist(),
            sim.contact_level.tolist(), sim.last_torques().tolist(), sim.time, sim.physics_steps)


def test_cpython_hypot_is_matched_bit_for_bit(lib: object) -> None:
    rng = np.random.default_rng(0)
    n = 100_000
    scale = 10.0 ** rng.integers(-10, 4, n)
    xs = (rng.normal(size=n) * scale).tolist() + [0.0, -0.0, 5e-324, 1e-310, 1e308, 3.0]
    ys = (rng.normal(size=n) * scale).tolist() + [0.0, 2.0, 1e-310, 3e-310, 1e308, 4.0]
    f = lib.lsf_py_hypot
    assert [f(x, y, cloop.HYPOT_311) for x, y in zip(xs, ys, strict=True)] == [
        math.hypot(x, y) for x, y in zip(xs, ys, strict=True)
    ]
    assert f(math.inf, math.nan, cloop.HYPOT_311) == math.inf
    assert math.isnan(f(math.nan, 1.0, cloop.HYPOT_311))


def test_hinges_are_found_in_joint_order(lib: object) -> None:
    sim = Simulator(SimConfig(loop="c"))
    sim.reset("lying")
    assert sim.loop == "c"
    assert np.array_equal(sim._compiled.loop.angles(), sim.joint_angles())


@pytest.mark.parametrize("step_function", STEP_FUNCTIONS)
@pytest.mark.parametrize("scenario", bs.SCENARIOS)
def test_bench_scenarios_are_bit_identical(lib: object, scenario: str, step_function: str) -> None:
    targets = bs.scenario_targets(scenario, 60, seed=3)
    out = {}
    for loop in ("python", "c"):
        sim = Simulator(SimConfig(step_function=step_function, loop=loop))
        sim.reset("lying")
        assert sim.loop == loop
        masks = []
        for k, row in enumerate(targets):
            sim.step_control(row, HUMANOID.steps_per_control)
            if k % 7 == 0:  # the filtered touch flags along the way, not only at the end
                masks.append(sim.touched_since_mark().tolist())
                sim.mark_contacts()
        out[loop] = (_finish(sim), masks)
    assert out["python"] == out["c"]
    assert out["c"][0][1] > 0  # contacts happened


def _episode(loop: str, task: str, step_function: str, max_time: float) -> tuple:
    cfg = preset("paper", task=task, ls="scratch", dof=3, episodes=1,
                 tasks=TaskConfig(max_time=max_time))
    cfg = dataclasses.replace(
        cfg, physics=dataclasses.replace(cfg.physics, step_function=step_function))
    agent = make_agent(cfg)
    sim = Simulator(cfg.physics.sim_config(loop=loop))
    res, row = agent.episode(sim, np.random.default_rng(0))
    assert sim.loop == loop
    state = {k: v.tobytes() for k, v in agent.state_dict().items()}
    return res, row, state, _finish(sim)


@pytest.mark.parametrize("step_function", STEP_FUNCTIONS)
def test_a_real_crawl_episode_is_bit_identical(lib: object, step_function: str) -> None:
    """A whole paper-length crawl episode (20 s) of a learning WF-DCOB module: rewards, the
    learner's arrays after its updates, the final state."""
    py = _episode("python", "crawl", step_function, 20.0)
    c = _episode("c", "crawl", step_function, 20.0)
    assert py[0] == c[0] and py[0].steps > 20_000  # 4 s or more (it may fall below -40)
    assert py[1:] == c[1:]


@pytest.mark.parametrize("task", ["turn-left", "turn-right"])
def test_turn_episodes_are_bit_identical(lib: object, task: str) -> None:
    py, c = _episode("python", task, "step", 1.0), _episode("c", task, "step", 1.0)
    assert py == c and py[0].ret != 0.0


def test_one_call_for_an_action_is_the_control_steps_one_by_one(lib: object) -> None:
    """Simulator.step_controls (one compiled call per action, lsf.executor) gives what
    step_control row by row gives on either loop: state, reward sum, touch flags."""
    from tasks.crawl import Crawl

    targets = bs.scenario_targets("crawling", 40, seed=2)
    out = {}
    for loop, batched in (("python", False), ("c", False), ("c", True)):
        sim = Simulator(SimConfig(loop=loop))
        task = Crawl()
        task.start(sim)
        touched = []
        for rows in (targets[:13], targets[13:14], targets[14:]):
            task.begin_action(sim)
            if batched:
                sim.step_controls(rows, HUMANOID.steps_per_control, task.on_step)
            else:
                for row in rows:
                    sim.step_control(row, HUMANOID.steps_per_control, task.on_step)
            touched.append(sim.touched_since_mark().tolist())
            task.end_action(sim)
        out[loop, batched] = (_finish(sim), task.sum_r, touched, sim.physics_steps)
    assert out["python", False] == out["c", False] == out["c", True]
    assert out["c", True][1] != 0.0


def test_cr_reward_is_bit_identical(lib: object) -> None:
    from tasks.crawl import Crawl

    sums = {}
    targets = bs.scenario_targets("crawling", 40, seed=1)
    for loop in ("python", "c"):
        sim = Simulator(SimConfig(loop=loop))
        task = Crawl(config=TaskConfig(crawl_reward="cr"))
        task.start(sim)
        for row in targets:
            sim.step_control(row, HUMANOID.steps_per_control, task.on_step)
        sums[loop] = task._acc[0]
    assert sums["python"] == sums["c"] != 0.0


def test_a_plain_callable_runs_every_physics_step(lib: object) -> None:
    """Any other per-step callable still runs after every step (one compiled step at a time)."""
    out = {}
    for loop in ("python", "c"):
        sim = Simulator(SimConfig(loop=loop))
        sim.reset("lying")
        heights: list[float] = []
        sim.step_control(HUMANOID.pose("lying").q, 30,
                         lambda s=sim, h=heights: h.append(s.bodies[0].getPosition()[2]))
        out[loop] = (heights, _finish(sim))
    assert out["python"] == out["c"] and len(out["c"][0]) == 30


def test_profile_slots_add_up_to_the_loop(lib: object) -> None:
    sim = Simulator(SimConfig(loop="c"))
    sim.reset("lying")
    sim.profile = np.zeros(len(cloop.PROFILE_SLOTS))
    t0 = time.thread_time()
    sim.step_control(HUMANOID.pose("lying").q, 500)
    cpu = time.thread_time() - t0
    assert np.all(sim.profile > 0) and sim.profile.sum() <= cpu
    step = cloop.PROFILE_SLOTS.index("world_step")
    assert sim.profile[step] > 0.5 * sim.profile.sum()  # dWorldStep dominates
    sim.profile[:], sim.profile_all = 0.0, False  # the world step only
    sim.step_control(HUMANOID.pose("lying").q, 100)
    assert sim.profile[step] > 0 and np.count_nonzero(sim.profile) == 1


def test_divergence_raises_the_same_error_on_both_loops(lib: object) -> None:
    messages = []
    for loop in ("python", "c"):
        sim = Simulator(SimConfig(max_joint_rate=1e-3, loop=loop))
        sim.reset("standing")
        target = np.array(HUMANOID.pose("standing").q)
        target[0] = 0.3
        try:
            sim.step_control(target, 100)
        except SimulationDiverged as e:  # (no pytest.raises ... as: a cycle; conftest)
            messages.append(str(e))
    assert len(messages) == 2 and messages[0] == messages[1] and "joint rate" in messages[0]


def test_wrong_target_length_is_refused(lib: object) -> None:
    sim = Simulator(SimConfig(loop="c"))
    sim.reset("lying")
    with pytest.raises(ValueError, match="17"):
        sim.step_control([0.0] * 5, 3)


def test_unknown_loop_is_refused() -> None:
    with pytest.raises(ValueError, match="loop='fortran' is unknown"):
        SimConfig(loop="fortran")


def test_without_the_library_the_python_loop_runs_with_one_warning(
    monkeypatch: pytest.MonkeyPatch, tmp_path: object,
) -> None:
    def broken(*_: object, **__: object) -> None:
        raise cloop.CLoopError("cannot compile cloop.c (is libode-dev installed?): test")

    monkeypatch.setattr(cloop, "build", broken)
    monkeypatch.setattr(cloop, "_CACHE", {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sim = Simulator(SimConfig(loop="c"))
        sim.reset("lying")
        sim.reset("lying")
    assert sim.loop == "python"
    assert len(caught) == 1 and "using the Python loop" in str(caught[0].message)
    sim.step_control(HUMANOID.pose("lying").q, 5)


def test_build_compiles_a_fresh_library(tmp_path: object) -> None:
    from pathlib import Path

    out = cloop.build(Path(str(tmp_path)) / "libcloop.so", force=True)
    lib = cloop.load(out)
    assert lib.lsf_py_hypot(3.0, 4.0, cloop.HYPOT_311) == 5.0


def test_contact_filter_matches_scipy_lfilter_bit_for_bit(lib: object) -> None:
    from scipy import signal

    from robot.contact import CONTACT_THRESHOLD, filter_coefficients

    sim = Simulator(SimConfig(loop="c"))
    sim.reset("lying")
    loop = sim._compiled.loop
    b, a = filter_coefficients(HUMANOID.time_step)
    rng = np.random.default_rng(5)
    n_links = len(HUMANOID.links)
    zi = rng.uniform(-1, 2, size=(2, n_links))
    for n in (1, 7, 3000):
        # runs of contact and no contact, as a robot gives, plus random flips
        masks = np.cumsum(rng.random((n, n_links)) < 0.01, axis=0) % 2
        masks ^= (rng.random((n, n_links)) < 0.05).astype(masks.dtype)
        packed = (masks.astype(np.int64) << np.arange(n_links)).sum(axis=1)
        y, zf = signal.lfilter(b, a, masks.astype(float), axis=0, zi=zi)
        touched = np.zeros(n_links, dtype=bool)
        z = zi.copy()
        level = loop.contact_filter(b / a[0], a / a[0], packed, z, CONTACT_THRESHOLD,
                                    np.zeros(n_links), touched)
        assert np.array_equal(level, y[-1]) and np.array_equal(z, zf)
        assert np.array_equal(touched, (y > CONTACT_THRESHOLD).any(axis=0))
        zi = zf


def test_walls_are_bit_identical(lib: object) -> None:
    """Robot-wall contacts (the maze) go through the same near callback on both loops."""
    wall = ((0.0, 0.12, 0.1, 0.6, 0.02, 0.2, 0.0),)  # a box right beside the lying robot
    targets = bs.scenario_targets("flailing", 80, seed=2)
    out = {}
    for loop in ("python", "c"):
        sim = Simulator(SimConfig(loop=loop))
        sim.reset("lying", walls=wall)
        for row in targets:
            sim.step_control(row, HUMANOID.steps_per_control)
        out[loop] = _finish(sim)
    free = Simulator(SimConfig(loop="c"))
    free.reset("lying")
    for row in targets:
        free.step_control(row, HUMANOID.steps_per_control)
    assert out["python"] == out["c"]
    assert out["c"][0] != bs.body_state(free)  # the wall changed the motion
