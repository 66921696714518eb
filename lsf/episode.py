"""What one episode (or sub-episode) of a behavior module gives: its result and its odometry.

R = Σr / T is the per-episode score (paper §2.2); the displacement along the start heading
and the unwrapped heading change are recorded beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.sim import Simulator
from tasks.base import Task


@dataclass(frozen=True)
class EpisodeResult:
    ret: float  # Σ r
    R: float  # Σ r / T (paper §2.2)
    duration: float  # T [s]
    actions: int
    steps: int  # physics steps
    displacement: float  # base displacement along the start heading [m]
    turn: float  # heading change [rad] (unwrapped over actions)
    diverged: bool = False
    goal: bool = False


class Odometer:
    """Displacement along the start heading and the (unwrapped) heading change of an episode."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.t0, self.steps0 = sim.time, sim.physics_steps
        self.p0, _ = sim.base_pose()
        self.psi0 = self.psi = sim.heading()
        self.turn = 0.0

    def update(self) -> None:
        """At every action boundary: accumulate the heading change."""
        psi = self.sim.heading()
        self.turn += math.remainder(psi - self.psi, 2 * math.pi)
        self.psi = psi

    def result(self, task: Task, actions: int, diverged: bool, goal: bool) -> EpisodeResult:
        sim = self.sim
        p1, _ = sim.base_pose()
        forward = np.array([math.cos(self.psi0), math.sin(self.psi0)])
        t = sim.time - self.t0
        return EpisodeResult(
            ret=task.sum_r,
            R=task.sum_r / t if t > 0 else 0.0,  # paper §2.2
            duration=t,
            actions=actions,
            steps=sim.physics_steps - self.steps0,
            displacement=float((p1 - self.p0)[:2] @ forward),
            turn=self.turn,
            diverged=diverged,
            goal=goal,
        )
