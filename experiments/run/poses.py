"""Body poses recorded during chosen episodes (Fig. 7, ``lsf render``).

Recorded by default: the last maze episode, and in every primitive stage (crawl, turns) the last
episode of each 100 of that stage (task episodes 99, 199, ...); more with ``--record-poses``.
Poses are sampled every ``POSE_DT`` of simulated time as the torso's position and quaternion
and the 17 hinge angles (``Simulator.base_and_angles``: 24 numbers, against 126 for every link's
pose), stored as float32, compressed; reading expands them to every link's pose by forward
kinematics (``robot.kinematics.link_poses``, within 0.1 mm of ODE's own).
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from experiments.config import RunConfig
from experiments.run.resume import RunError
from robot.sim import Simulator
from tasks.maze import wall_segments
from tasks.schedule import Schedule

POSE_DT = 0.1  # [s] of simulated time between recorded body poses (Fig. 7)
POSE_EVERY = 100  # one episode of each 100 of a primitive stage


@contextmanager
def sample_poses(sim: Simulator, dt: float = POSE_DT) -> Iterator[list[np.ndarray]]:
    """Collect ``sim.base_and_angles()`` at the first control step (the episode's start state) and
    then every ``dt`` s of simulated time, by wrapping ``sim.step_control`` on the instance
    for the duration of the block (no cost elsewhere; it reads the state, never changes it).
    The wrapper holds the simulator weakly: no reference cycle through ODE objects."""
    frames: list[np.ndarray] = []
    ref = weakref.ref(sim)
    step = type(sim).step_control
    clock: dict[str, Any] = {"t0": None, "k": 1}

    def step_control(q_target: Any, n_steps: int, on_step: Any = None) -> None:
        s = ref()
        assert s is not None
        if clock["t0"] is None:
            clock["t0"] = s.time
            frames.append(s.base_and_angles())
        step(s, q_target, n_steps, on_step)
        while s.time - clock["t0"] >= clock["k"] * dt - 1e-9:
            frames.append(s.base_and_angles())
            clock["k"] += 1

    sim.step_control = step_control  # type: ignore[method-assign]
    try:
        yield frames
    finally:
        if "step_control" in vars(sim):
            del sim.step_control


def pose_episodes(config: RunConfig, requested: Iterable[int] = ()) -> set[int]:
    """The episodes whose poses are recorded: the last maze episode, one of each
    ``POSE_EVERY`` episodes of a primitive stage, and ``requested``."""
    wanted: set[int] = set()
    n = 0
    for task, k in Schedule.of(config.stages).stages:
        if task == "maze":
            wanted.add(n + k - 1)
        else:
            wanted.update(range(n + POSE_EVERY - 1, n + k, POSE_EVERY))
        n += k
    for ep in requested:
        if not 0 <= ep < config.episodes:
            raise RunError(f"--record-poses {ep}: the run has episodes 0 to "
                           f"{config.episodes - 1}")
        wanted.add(int(ep))
    return wanted


def walls_of(config: RunConfig, task: str) -> list[Any]:
    """The top-view wall segments drawn with a task's poses (the maze's; none otherwise)."""
    return list(wall_segments(config.maze)) if task == "maze" else []
