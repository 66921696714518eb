"""Timing one episode's phases for ``lsf bench episode`` (experiments/bench/episode.py).

:class:`Profile` wraps a simulator's ``step_control``, ``step_controls`` (one action's control
steps), ``update_contact_filter`` and ``reset`` on the instance for one episode and adds this
thread's CPU time per phase: on the compiled loop the loop times its own phases
(``Simulator.profile``); on the Python loop an instrumented copy of the loop (the same
operations, so the same result bit for bit) reads the clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from robot import cloop
from robot.contact import TOUCH_LOG_FLUSH
from robot.sim import Simulator, StepReward, apply_pd

SHARES = ("world_step", "collide", "pd", "reward", "learner", "record", "other")


def _python_loop_profiled(sim: Simulator, q_target: Sequence[float], n_steps: int,
                          on_step: Callable[[], None] | None, t: dict[str, float],
                          all_phases: bool) -> None:
    """Simulator.step_control's Python loop (the same operations) with each phase's thread CPU
    time added to ``t``, or only the world step's."""
    if isinstance(on_step, StepReward):
        on_step = on_step.python
    pd = sim.model.pd
    kp, kd, tau_max = pd.kp, pd.kd, pd.tau_max
    loop = sim.pd_joints(q_target)
    collide, near = sim._space_collide, sim._near
    step, empty = sim._world_step, sim._group_empty
    dt, log, taus, counters = sim.dt, sim._touch_log, sim._taus, sim._counters
    clock, cpu = time.perf_counter, time.thread_time
    ode_s = 0.0
    t0 = t1 = t4 = t5 = 0.0
    for _ in range(n_steps):
        if all_phases:
            t0 = cpu()
        counters[1] = 0
        collide(None, near)
        if all_phases:
            t1 = cpu()
        apply_pd(loop, kp, kd, tau_max, taus)
        t2 = cpu()
        w0 = clock()
        step(dt)
        ode_s += clock() - w0
        t3 = cpu()
        empty()
        log.append(counters[1])
        if all_phases:
            t4 = cpu()
        if on_step is not None:
            on_step()
        t["world_step"] += t3 - t2
        if all_phases:
            t5 = cpu()
            t["collide"] += (t1 - t0) + (t4 - t3)
            t["pd"] += t2 - t1
            t["reward"] += t5 - t4
    sim.physics_steps += n_steps
    sim.time = sim.physics_steps * dt
    sim.ode_seconds += ode_s
    if len(log) > TOUCH_LOG_FLUSH:
        sim.update_contact_filter()
    sim._check_divergence()


class Profile:
    """Times one episode on ``sim`` (thread CPU time) by wrapping its methods on the instance
    for the episode. ``detailed``: every phase; else the world step only (two clock reads per
    physics step: the least perturbed figure of the time outside the world step)."""

    def __init__(self, sim: Simulator, detailed: bool) -> None:
        self.sim, self.detailed = sim, detailed
        self.t = dict.fromkeys((*SHARES, "in_step_control"), 0.0)
        sim.profile = np.zeros(len(cloop.PROFILE_SLOTS))  # filled by the compiled loop
        sim.profile_all = detailed

    def __enter__(self) -> Profile:
        sim, t, clock = self.sim, self.t, time.thread_time
        step, update, rebuild = (type(sim).step_control, type(sim).update_contact_filter,
                                 type(sim).reset)
        python_loop, detailed = sim.config.loop == "python", self.detailed

        def step_control(q: Any, n: int, on_step: Any = None) -> None:
            t0 = clock()
            if python_loop or sim.loop == "python":
                _python_loop_profiled(sim, q, n, on_step, t, detailed)
            else:
                step(sim, q, n, on_step)
            t["in_step_control"] += clock() - t0

        def step_controls(targets: Any, n: int, on_step: Any = None) -> None:
            if python_loop or sim.loop == "python" or not (
                    on_step is None or isinstance(on_step, StepReward)):
                for row in targets:  # Simulator.step_controls does the same
                    step_control(row, n, on_step)
                return
            t0 = clock()
            sim.run_rows(targets, n, on_step)  # one call, as unwrapped
            t["in_step_control"] += clock() - t0

        def update_contact_filter() -> np.ndarray:
            t0 = clock()
            out = update(sim)
            t["other"] += clock() - t0
            return out

        def reset(*args: Any, **kw: Any) -> None:
            t0 = clock()
            rebuild(sim, *args, **kw)
            t["other"] += clock() - t0

        sim.step_control = step_control  # type: ignore[method-assign,assignment]
        sim.step_controls = step_controls  # type: ignore[method-assign,assignment]
        sim.update_contact_filter = update_contact_filter  # type: ignore[method-assign]
        sim.reset = reset  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        for name in ("step_control", "step_controls", "update_contact_filter", "reset"):
            vars(self.sim).pop(name, None)

    def split(self, total: float) -> dict[str, float]:
        """CPU seconds per share; ``total`` = the episode's CPU time (recording excluded)."""
        t, sim = dict(self.t), self.sim
        inside = t.pop("in_step_control")  # inside Simulator.step_control
        if sim.loop == "c":
            assert sim.profile is not None
            p = dict(zip(cloop.PROFILE_SLOTS, sim.profile.tolist(), strict=True))
            t["world_step"], t["pd"], t["reward"] = p["world_step"], p["pd"], p["reward"]
            t["collide"] = p["collide"] + p["empty"]
        in_loop = t["world_step"] + t["collide"] + t["pd"] + t["reward"]
        t["learner"] = total - inside - t["other"]  # the agent, between physics calls
        t["other"] += inside - in_loop  # plus the loop's own overhead
        return t
