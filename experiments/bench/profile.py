"""Timing one episode's phases for ``lsf bench episode`` (experiments/bench/episode.py).

:class:`Profile` wraps a simulator's ``step_control``, ``step_controls`` (one action's control
steps), ``update_contact_filter`` and ``reset`` on the instance for one episode and adds this
thread's CPU time per phase: on the compiled loop the loop times its own phases
(``Simulator.profile``); on the Python loop the profiler's hook (``Simulator.phase_timer``)
wraps the loop's calls to read the clock around them (the same operations, so the same result
bit for bit).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from robot import cloop
from robot.sim import Simulator, StepReward

SHARES = ("world_step", "collide", "pd", "reward", "learner", "record", "other")


class _PhaseClock:
    """Simulator.phase_timer for the Python loop: each phase's thread CPU time added to ``t``
    (every phase, or only the world step's)."""

    def __init__(self, t: dict[str, float], all_phases: bool) -> None:
        self.t, self.all_phases = t, all_phases

    def wrap(self, phase: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        if not (self.all_phases or phase == "world_step"):
            return fn
        t, cpu = self.t, time.thread_time

        def timed(*args: Any) -> Any:
            t0 = cpu()
            out = fn(*args)
            t[phase] += cpu() - t0
            return out

        return timed


class Profile:
    """Times one episode on ``sim`` (thread CPU time) by wrapping its methods on the instance
    for the episode. ``detailed``: every phase; else the world step only (two clock reads per
    physics step: the least perturbed figure of the time outside the world step)."""

    def __init__(self, sim: Simulator, detailed: bool) -> None:
        self.sim, self.detailed = sim, detailed
        self.t = dict.fromkeys((*SHARES, "in_step_control"), 0.0)
        sim.profile = np.zeros(len(cloop.PROFILE_SLOTS))  # filled by the compiled loop
        sim.profile_all = detailed
        sim.phase_timer = _PhaseClock(self.t, detailed)  # the Python loop's calls, timed

    def __enter__(self) -> Profile:
        sim, t, clock = self.sim, self.t, time.thread_time
        step, update, rebuild = (type(sim).step_control, type(sim).update_contact_filter,
                                 type(sim).reset)
        python_loop = sim.config.loop == "python"

        def step_control(q: Any, n: int, on_step: Any = None) -> None:
            t0 = clock()
            step(sim, q, n, on_step)  # the one loop: timed by the compiled loop or phase_timer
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
        self.sim.phase_timer = None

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
