"""The DCOB action executor and the primitive tasks on the real robot (no mocks of ODE)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from lsf.executor import (
    abbreviated_end,
    action_duration,
    execute,
    n_control_steps,
    reference,
    references,
)
from robot.dof import dof_config
from robot.model import BASE, HEAD, HUMANOID, Pose
from robot.sim import Simulator
from tasks import make_task
from tasks.base import TaskConfig
from tasks.maze import Maze, maze_state


def test_duration_is_g_times_max_norm_of_the_joint_change() -> None:
    q0 = np.array([0.0, 1.0, -0.5])
    q_trg = np.array([0.3, 0.2, -0.5])
    assert action_duration(0.2, q_trg, q0) == pytest.approx(0.2 * 0.8)


def test_cubic_reference_starts_at_q0_ends_at_target_with_zero_velocity() -> None:
    q0, q_trg, t_total = np.array([0.0, 1.0]), np.array([1.0, -1.0]), 0.4
    np.testing.assert_allclose(reference(q0, q_trg, t_total, 0.0), q0)
    np.testing.assert_allclose(reference(q0, q_trg, t_total, t_total), q_trg)
    h = 1e-6
    v_end = (reference(q0, q_trg, t_total, t_total) - reference(q0, q_trg, t_total,
                                                               t_total - h)) / h
    np.testing.assert_allclose(v_end, 0.0, atol=1e-4)
    v0 = (reference(q0, q_trg, t_total, h) - reference(q0, q_trg, t_total, 0.0)) / h
    np.testing.assert_allclose(v0, 3 * (q_trg - q0) / t_total, rtol=1e-4)  # 3Δ/T


def test_an_actions_references_are_the_reference_at_each_control_step_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    dt = HUMANOID.control_step
    for _ in range(200):
        q0, q_trg = rng.uniform(-2, 2, 7), rng.uniform(-2, 2, 7)
        t_total = action_duration(rng.uniform(0.05, 0.3), q_trg, q0)
        n = n_control_steps(t_total, t_total, dt) + 2  # and past T (s clipped at 0)
        rows = references(q0, q_trg, t_total, n, dt)
        assert rows.shape == (n, 7)
        for k in range(n):
            assert rows[k].tobytes() == reference(q0, q_trg, t_total, k * dt).tobytes()
    same = references(q0, q0, 0.0, 1, dt)  # no motion: T = 0, one control step at q0
    assert same.tobytes() == np.asarray(q0)[None, :].tobytes()


def _record_targets(sim: Simulator) -> list[np.ndarray]:
    """The PD targets of every action ``sim.step_controls`` runs from now on, in order (the
    real call goes on: the robot moves as without the record)."""
    sent: list[np.ndarray] = []
    real = sim.step_controls

    def record(targets: np.ndarray, *rest: Any) -> None:
        sent.append(np.array(targets, copy=True))
        real(targets, *rest)

    sim.step_controls = record  # type: ignore[method-assign]
    return sent


def test_the_executors_pd_targets_are_c_u_times_each_reference_bit_for_bit() -> None:
    """lsf.executor.execute sends, at control step k of an action, C_U @ reference(q0, q_trg, T,
    k dt), computed here row by row (one gemv per row), zero signs included: real actions of
    every DoF configuration on the real robot, some joints not moving and some targets 0.0 or
    -0.0. The targets are read where the executor hands them to the simulator."""
    from robot.dof import DOF_CONFIGS

    rng = np.random.default_rng(6)
    task = make_task("crawl")
    for d in DOF_CONFIGS:
        dof = dof_config(d)
        sim = Simulator()
        task.start(sim)
        sent = _record_targets(sim)
        for _ in range(3):
            q0 = dof.from_full(sim.full_state())[dof.cp]
            q_trg = q0 + rng.uniform(-0.5, 0.5, d)
            q_trg[rng.random(d) < 0.3] = 0.0
            q_trg[rng.random(d) < 0.2] = -0.0
            still = rng.random(d) < 0.3
            q_trg[still] = q0[still]  # joints that do not move: q_ref = q_trg exactly
            g = rng.uniform(0.05, 0.15)
            res = execute(sim, dof, task, g, q_trg, q0)
            t_total = action_duration(g, q_trg, q0)
            want = np.array([dof.C_U @ reference(q0, q_trg, t_total, k * HUMANOID.control_step)
                             for k in range(res.steps)])
            assert sent[-1].shape == (res.steps, 17)
            assert sent[-1].tobytes() == want.tobytes(), d
        assert len(sent) == 3


def test_control_steps_ceil_unabbreviated_and_cut_by_abbreviation() -> None:
    dt = 0.005
    assert n_control_steps(0.1, 0.1, dt) == 20
    assert n_control_steps(0.1012, 0.1012, dt) == 21
    assert n_control_steps(0.001, 0.001, dt) == 1  # T < dt/2: one step
    # abbreviated: the first n >= 1 with T_end - n dt < dt
    t_end = abbreviated_end(0.1, d_n=0.5, d=1.0)
    assert t_end == pytest.approx(0.05)
    n = n_control_steps(0.1, t_end, dt)
    assert t_end - n * dt < dt <= t_end - (n - 1) * dt
    assert abbreviated_end(0.1, d_n=2.0, d=1.0) == 0.1  # d_n >= d: no abbreviation


def test_an_action_runs_its_steps_and_returns_the_summed_reward() -> None:
    sim = Simulator()
    task = make_task("crawl")
    task.start(sim)
    dof = dof_config(3)
    q0 = dof.from_full(sim.full_state())[dof.cp]
    q_trg = q0 + np.array([-0.4, 0.3, -0.3])
    res = execute(sim, dof, task, 0.2, q_trg, q0)
    n = n_control_steps(action_duration(0.2, q_trg, q0), math.inf, 0.005)
    assert res.steps == n
    assert sim.physics_steps == n * HUMANOID.steps_per_control
    assert res.duration == pytest.approx(n * 0.005)
    assert task.sum_r == pytest.approx(res.reward)
    # the PD targets went through C_U: the coupled joints move together
    q = sim.joint_angles()
    assert q[1] == pytest.approx(q[4], abs=0.05) and q[8] == pytest.approx(q[13], abs=0.05)


def test_crawl_reward_is_positive_moving_forward_and_negative_backward() -> None:
    lying = HUMANOID.pose("lying")
    in_air = Pose("in air", (0.0, 0.0, 1.0), lying.base_quat, lying.q)  # no contact, no friction
    for sign in (1.0, -1.0):
        sim = Simulator()
        task = make_task("crawl")
        sim.reset(in_air)
        task.attach(sim)
        task.begin_action(sim)
        r = sim.bodies[BASE].getRotation()
        heading = (r[2], r[5], 0.0)  # the floor projection of the torso's z axis
        for body in sim.bodies:
            body.setLinearVel(tuple(sign * 0.1 * h for h in heading))
        sim.step_control(lying.q, 10, task.on_step)
        total = task._acc[0]
        assert total * sign > 0
        # r = 0.01 (v · heading) per physics step, not × dt (docs/humanoid-model.md §5.1)
        expected = 10 * 0.01 * 0.1 * (heading[0] ** 2 + heading[1] ** 2)
        assert abs(total) == pytest.approx(expected, rel=0.05)


@pytest.mark.parametrize("name, sign", [("turn-left", 1.0), ("turn-right", -1.0)])
def test_turn_reward_follows_the_yaw_rate(name: str, sign: float) -> None:
    sim = Simulator()
    task = make_task(name)
    task.start(sim)
    task.begin_action(sim)
    for _ in range(10):
        sim.bodies[BASE].setAngularVel((0.0, 0.0, 1.0))
        sim.step_control(HUMANOID.pose("lying").q, 1, task.on_step)
    assert task._acc[0] * sign > 0


def test_fall_penalty_fires_once_per_action_when_the_torso_touches() -> None:
    sim = Simulator()
    task = make_task("crawl")
    task.start(sim)
    q = HUMANOID.pose("lying").q
    task.begin_action(sim)
    sim.step_control(q, 250)
    r_rest = task.end_action(sim)
    touched = sim.touched_since_mark()
    assert not touched[BASE] and touched[HEAD]  # lying: the head rests on the floor
    assert r_rest == pytest.approx(-0.1, abs=0.01)  # the head penalty only, once
    # the lying pose 1 cm lower: the torso is pressed into the floor (and thrown up): a fall
    lying = HUMANOID.pose("lying")
    low = Pose("low", (0.0, 0.0, lying.base_pos[2] - 0.0098), lying.base_quat, lying.q)
    sim.reset(low)
    task.attach(sim)
    task.begin_action(sim)
    sim.step_control(q, 250)
    assert sim.touched_since_mark()[BASE]
    r_fall = task.end_action(sim)
    assert r_fall == pytest.approx(-4.1, abs=0.05)  # −4 torso and −0.1 head, once each


def test_episode_ends_after_max_time_or_below_min_return() -> None:
    sim = Simulator()
    task = make_task("crawl", TaskConfig(max_time=0.1))
    task.start(sim)
    assert task.done(sim) == (False, False)
    sim.step_control(HUMANOID.pose("lying").q, 600)  # 0.12 s
    assert task.done(sim) == (True, False)
    task2 = make_task("turn-left")
    task2.start(sim)
    task2.sum_r = -40.5
    assert task2.done(sim) == (True, False)


def test_maze_starts_lying_at_its_start_heading_and_ends_at_the_goal() -> None:
    sim = Simulator()
    maze = Maze()
    maze.start(sim)
    x, y, c, s = maze_state(sim)
    assert (x, y) == pytest.approx((-0.5, 0.5), abs=1e-6)
    assert math.atan2(s, c) == pytest.approx(-0.5 * math.pi, abs=1e-6)
    assert maze.done(sim) == (False, False)
    for body in sim.bodies:  # carry the robot to the goal
        p = body.getPosition()
        body.setPosition((p[0] + 1.0, p[1], p[2]))
    assert maze.at_goal(sim)
    assert maze.goal_reward(sim) == 10.0
    assert maze.done(sim) == (True, True)


def test_maze_walls_stop_the_robot() -> None:
    sim = Simulator()
    maze = Maze()
    maze.start(sim)
    before = sim.contact_points
    for _ in range(200):  # throw the robot at the outer wall x = -1
        for body in sim.bodies:
            body.setLinearVel((-1.0, 0.0, 0.0))
        sim.step_control(HUMANOID.pose("lying").q, 5)
    assert sim.contact_points > before
    assert min(b.getPosition()[0] for b in sim.bodies) > -1.0 - 0.05
