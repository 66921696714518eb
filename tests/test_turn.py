"""The turning tasks' own abbreviation scale (tasks/turn.py, TaskConfig.turn_abbreviation_scale:
SkyAI's turning agents, AbbreviatingScale 0.5; docs/humanoid-model.md §7), on the real robot."""

from __future__ import annotations

import numpy as np
import pytest

from lsf.config import LearnerConfig
from lsf.strategies.scratch import scratch_module
from robot.sim import Simulator
from tasks import make_task
from tasks.base import TaskConfig


def first_action_steps(task_name: str, config: TaskConfig) -> int:
    """Control steps of the same first action of a fresh 4-DoF module from the start pose."""
    module = scratch_module(4, LearnerConfig())
    task = make_task(task_name, config)
    sim = Simulator()
    task.start(sim)
    x, phi = module.observe(sim)
    u = module.wf.U  # the wire farthest from the start posture: an abbreviated action
    a = u[int(np.argmax(np.linalg.norm(u[:, 1:] - x[module.dof.cp], axis=1)))].copy()
    return module.act(sim, task, x, phi, a).steps


def test_turns_cut_abbreviated_actions_at_half_the_crawls_length() -> None:
    crawl = first_action_steps("crawl", TaskConfig())
    left = first_action_steps("turn-left", TaskConfig())
    right = first_action_steps("turn-right", TaskConfig())
    assert crawl >= 4
    assert left == right == pytest.approx(crawl / 2, abs=1)
    assert first_action_steps("turn-left", TaskConfig(turn_abbreviation_scale=1.0)) == crawl
    with pytest.raises(ValueError, match="turn_abbreviation_scale"):
        TaskConfig(turn_abbreviation_scale=0.0)
