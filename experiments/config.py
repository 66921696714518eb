"""Every parameter of a run, with the paper's value as default, in one place.

Tags as in algorithms.md: [P] paper, [S] SkyAI, [D] a design choice of ours (each [D] is also a
row of the README's "Deviations" table). Presets: ``paper`` (the defaults) and ``smoke`` (short
episodes, few of them, for tests).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from lsf.config import FusionConfig, LearnerConfig
from lsf.learners.dyna import DynaConfig
from robot.dof import DOF_CONFIGS
from robot.sim import SimConfig
from tasks.base import TaskConfig
from tasks.maze import MazeConfig
from tasks.maze_calibration import CalibrationConfig
from tasks.schedule import PAPER_SEQUENCE


@dataclass(frozen=True)
class PhysicsConfig:
    step_function: str = "step"  # [P]/[S] dWorldStep at 0.2 ms; "quick" = QuickStep, explicit
    quick_iterations: int = 20  # [S] SkyAI's QuickStep setting, were it on

    def __post_init__(self) -> None:
        self.sim_config()  # validates

    def sim_config(self, **kw: Any) -> SimConfig:
        return SimConfig(
            step_function=self.step_function, quick_iterations=self.quick_iterations, **kw
        )


#: Dyna-MG at the maze level: [D] docs/maze.md (PostActionPS; chosen with the maze surrogate on
#: seeds 100-119, bench/results/maze-surrogate.json): p 5 pops per action, α_p 0.5, P_min 0.1,
#: α_m 0.5, θ starting at 3 (optimistic: the untried is tried first); τ as LS-scratch's (τ0 2,
#: δτ 0.02). Before: p 20, α_p 0.1, α_m 0.1, θ 0 (docs/algorithms.md §5's maze2d-like values).
MAZE_DYNA = DynaConfig(n_planning=5, alpha_p=0.5, p_min=0.1, alpha_m=0.5, theta_init=3.0)


TASKS = ("crawl", "turn-left", "turn-right", "maze")
LS_CHOICES = ("fusion", "scratch")


@dataclass(frozen=True)
class RunConfig:
    """One run. ``task`` "maze" is the whole HumanoidMaze sequence (``stages``); a primitive
    task is one stage. ``ls`` "scratch" is the single-LS agent on ``dof``."""

    task: str = "crawl"
    ls: str = "fusion"
    dof: int = 3  # single-LS agent only
    episodes: int = 1500
    seed: int = 0
    stages: tuple[tuple[str, int], ...] = (("crawl", 1500),)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    tasks: TaskConfig = field(default_factory=TaskConfig)
    maze: MazeConfig = field(default_factory=MazeConfig)
    dyna: DynaConfig = MAZE_DYNA
    preset: str = "paper"

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r}; use one of: {', '.join(TASKS)}")
        if self.ls not in LS_CHOICES:
            raise ValueError(f"unknown --ls {self.ls!r}; use one of: {', '.join(LS_CHOICES)}")
        if self.ls != "fusion" and self.task == "maze":
            raise ValueError("the maze needs LS fusion (hierarchy and planning): drop --ls")
        if sum(n for _, n in self.stages) != self.episodes:
            raise ValueError(f"episodes={self.episodes} differs from the stages' total")
        if self.dof not in DOF_CONFIGS:
            # 16-DoF has no default BF set, so no LS-scratch agent (the paper's footnote 2)
            known = ", ".join(str(d) for d in DOF_CONFIGS if d != 16)
            raise ValueError(f"unknown DoF configuration {self.dof!r}; use one of: {known}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r} must be a non-negative integer")
        if self.episodes < 1:
            raise ValueError(f"episodes={self.episodes!r} must be at least 1")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS = ("paper", "short", "smoke")


#: The smoke preset's HumanoidMaze: every LS gets its chance in a few seconds of CPU.
SMOKE_SEQUENCE = (("crawl", 16), ("turn-left", 8), ("turn-right", 8), ("maze", 4))
#: [D] The short preset's HumanoidMaze: the paper's sequence and every paper value, with fewer
#: primitive and maze episodes (crawl 700, turns 400 each, maze 300), to study the maze stage in
#: about a quarter of a paper run. Not a paper result.
SHORT_SEQUENCE = (("crawl", 700), ("turn-left", 400), ("turn-right", 400), ("maze", 300))
SEQUENCES = {"paper": PAPER_SEQUENCE, "short": SHORT_SEQUENCE, "smoke": SMOKE_SEQUENCE}


def _truncate(stages: tuple[tuple[str, int], ...], n: int) -> tuple[tuple[str, int], ...]:
    out, left = [], n
    for task, k in stages:
        if left <= 0:
            break
        out.append((task, min(k, left)))
        left -= k
    return tuple(out)


def preset(name: str, task: str = "crawl", episodes: int | None = None,
           **overrides: Any) -> RunConfig:
    """A named preset ("paper", "short" or "smoke") for ``task``, with top-level overrides.

    ``episodes`` for the maze runs the first ``episodes`` of the sequence; for a primitive task
    it is the stage's length (the preset's sequence: paper 1500 for crawl, 1000 for the turns;
    short 700 and 400; smoke 8)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; use one of: {', '.join(PRESETS)}")
    smoke = name == "smoke"
    base: dict[str, Any] = {"preset": name}
    if smoke:
        base.update(
            tasks=TaskConfig(max_time=0.5),
            fusion=FusionConfig(n_lsbh=2, n_lssp=2, alpha_r=0.5, sigma_th=0.95, tau_lsd0=1.0),
            maze=MazeConfig(max_time=2.0, subtask_durations=(
                ("crawl", 0.4), ("turn-left", 0.4), ("turn-right", 0.4)),
                calibration=CalibrationConfig(duration_range=(0.2, 0.4))),
            dyna=DynaConfig(n_planning=5, alpha_p=0.1, p_min=0.1, alpha_m=0.1),
        )
    if task == "maze":
        stages = SEQUENCES[name]
        if episodes is not None:
            stages = _truncate(stages, episodes)
    else:
        default = dict(SEQUENCES[name]).get(task, 1500) if not smoke else 8
        stages = ((task, default if episodes is None else episodes),)
    base.update(task=task, stages=stages, episodes=sum(n for _, n in stages))
    base.update(overrides)
    return RunConfig(**base)
