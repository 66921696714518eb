"""Gymnasium environments of the primitive tasks: crawl, turn-left, turn-right on the humanoid.

An environment is a task on the simulator and nothing else (it imports no learner): the same
:class:`robot.sim.Simulator`, start pose, per-physics-step rewards and episode end as ``lsf run``
(tasks.base, tasks.crawl, tasks.turn; docs/algorithms.md §7 and A17), with one Gymnasium step
per 5 ms control step:

- action: PD targets u in a DoF configuration's command space (``dof`` 3, 4, 5, 6, 7 or 16,
  default 16), sent to the 17 joints as q* = C_U u and held for the control step's 25 physics
  steps; a ``Box`` whose bounds are the joint limits of each command dimension's state joint
  (the unlimited ankles: ±π). Values outside it go to the PD controllers as given (the joint
  stops bound the motion), as lsf's own actions do;
- observation: that configuration's state x = C_X x_w (robot.dof), 11 + 2d values;
- reward: the task's per-physics-step rewards summed over the control step, plus the fall
  penalties of :data:`FALL_RULE` ([D], below);
- ``terminated`` when Σr < −40 (the task's own ending, or a diverged simulation), ``truncated``
  when 20 s (4000 steps) have elapsed ([D] lsf's actions end at the first action boundary after
  20 s; a 5 ms step has its boundary at 20 s itself).

[D] Fall penalty for 5 ms steps (FALL_RULE "onset"): lsf charges −4 (torso) and −0.1 (head) at
most once per action, and an action lasts 50–300 ms; charged per 5 ms step, that rule would cost
−4 every step the torso lies on the floor. Here each penalty is charged once per contact onset:
in the step during which the link's filtered floor contact (robot.sim, threshold 0.1) is
reached while it was not reached at the end of the previous step. Contact present at the
episode's first physics step (the lying start) is not an onset. ``info["fall_penalty"]`` gives
the step's penalty, so ``reward - info["fall_penalty"]`` is the task's own reward.

``reset(seed=...)`` is deterministic (the start pose is fixed and ODE's random generator is
reseeded at every reset); ``seed`` seeds ``np_random`` only. Ids are registered by
:func:`register_envs` (``import lsf.envs``).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from robot.dof import DOF_CONFIGS, dof_config
from robot.model import BASE, HEAD
from robot.sim import STEP_FUNCTIONS, SimConfig, SimulationDiverged, Simulator
from tasks import PRIMITIVE_TASKS, TaskConfig, make_task

#: [D] see the module docstring: each fall penalty once per contact onset.
FALL_RULE = "onset"

#: Registered ids and the task each runs.
ENV_IDS: dict[str, str] = {
    "lsf/HumanoidCrawl-v0": "crawl",
    "lsf/HumanoidTurnLeft-v0": "turn-left",
    "lsf/HumanoidTurnRight-v0": "turn-right",
}


def joint_limits(sim: Simulator) -> list[tuple[float, float]]:
    """Per joint (lo, hi); the ankles, without ODE stops, get ±π."""
    return [(-math.pi, math.pi) if j.lo is None or j.hi is None else (j.lo, j.hi)
            for j in sim.model.joints]


class HumanoidTaskEnv(gym.Env[np.ndarray, np.ndarray]):
    """One primitive task of lsf as a Gymnasium environment (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        task: str = "crawl",
        dof: int = 16,
        step_function: str = "step",
        task_config: TaskConfig | None = None,
    ) -> None:
        if task not in PRIMITIVE_TASKS:
            raise ValueError(f"task={task!r} is unknown; use one of: {', '.join(PRIMITIVE_TASKS)}")
        if dof not in DOF_CONFIGS:
            known = ", ".join(map(str, DOF_CONFIGS))
            raise ValueError(f"dof={dof!r} is not a DoF configuration; use one of: {known}")
        if step_function not in STEP_FUNCTIONS:
            raise ValueError(f"step_function={step_function!r} is unknown; use 'step' or 'quick'")
        self.task_name = task
        self.dof = dof_config(dof)
        self.task_config = task_config or TaskConfig()
        self.task = make_task(task, self.task_config)
        self.sim = Simulator(SimConfig(step_function=step_function))
        self.control_step = self.sim.model.control_step
        self.physics_per_control = self.sim.model.steps_per_control
        #: Steps of an episode: 20 s of 5 ms steps (4000).
        self.max_steps = max(1, round(self.task_config.max_time / self.control_step))
        bounds = self.dof.joint_bounds(joint_limits(self.sim))
        self.action_space = spaces.Box(bounds[:, 0].astype(np.float32),
                                       bounds[:, 1].astype(np.float32), dtype=np.float32)
        n = self.dof.state_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self._steps = 0
        #: Per link: floor contact at the end of the last step (None before the first step).
        self._touching: np.ndarray | None = None
        self._obs = np.zeros(n)
        self._over = True

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.task.start(self.sim)  # the lying start pose; rewards accounted from here
        self._steps = 0
        self._touching = None  # set at the first physics step (see _penalty)
        self._over = False
        self._obs = self._observe()
        return self._obs.copy(), self._info(0.0, 0.0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._over:
            raise RuntimeError("the episode is over: call reset() before step()")
        u = np.asarray(action, dtype=np.float64).reshape(-1)
        if u.shape != (self.dof.d,):
            raise ValueError(f"action of shape {np.shape(action)}: ({self.dof.d},) expected "
                             f"for the {self.dof.name} configuration")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action {u} is not finite")
        sim, task = self.sim, self.task
        q_target = (self.dof.C_U @ u).tolist()
        diverged = False
        task.begin_action(sim)  # zero the step-reward accumulator, mark contacts
        try:
            n = self.physics_per_control
            if self._touching is None:  # the start's contact is the reference, not an onset
                sim.step_control(q_target, 1, task.on_step)
                self._touching = sim.ground_contacts()
                sim.mark_contacts()
                n -= 1
            sim.step_control(q_target, n, task.on_step)
        except SimulationDiverged:
            diverged = True
        r_task = float(task._acc[0])
        penalty = 0.0 if diverged else self._penalty()
        r = r_task + penalty
        task._acc[0] = 0.0
        task.sum_r += r
        self._steps += 1
        if not diverged:
            self._obs = self._observe()  # a diverged state is no observation: keep the last
        terminated = diverged or task.sum_r < self.task_config.min_return
        truncated = not terminated and self._steps >= self.max_steps
        self._over = terminated or truncated
        info = self._info(r_task, penalty)
        info["diverged"] = diverged
        return self._obs.copy(), r, terminated, truncated, info

    # ------------------------------------------------------------------ internals
    def _observe(self) -> np.ndarray:
        return self.dof.from_full(self.sim.full_state())

    def _penalty(self) -> float:
        """The fall penalties of this step's contact onsets (FALL_RULE)."""
        touched = self.sim.touched_since_mark()
        assert self._touching is not None  # set by the episode's first step
        onset = touched & ~self._touching
        self._touching = self.sim.ground_contacts()
        cfg = self.task_config
        if cfg.fall_rule == "lying":
            return (cfg.fall_penalty if onset[BASE] else 0.0) + (
                cfg.head_penalty if onset[HEAD] else 0.0)
        return cfg.fall_penalty if (onset[BASE] or onset[HEAD]) else 0.0

    def _info(self, r_task: float, penalty: float) -> dict[str, Any]:
        return {"time": self._steps * self.control_step, "return": self.task.sum_r,
                "task_reward": r_task, "fall_penalty": penalty}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (once; importing ``lsf.envs`` calls this)."""
    for env_id, task in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="tasks.envs:HumanoidTaskEnv",
                         kwargs={"task": task})
