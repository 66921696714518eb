"""The Gymnasium environments (tasks/envs.py) on the real engine: the checker, the ids, the
spaces, and the same return as lsf's own task and simulator code for the same PD targets."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lsf.envs  # noqa: F401  (registers the ids)
from robot.dof import dof_config
from robot.model import BASE, HEAD
from robot.sim import SimConfig, Simulator
from tasks import TaskConfig, make_task
from tasks.envs import ENV_IDS, HumanoidTaskEnv

ROOT = Path(__file__).resolve().parents[1]
SHORT = TaskConfig(max_time=0.25)  # 50 steps: the checker's episodes stay short


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
@pytest.mark.parametrize("dof", [3, 16])
def test_check_env_passes(env_id: str, dof: int) -> None:
    env = gym.make(env_id, dof=dof, step_function="quick", task_config=SHORT).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure, but the advice to
        # normalise the action box: its bounds are the joint limits by design (docs/usage.md's
        # example rescales it with gymnasium.wrappers.RescaleAction)
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        # and the unbounded observation box (as Gymnasium's MuJoCo environments: no bound holds
        # for the base height or velocities)
        warnings.filterwarnings("ignore", message=".*observation space m(in|ax)imum value")
        check_env(env, skip_render_check=True)
    assert env.action_space.shape == (dof,)
    assert env.observation_space.shape == (11 + 2 * dof,)


def test_spaces_are_the_joint_limits_of_the_state_joints() -> None:
    env = HumanoidTaskEnv("crawl", dof=5)
    d = dof_config(5)
    joints = env.sim.model.joints
    for k, j in enumerate(d.state_joints[:4]):  # shoulder pitch, elbow, hip pitch, knee
        assert env.action_space.low[k] == np.float32(joints[j].lo)
        assert env.action_space.high[k] == np.float32(joints[j].hi)
    assert joints[d.state_joints[4]].lo is None  # the ankle pitch: no stops, so ±π
    assert env.action_space.low[4] == np.float32(-np.pi)
    ankles = HumanoidTaskEnv("crawl", dof=16).action_space
    assert ankles.low[9] == np.float32(-np.pi) and ankles.high[9] == np.float32(np.pi)  # joint 10


def test_bad_keywords_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="dof=8 is not a DoF configuration"):
        HumanoidTaskEnv(dof=8)
    with pytest.raises(ValueError, match="step_function='fast' is unknown"):
        HumanoidTaskEnv(step_function="fast")
    with pytest.raises(ValueError, match="task='maze' is unknown"):
        HumanoidTaskEnv(task="maze")
    env = HumanoidTaskEnv(dof=3)
    env.reset()
    with pytest.raises(ValueError, match=r"\(3,\) expected"):
        env.step(np.zeros(5))


def _targets(dof: int, n: int, seed: int) -> np.ndarray:
    """A smooth sequence of n PD targets (float32, in the action box): a cubic reference (as
    DCOB's) between random waypoints every 40 steps (0.2 s), as lsf's actions move."""
    env = HumanoidTaskEnv("crawl", dof=dof)
    space = env.action_space
    space.seed(seed)
    q0 = dof_config(dof).from_full(_start_state())[dof_config(dof).cp]
    out = []
    while len(out) < n:
        q_trg = space.sample().astype(np.float64)
        out += [q_trg + (q0 - q_trg) * (1 - k / 40) ** 3 for k in range(40)]
        q0 = q_trg
    return np.asarray(out[:n], dtype=np.float32)


def _start_state() -> np.ndarray:
    sim = Simulator()
    sim.reset("lying")
    return sim.full_state()


def _lsf_returns(task_name: str, dof: int, targets: np.ndarray, step_function: str,
                 config: TaskConfig) -> tuple[list[float], list[np.ndarray], int]:
    """lsf's own code: the task on the simulator, one action per target held for 25 physics
    steps, Task.done at every action boundary; per-action rewards, states, actions run."""
    sim = Simulator(SimConfig(step_function=step_function))
    task = make_task(task_name, config)
    c = dof_config(dof)
    task.start(sim)
    rewards, states = [], []
    for u in targets:
        task.begin_action(sim)
        sim.step_control(c.C_U @ u.astype(np.float64), sim.model.steps_per_control, task.on_step)
        rewards.append(task.end_action(sim))
        states.append(c.from_full(sim.full_state()))
        if task.done(sim)[0]:
            break
    return rewards, states, len(rewards)


@pytest.mark.parametrize(("env_id", "dof"), [("lsf/HumanoidCrawl-v0", 3),
                                             ("lsf/HumanoidTurnLeft-v0", 16),
                                             ("lsf/HumanoidTurnRight-v0", 5)])
def test_same_return_as_lsfs_task_and_simulator(env_id: str, dof: int) -> None:
    n = 200  # 1 s
    config = TaskConfig(max_time=n * 0.005)
    targets = _targets(dof, n, seed=dof)
    env = gym.make(env_id, dof=dof, step_function="quick", task_config=config)
    obs, _ = env.reset(seed=0)
    rewards, penalties, task_rewards, states = [], [], [], []
    for k, u in enumerate(targets):
        obs, r, terminated, truncated, info = env.step(u)
        rewards.append(r)
        penalties.append(info["fall_penalty"])
        task_rewards.append(info["task_reward"])
        assert r == info["task_reward"] + info["fall_penalty"]
        states.append(obs)
        assert truncated == (k == n - 1) and not terminated
    # lsf's side: the same task without its per-action fall penalties ("fall penalty aside")
    no_fall = TaskConfig(max_time=config.max_time, fall_penalty=0.0, head_penalty=0.0)
    ref, ref_states, _ = _lsf_returns(ENV_IDS[env_id], dof, targets, "quick", no_fall)
    assert len(ref) >= n
    assert task_rewards == ref[:n]  # per step, bit for bit
    assert sum(task_rewards) == sum(ref[:n])
    assert sum(rewards) == pytest.approx(sum(ref[:n]) + sum(penalties), abs=1e-12)
    np.testing.assert_array_equal(np.asarray(states), np.asarray(ref_states[:n]))
    assert abs(sum(rewards)) > 1e-3  # the robot moved


@pytest.mark.parametrize(("task_name", "dof"), [("crawl", 3), ("turn-left", 4),
                                              ("turn-right", 16)])
def test_dcob_actions_through_lsfs_executor_and_through_the_env(task_name: str,
                                                                dof: int) -> None:
    """Under the default dWorldStep: real DCOB actions (g, q_trg), some abbreviated, run by
    lsf.executor.execute on lsf's task and simulator, and the same actions as the env's steps
    (each control step's reference, lsf.executor.references, as the action). Every action lasts
    as many steps and ends in the same state, bit for bit; its reward sum is the executor's but
    for the rounding of the sum: the executor adds the action's physics-step rewards in one
    sum, the env in one sum per 5 ms step (fall penalties aside: their rules differ by design,
    module docstring)."""
    from lsf.executor import action_duration, execute, references

    config = TaskConfig(fall_penalty=0.0, head_penalty=0.0)
    c = dof_config(dof)
    sim = Simulator()  # SimConfig's default: dWorldStep
    task = make_task(task_name, config)
    task.start(sim)
    env = HumanoidTaskEnv(task_name, dof=dof, task_config=config)
    assert env.sim.config.step_function == sim.config.step_function == "step"
    env.reset(seed=0)
    rng = np.random.default_rng(dof)
    low, high = env.action_space.low.astype(float), env.action_space.high.astype(float)
    for k in range(4):
        q0 = c.from_full(sim.full_state())[c.cp]
        q_trg, g = rng.uniform(low, high), rng.uniform(0.1, 0.3)
        d_n = 0.5 * float(np.linalg.norm(q_trg - q0)) if k % 2 else None
        res = execute(sim, c, task, g, q_trg, q0, d_n=d_n)
        state = c.from_full(sim.full_state())
        rows = references(q0, q_trg, action_duration(g, q_trg, q0), res.steps,
                          sim.model.control_step)
        rewards = []
        for u in rows:
            obs, _, terminated, truncated, info = env.step(u)
            rewards.append(info["task_reward"])
            assert not (terminated or truncated)
        assert obs.tobytes() == state.tobytes(), k  # the same end state, bit for bit
        assert env.sim.physics_steps == sim.physics_steps
        assert sum(rewards) == pytest.approx(res.reward, rel=1e-12, abs=1e-13), k
    assert abs(task.sum_r) > 1e-3  # the robot moved


def test_fall_penalty_once_per_contact_onset() -> None:
    """With 5 ms steps the lsf rule (once per action) would charge every step of contact; the
    env charges a link's penalty in the step its filtered contact starts, and at no other."""
    env = HumanoidTaskEnv("crawl", dof=16, step_function="quick", task_config=TaskConfig())
    env.reset(seed=0)
    space = env.action_space
    space.seed(16)
    onsets = {BASE: 0, HEAD: 0}
    penalties = []
    touching = None
    for k in range(600):
        if k % 40 == 0:
            u = space.sample()
        _, _, terminated, truncated, info = env.step(u)
        now = env.sim.ground_contacts()
        if touching is not None:
            for link in onsets:
                onsets[link] += bool(now[link] and not touching[link])
        touching = now
        penalties.append(info["fall_penalty"])
        if terminated or truncated:
            break
    head_charges = sum(1 for p in penalties if p in (-0.1, -4.1))
    base_charges = sum(1 for p in penalties if p in (-4.0, -4.1))
    assert head_charges >= 1  # the head leaves the floor and touches it again
    # at least one charge per onset seen at step ends (brief touches inside a step add more)
    assert head_charges >= onsets[HEAD] and base_charges >= onsets[BASE]
    assert set(penalties) <= {0.0, -0.1, -4.0, -4.1}
    assert sum(p != 0.0 for p in penalties) < len(penalties) / 10  # not every step


def test_lying_start_contact_is_not_an_onset() -> None:
    env = HumanoidTaskEnv("crawl", dof=3)
    env.reset(seed=0)
    hold = env.dof.from_full(env.sim.full_state())[env.dof.cp].astype(np.float32)
    _, _, _, _, info = env.step(hold)
    assert env.sim.ground_contacts()[HEAD]  # the head rests on the floor ...
    assert info["fall_penalty"] == 0.0  # ... from the start: no penalty


def test_reset_is_deterministic_and_truncates_at_20_s() -> None:
    env = HumanoidTaskEnv("turn-left", dof=4, step_function="quick")
    assert env.max_steps == 4000
    a = np.zeros(4, dtype=np.float32)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=3)
        traj = [obs] + [env.step(a)[0] for _ in range(20)]
        runs.append(np.asarray(traj))
    np.testing.assert_array_equal(runs[0], runs[1])
    faithful = HumanoidTaskEnv("turn-left", dof=4, step_function="step")
    obs, _ = faithful.reset(seed=3)
    other = np.asarray([obs] + [faithful.step(a)[0] for _ in range(20)])
    np.testing.assert_array_equal(other[0], runs[0][0])  # the same start ...
    assert not np.array_equal(other, runs[0])  # ... dWorldStep and QuickStep part ways


def test_terminated_when_the_return_falls_below_minus_40() -> None:
    env = HumanoidTaskEnv("crawl", dof=3, step_function="quick",
                          task_config=TaskConfig(min_return=-5.0))
    env.reset(seed=0)
    space = env.action_space
    space.seed(1)
    total = 0.0
    for k in range(600):
        if k % 40 == 0:
            u = space.sample()  # flailing, held 0.2 s: the robot rolls backwards
        _, r, terminated, truncated, info = env.step(u)
        total += r
        if terminated:
            break
    assert terminated and not truncated
    assert info["return"] == pytest.approx(total) and total < -5.0
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(space.sample())


def test_done_when_one_liner_runs_in_the_venv() -> None:
    """A fresh interpreter of the venv: `import lsf.envs` registers the id, `gym.make` gives the
    crawl on 5 DoF, and its first step's reward is the one lsf's own task and simulator give
    for that PD target (lsf's code in this process, the lying start: no fall penalty yet)."""
    code = ("import gymnasium as gym, lsf.envs; e = gym.make('lsf/HumanoidCrawl-v0', dof=5); "
            "e.reset(seed=0); e.action_space.seed(4); u = e.action_space.sample(); "
            "print(e.unwrapped.task_name, e.unwrapped.dof.d, e.unwrapped.sim.config.step_function);"
            " print(repr(e.step(u)[1])); print(u.tobytes().hex())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120, check=True)
    names, reward, u_hex = out.stdout.split("\n")[:3]
    assert names.split() == ["crawl", "5", "step"]  # the ids' defaults: 5 DoF asked, dWorldStep
    u = np.frombuffer(bytes.fromhex(u_hex), dtype=np.float32)
    config = TaskConfig(fall_penalty=0.0, head_penalty=0.0)
    want, _, _ = _lsf_returns("crawl", 5, u[None, :], "step", config)
    assert float(reward) == want[0] and want[0] != 0.0
