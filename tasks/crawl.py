"""Crawling: move forward (in the head direction) as fast as possible [P §4.1].

Rewards are emitted per 0.2 ms physics step, not multiplied by dt (docs/humanoid-model.md §5.1):
- "cr2" (SkyAI task_cr2, the default): r = 0.01 (vx R02 + vy R12) - 0.001 |wz|, i.e. the speed
  along the floor projection of the body z axis (the head direction) minus a yaw-rate term;
- "cr" (SkyAI MMoveForwardTask): r = 0.01 vx - 0.1 vy^2.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot.model import BASE
from robot.sim import Simulator, StepReward
from tasks.base import Task


@dataclass
class Crawl(Task):
    name: str = "crawl"

    def make_step_reward(self, sim: Simulator) -> StepReward:
        body = sim.bodies[BASE]
        lin, ang, rot = body.getLinearVel, body.getAngularVel, body.getRotation
        acc = self._acc
        if self.config.crawl_reward == "cr2":

            def on_step() -> None:
                v = lin()
                r = rot()
                acc[0] += 0.01 * (v[0] * r[2] + v[1] * r[5]) - 0.001 * abs(ang()[2])

            return StepReward(on_step, "cr2", acc)  # robot/cloop.c computes the same

        else:

            def on_step() -> None:
                v = lin()
                acc[0] += 0.01 * v[0] - 0.1 * v[1] * v[1]

        return StepReward(on_step, "cr", acc)
