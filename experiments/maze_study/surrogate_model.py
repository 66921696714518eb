"""The surrogate's kinematic model of the three primitive actions: per action a drift (speed along
the heading, heading rate) and a spread per √s, fitted from a run file or the documented default
(docs/maze.md)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tasks.maze_calibration import SubtaskFigures, episode_rates

SUBTASKS = ("crawl", "turn-left", "turn-right")


@dataclass(frozen=True)
class ActionModel:
    """One primitive as a kinematic drift and spread: per second, and per √s for the spread."""

    speed: float  # [m/s] along the heading
    turn_rate: float  # [rad/s], + = left
    speed_sd: float = 0.0  # [m/√s]
    turn_rate_sd: float = 0.0  # [rad/√s]


@dataclass(frozen=True)
class KinematicModel:
    """The three primitives, how they were obtained, and how the walls stop the body."""

    actions: tuple[tuple[str, ActionModel], ...]
    source: str = "default"
    body_radius: float = 0.1  # [m] [D] the base point keeps this far from a wall's centre line
    dt: float = 0.2  # [s] [D] sub-step ≈ one low-level action (goal and time-out checked per dt)

    def action(self, name: str) -> ActionModel:
        for n, a in self.actions:
            if n == name:
                return a
        raise KeyError(f"the kinematic model has no action {name!r}")

    def figures(self, episodes: int = 50) -> dict[str, SubtaskFigures]:
        """The figures the calibration sees (as if from ``episodes`` recorded episodes)."""
        return {n: SubtaskFigures(n, episodes, a.speed, a.turn_rate) for n, a in self.actions}

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "body_radius": self.body_radius, "dt": self.dt,
                "actions": {n: dataclasses.asdict(a) for n, a in self.actions}}


#: [D] The default model (docs/maze.md): a crawl of 0.25 m/s that arcs right at 0.08 rad/s (the
#: learned 3-DoF crawl arcs ~90° right per 20 s episode; 0.25 m/s is between the 3-DoF scratch
#: crawls' 0.2 m/s and the 1500-episode fusion crawl's 0.42 m/s), turns of ±0.3 rad/s that
#: shift the body by 0.02 m/s, spreads of a third of the drift.
DEFAULT_MODEL = KinematicModel((
    ("crawl", ActionModel(0.25, -0.08, 0.08, 0.1)),
    ("turn-left", ActionModel(0.02, 0.3, 0.03, 0.1)),
    ("turn-right", ActionModel(0.02, -0.3, 0.03, 0.1)),
))


def fit_model(path: Path, window: int = 50) -> KinematicModel:
    """The model of the primitives of a run file: per subtask, the rates of its executions in
    the ``subtasks`` table (a maze stage), else of its task's last ``window`` episodes; a
    subtask the run has neither of keeps :data:`DEFAULT_MODEL`'s (named in ``source``)."""
    from experiments.analysis.curves import unchained
    from experiments.run.runfile import open_run, table_in  # lazy: h5py only for --from

    with open_run(path) as f:
        subtasks = f["subtasks"][()] if "subtasks" in f else None
        episodes = table_in(f, "episodes")
    if subtasks is not None:  # the maze's executions, not a chained episode's segments
        subtasks = subtasks[np.isin(subtasks["episode"],
                                    episodes["episode"][episodes["task"] == b"maze"])]
    episodes = unchained(episodes)  # episodes from the lying start (docs/maze.md §11)
    actions = []
    used = []
    for name in SUBTASKS:
        rows = None
        if subtasks is not None:
            sel = subtasks[subtasks["task"].astype(str) == name]
            if sel.size >= 3:
                rows, kind = sel[-window:], "subtask executions"
        if rows is None:
            sel = episodes[episodes["task"].astype(str) == name]
            if sel.size == 0:
                actions.append((name, DEFAULT_MODEL.action(name)))
                used.append(f"{name}: the default (no {name} episodes)")
                continue
            rows, kind = sel[-window:], "episodes"
        t = rows["duration"]
        v, w = episode_rates(t, rows["displacement"], rows["turn"])
        root_t = math.sqrt(float(np.median(t)))
        actions.append((name, ActionModel(float(np.median(v)), float(np.median(w)),
                                          float(np.std(v) * root_t), float(np.std(w) * root_t))))
        used.append(f"{name}: last {len(rows)} {kind}")
    if all(u.endswith("episodes)") and "default" in u for u in used):
        raise ValueError(f"{path}: no crawl or turn episodes to fit; give a run with a "
                         "primitive stage done, or no --from")
    return KinematicModel(tuple(actions), source=f"{path} ({'; '.join(used)})")
