"""Glue between the simulator and the compiled per-physics-step loop (robot/cloop.c).

:func:`open_loop` hands the loop a freshly built world (its geoms, hinges, PD gains, surface
and divergence limits); :func:`step_compiled` is :meth:`robot.sim.Simulator.step_control` on
the compiled loop, :func:`step_compiled_rows` its ``step_controls`` (one action's control steps
in one call): the same steps, results and checks as the Python loop, bit for bit
(docs/ode-bindings.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from robot import cloop
from robot.contact import TOUCH_LOG_FLUSH
from robot.model import BASE, Model
from robot.simconfig import SimConfig, SimulationDiverged, StepReward
from robot.world import World

if TYPE_CHECKING:
    from robot.sim import Simulator


def open_loop(w: World, model: Model, cfg: SimConfig) -> cloop.Loop | None:
    """The compiled loop on world ``w``, or None for the Python loop (``cfg.loop`` is
    "python", or the library cannot be built or loaded)."""
    lib = cloop.library() if cfg.loop == "c" else None
    if lib is None:
        return None
    s, pd = model.surface, model.pd
    return cloop.Loop(
        lib, w.space._id(), w.floor._id(), [g._id() for g in w.geoms],
        [(j.parent, j.child) for j in model.joints],
        [pd.kp, pd.kd, pd.tau_max, model.time_step, -1.0 if math.isinf(s.mu) else s.mu,
         s.bounce, s.bounce_vel, s.soft_cfm, cfg.max_joint_rate, cfg.max_base_speed],
        [BASE, int(cfg.step_function == "quick"), s.max_contacts, cloop.HYPOT_311],
    )


def _touch_room(sim: Simulator, n_steps: int) -> None:
    """Grow the touch-mask buffer to hold ``n_steps`` more masks."""
    need = sim._touch_n + n_steps
    if need > len(sim._touch_buf):
        grown = np.zeros(max(need, TOUCH_LOG_FLUSH + 1024), dtype=np.int64)
        grown[: sim._touch_n] = sim._touch_buf[: sim._touch_n]
        sim._touch_buf = grown


def step_compiled(
    sim: Simulator, q_target: Sequence[float], n_steps: int, on_step: Callable[[], None] | None
) -> None:
    """step_control on the compiled loop: the same steps, results and checks."""
    if len(q_target) != sim.n_joints:
        raise ValueError(f"{len(q_target)} PD targets given, need {sim.n_joints}")
    if isinstance(on_step, StepReward) or on_step is None:
        step_compiled_rows(sim, np.asarray(q_target, dtype=np.float64)[None, :], n_steps, on_step)
        return
    # any other per-step callable: one compiled step at a time, then the callable
    n_steps = max(n_steps, 0)
    _touch_room(sim, n_steps)
    loop = sim._cloop
    assert loop is not None  # step_control calls this only on the compiled loop
    code, ode_s = cloop.OK, 0.0
    for _ in range(n_steps):
        code, _, dt_ode = loop.run(q_target, 1, 0, 0.0, 0.0, sim._touch_buf, sim._touch_n,
                                   sim.profile, sim.profile_all)
        ode_s += dt_ode
        sim._touch_n += 1
        on_step()
    _after_steps(sim, n_steps, ode_s, code)


def step_compiled_rows(
    sim: Simulator, targets: np.ndarray, n_steps: int, on_step: StepReward | None
) -> None:
    """Simulator.step_controls on the compiled loop, in one call: step_control(row, n_steps,
    on_step) for each row of ``targets`` in turn, with the same steps, results and checks
    (the reward sum and the touch masks carried from row to row inside the loop)."""
    targets = np.ascontiguousarray(targets, dtype=np.float64)
    if targets.ndim != 2 or targets.shape[1] != sim.n_joints:
        raise ValueError(f"PD target rows of shape {targets.shape} given, need (n, "
                         f"{sim.n_joints})")
    n_steps = max(n_steps, 0)
    _touch_room(sim, len(targets) * n_steps)
    loop = sim._cloop
    assert loop is not None  # step_control(s) calls this only on the compiled loop
    kind = 0 if on_step is None else cloop.REWARD_KINDS[on_step.kind]
    reward = on_step if kind else None  # the compiled loop adds it to reward.acc[0]
    code, total, ode_s, rows = loop.run_rows(targets, n_steps, kind,
                                             0.0 if reward is None else reward.k,
                                             0.0 if reward is None else reward.acc[0],
                                             sim._touch_buf, sim._touch_n, sim.profile,
                                             sim.profile_all)
    if reward is not None:
        reward.acc[0] = total
    sim._touch_n += rows * n_steps
    _after_steps(sim, rows * n_steps, ode_s, code)


def _after_steps(sim: Simulator, n_steps: int, ode_s: float, code: int) -> None:
    """Count the steps run, flush a full touch log, raise on divergence."""
    sim.physics_steps += n_steps
    sim.time = sim.physics_steps * sim.dt
    sim.ode_seconds += ode_s
    if sim._touch_n > TOUCH_LOG_FLUSH:
        sim.update_contact_filter()
    if code != cloop.OK:
        sim._check_divergence()  # the same checks in Python, for the same message
        raise SimulationDiverged(f"divergence at t={sim.time:.4f} s")  # unreachable
