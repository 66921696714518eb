"""What the simulator is asked to do: its configuration, a task's per-step reward, its error.

``SimConfig`` chooses the world step function, the per-physics-step loop (compiled or Python)
and the divergence guard; the robot itself is ``SimConfig.model`` (robot.model).
``StepReward`` names a task's per-physics-step reward for both loops (docs/ode-bindings.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from robot import cloop
from robot.model import HUMANOID, Model

STEP_FUNCTIONS = ("step", "quick")
LOOPS = ("c", "python")


class SimulationDiverged(RuntimeError):
    """The physics produced NaN or an absurd velocity; the episode cannot go on."""


@dataclass(frozen=True)
class SimConfig:
    """What the simulator is asked to do; the robot itself is ``model``."""

    step_function: str = "step"  # "step": dWorldStep (SkyAI's, faithful); "quick": QuickStep
    quick_iterations: int = 20
    model: Model = HUMANOID
    #: Static boxes (cx, cy, cz, lx, ly, lz, yaw) added to the world, e.g. maze walls.
    walls: tuple[tuple[float, ...], ...] = ()
    #: Divergence guard: any joint rate [rad/s] or base speed [m/s] beyond these ends the episode.
    max_joint_rate: float = 1e3
    max_base_speed: float = 1e2
    #: The per-physics-step loop: "c" (robot/cloop.c; the Python loop if it cannot be loaded)
    #: or "python" (the reference). Both give bit-identical results.
    loop: str = "c"

    def __post_init__(self) -> None:
        if self.loop not in LOOPS:
            raise ValueError(f"loop={self.loop!r} is unknown; use 'c' or 'python'")
        if self.step_function not in STEP_FUNCTIONS:
            raise ValueError(
                f"step_function={self.step_function!r} is unknown; use 'step' or 'quick'"
            )
        if not isinstance(self.quick_iterations, int) or self.quick_iterations < 1:
            raise ValueError(
                f"quick_iterations={self.quick_iterations!r} must be a positive integer"
            )
        if not self.model.time_step > 0:
            raise ValueError(f"time_step={self.model.time_step!r} must be positive")
        if not self.model.control_step >= self.model.time_step:
            raise ValueError(
                f"control_step={self.model.control_step!r} must be at least time_step"
            )


@dataclass(frozen=True)
class StepReward:
    """A task's per-physics-step reward, for both loops: ``python`` is the closure that adds it
    to ``acc[0]`` (the reference); ``kind`` and ``k`` name the same formula for the compiled
    loop (robot.cloop.REWARD_KINDS), which adds it to ``acc[0]`` itself. Calling it runs the
    Python closure."""

    python: Callable[[], None]
    kind: str
    acc: list[float]
    k: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in cloop.REWARD_KINDS:
            known = ", ".join(cloop.REWARD_KINDS)
            raise ValueError(f"step reward kind={self.kind!r} is unknown; use one of: {known}")

    def __call__(self) -> None:
        self.python()


class PhaseTimer(Protocol):
    """A profiler's hook into the Python loop (Simulator.phase_timer): it gets each of the loop's
    calls once per ``step_control`` and returns it, wrapped to time it or as it is. Phases:
    "collide" (collision detection, emptying the contact group), "pd", "world_step", "reward"."""

    def wrap(self, phase: str, fn: Callable[..., Any]) -> Callable[..., Any]: ...

