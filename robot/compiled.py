"""The compiled per-physics-step loop (robot/cloop.c) on one world, with its touch-mask log.

:meth:`CompiledLoop.open` hands the loop a freshly built world (its geoms, hinges, PD gains,
surface and divergence limits); :meth:`CompiledLoop.run` and :meth:`CompiledLoop.run_rows` run
physics steps and report what the simulator books (steps run, seconds inside the world step, the
loop's return code). :class:`robot.sim.Simulator` drives it through these methods only: the same
steps, results and checks as its Python loop, bit for bit (docs/ode-bindings.md). This module
knows nothing of the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from robot import cloop
from robot.contact import TOUCH_LOG_FLUSH
from robot.model import BASE, Model
from robot.simconfig import SimConfig, StepReward
from robot.world import World

#: (physics steps run, wall seconds inside the world step, the loop's code: cloop.OK or not)
Steps = tuple[int, float, int]


class CompiledLoop:
    """The compiled loop on one world and the touch masks it logged since the last
    :meth:`take_masks` (one int64 per physics step; bit k: link k touched the floor)."""

    def __init__(self, loop: cloop.Loop, touch: np.ndarray | None = None) -> None:
        self.loop = loop
        self.touch = np.zeros(0, dtype=np.int64) if touch is None else touch
        self.touch_n = 0

    @classmethod
    def open(cls, w: World, model: Model, cfg: SimConfig,
             touch: np.ndarray | None = None) -> CompiledLoop | None:
        """The compiled loop on world ``w`` (reusing the buffer ``touch``), or None for the
        Python loop (``cfg.loop`` is "python", or the library cannot be built or loaded)."""
        lib = cloop.library() if cfg.loop == "c" else None
        if lib is None:
            return None
        s, pd = model.surface, model.pd
        return cls(cloop.Loop(
            lib, w.space._id(), w.floor._id(), [g._id() for g in w.geoms],
            [(j.parent, j.child) for j in model.joints],
            [pd.kp, pd.kd, pd.tau_max, model.time_step, -1.0 if math.isinf(s.mu) else s.mu,
             s.bounce, s.bounce_vel, s.soft_cfm, cfg.max_joint_rate, cfg.max_base_speed],
            [BASE, int(cfg.step_function == "quick"), s.max_contacts, cloop.HYPOT_311],
        ), touch)

    def close(self) -> None:
        self.loop.close()

    def _room(self, n_steps: int) -> None:
        """Grow the touch-mask buffer to hold ``n_steps`` more masks."""
        need = self.touch_n + n_steps
        if need > len(self.touch):
            grown = np.zeros(max(need, TOUCH_LOG_FLUSH + 1024), dtype=np.int64)
            grown[: self.touch_n] = self.touch[: self.touch_n]
            self.touch = grown

    def run(self, q_target: Sequence[float], n_steps: int, on_step: Callable[[], None],
            profile: np.ndarray | None, profile_all: bool) -> Steps:
        """``n_steps`` steps holding ``q_target``, one compiled step at a time, then the
        per-step callable ``on_step`` (one that is not a StepReward)."""
        n_steps = max(n_steps, 0)
        self._room(n_steps)
        code, ode_s = cloop.OK, 0.0
        for _ in range(n_steps):
            code, _, dt_ode = self.loop.run(q_target, 1, 0, 0.0, 0.0, self.touch, self.touch_n,
                                            profile, profile_all)
            ode_s += dt_ode
            self.touch_n += 1
            on_step()
        return n_steps, ode_s, code

    def run_rows(self, targets: np.ndarray, n_steps: int, reward: StepReward | None,
                 profile: np.ndarray | None, profile_all: bool) -> Steps:
        """``n_steps`` steps for each row of PD ``targets`` (n, joints) in one call, the
        StepReward's sum (if any) carried from row to row inside the loop."""
        n_steps = max(n_steps, 0)
        self._room(len(targets) * n_steps)
        kind = 0 if reward is None else cloop.REWARD_KINDS[reward.kind]
        summed = reward if kind else None  # the compiled loop adds it to reward.acc[0]
        code, total, ode_s, rows = self.loop.run_rows(
            targets, n_steps, kind, 0.0 if summed is None else summed.k,
            0.0 if summed is None else summed.acc[0], self.touch, self.touch_n, profile,
            profile_all)
        if summed is not None:
            summed.acc[0] = total
        self.touch_n += rows * n_steps
        return rows * n_steps, ode_s, code

    def take_masks(self) -> np.ndarray:
        """The touch masks logged since the last call (a view: use it before stepping on)."""
        masks = self.touch[: self.touch_n]
        self.touch_n = 0
        return masks
