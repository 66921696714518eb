"""The DCOB executor: DCOB actions run on the robot, rewarded by the task.

(SkyAI BFTrans; docs/algorithms.md §2, docs/humanoid-model.md §3.) An action is u = (g, q_trg):
interval factor g [s/rad] and target joint angles of a DoF configuration. From the current
angles q0 it lasts T = g·||q_trg − q0||_∞, follows the cubic reference
q_ref(t) = q_trg + (q0 − q_trg)(1 − t/T)^3 sent every 5 ms control step to the PD controllers
through C_U, and may end early by abbreviation. Its reward is the plain sum of the task's step
rewards during it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.dof import DofConfig
from robot.sim import Simulator
from tasks.base import Task


def action_duration(g: float, q_trg: np.ndarray, q0: np.ndarray) -> float:
    """T = g · ||q_trg − q0||_∞ (§2 step 1)."""
    return float(g) * float(np.max(np.abs(np.asarray(q_trg) - np.asarray(q0)), initial=0.0))


def abbreviated_end(t_total: float, d_n: float, d: float, scale: float = 1.0) -> float:
    """T_end = scale·(d_n/d)·T if d_n < d, else T (§2 step 2)."""
    if d > 0.0 and d_n < d:
        return scale * (d_n / d) * t_total
    return t_total


def n_control_steps(t_total: float, t_end: float, dt: float) -> int:
    """Control steps an action lasts: ceil(T/dt), or fewer when abbreviated (at least 1).

    Unabbreviated, the commands go at t = 0 … (n−1)·dt with n = ceil(T/dt) (so q_trg itself is
    never commanded). Abbreviated, the action ends at the first n ≥ 1 with T_end − n·dt < dt.
    """
    if t_total < 0.5 * dt:
        return 1
    n = max(1, math.ceil(t_total / dt - 1e-9))
    if t_end < t_total:
        n_abbr = max(1, math.floor((t_end - dt) / dt) + 1)  # first n with t_end - n dt < dt
        n = min(n, n_abbr)
    return n


def reference(q0: np.ndarray, q_trg: np.ndarray, t_total: float, t: float) -> np.ndarray:
    """Cubic reference with q(0)=q0, q(T)=q_trg, dq(T)=ddq(T)=0 (SkyAI AccMin2)."""
    if t_total <= 0.0:
        return np.asarray(q_trg, dtype=float).copy() if t > 0 else np.asarray(q0, dtype=float)
    s = max(0.0, 1.0 - t / t_total)
    return q_trg + (q0 - q_trg) * (s * s * s)


def references(q0: np.ndarray, q_trg: np.ndarray, t_total: float, n: int, dt: float
               ) -> np.ndarray:
    """(n, D) rows ``reference(q0, q_trg, t_total, k * dt)`` for k = 0 … n−1, bit for bit (the
    same operations, elementwise; ``np.where(x > 0, x, 0)`` is Python's ``max(0.0, x)``)."""
    q0 = np.asarray(q0, dtype=float)
    if t_total <= 0.0:
        return np.array([reference(q0, q_trg, t_total, k * dt) for k in range(n)], dtype=float)
    x = 1.0 - (np.arange(n) * dt) / t_total
    s = np.where(x > 0.0, x, 0.0)
    return q_trg + (q0 - q_trg) * (s * s * s)[:, None]


@dataclass(frozen=True)
class ActionResult:
    reward: float  # R: plain sum of the step rewards during the action (penalties included)
    duration: float  # seconds actually executed
    steps: int  # control steps


def execute(
    sim: Simulator,
    dof: DofConfig,
    task: Task,
    g: float,
    q_trg: np.ndarray,
    q0: np.ndarray,
    d_n: float | None = None,
    abbreviation_scale: float = 1.0,
) -> ActionResult:
    """Run one action on the robot; ``d_n`` = Σ φ_k d_k enables abbreviation (None: off)."""
    q_trg = np.asarray(q_trg, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    dt = sim.model.control_step
    spc = sim.model.steps_per_control
    t_total = action_duration(g, q_trg, q0)
    t_end = t_total
    if d_n is not None:
        t_end = abbreviated_end(t_total, d_n, float(np.linalg.norm(q_trg - q0)), abbreviation_scale)
    n = n_control_steps(t_total, t_end, dt)
    c_u = dof.C_U
    # the 17 PD targets C_U q_ref(k dt) of each control step k: a stack of matrix-vector
    # products (numpy's gemv for each, as c_u @ q_ref row by row; one matrix product could
    # differ in the sign of a zero, tests/test_tasks_dcob.py)
    targets = np.matmul(c_u, references(q0, q_trg, t_total, n, dt)[:, :, None])[:, :, 0]
    task.begin_action(sim)
    sim.step_controls(targets, spc, task.on_step)
    return ActionResult(task.end_action(sim), n * dt, n)
