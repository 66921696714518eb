"""Turning left / right: turn about the z axis as fast as possible [P §4.1].

SkyAI tn2 (docs/humanoid-model.md §5.2), per 0.2 ms physics step, not multiplied by dt:
r = ±0.0005 wz - 0.0001 ||(vx, vy)|| (left +, right -).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from robot.model import BASE
from robot.sim import Simulator, StepReward
from tasks.base import Task


@dataclass
class Turn(Task):
    name: str = "turn-left"
    direction: int = 1  # +1 left, -1 right

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.direction not in (1, -1):
            raise ValueError(f"turn direction={self.direction!r} must be +1 (left) or -1 (right)")

    @property
    def abbreviation_scale(self) -> float | None:
        """SkyAI's turning agents: AbbreviatingScale 0.5 (TaskConfig.turn_abbreviation_scale)."""
        return self.config.turn_abbreviation_scale

    def make_step_reward(self, sim: Simulator) -> StepReward:
        body = sim.bodies[BASE]
        lin, ang = body.getLinearVel, body.getAngularVel
        k = 0.0005 * self.direction
        acc = self._acc

        def on_step() -> None:
            v = lin()
            acc[0] += k * ang()[2] - 0.0001 * math.hypot(v[0], v[1])

        return StepReward(on_step, "tn2", acc, k)  # robot/cloop.c computes the same


def turn_left(**kw: Any) -> Turn:
    return Turn(name="turn-left", direction=1, **kw)


def turn_right(**kw: Any) -> Turn:
    return Turn(name="turn-right", direction=-1, **kw)
