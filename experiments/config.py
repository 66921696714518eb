"""Every parameter of a run, with the paper's value as default, in one place.

Tags as in algorithms.md: [P] paper, [S] SkyAI, [D] a design choice of ours (each [D] is also a
row of the README's "Deviations" table). Presets: ``paper`` (the defaults) and ``smoke`` (short
episodes, few of them, for tests).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from lsf.learners.dyna import DynaConfig
from robot.dof import DOF_NAMES
from robot.sim import SimConfig
from tasks.base import TaskConfig
from tasks.maze import MazeConfig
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


@dataclass(frozen=True)
class LearnerConfig:
    """WF-DCOB with Peng's Q(λ) (paper §4.2, algorithms.md §2–4)."""

    gamma: float = 0.9  # [P]
    lam: float = 0.9  # [P] λ
    alpha0: float = 0.3  # [P]/[S] α = max(α_min, α0 e^(−δα N_epsB)) (A1)
    alpha_decay: float = 0.002  # [P]
    alpha_min: float = 0.05  # [P]
    #: [D] A1: "max" (SkyAI's clamp; the paper's printed "min" is read as a typo); "min" selectable
    alpha_form: str = "max"
    tau0_scratch: float = 2.0  # [P] τ0 of LS-scratch modules
    tau0_transfer: float = 0.1  # [P] τ0 of LS-accel / LS-free modules
    delta_tau: float = 0.02  # [P] τ = τ0 exp(−δτ N_epsB)
    i_r: tuple[tuple[float, float], ...] = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.3))  # [P] I_R
    wf_c: float = 0.001  # [S] wire-fitting smoothing c (A16)
    wf_eps: float = 1e-4  # [S] wire-fitting ε (A16)
    grad_max: float = 1.0  # [S] gradient-norm cap (A16)
    abbreviation: bool = True  # [S] BFTrans abbreviation on (A16)
    abbreviation_scale: float = 1.0  # [S]

    def __post_init__(self) -> None:
        for name in ("gamma", "lam"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}={v!r} must be in [0, 1]")
        if self.alpha_form not in ("max", "min"):
            raise ValueError(f"alpha_form={self.alpha_form!r} is unknown; use 'max' or 'min'")
        for lo, hi in self.i_r:
            if not 0 < lo < hi:
                raise ValueError(f"interval range ({lo}, {hi}) in i_r must satisfy 0 < lo < hi")


@dataclass(frozen=True)
class FusionConfig:
    """LS fusion (paper §2, §4.2)."""

    f_ucb: float = 2.0  # [P] eq. 3
    alpha_r: float = 0.05  # [P] eqs. 1–2
    n_lsbh: int = 10  # [P] N_LSBh
    n_lssp: int = 20  # [P] N_LSSp
    tau_lsd0: float = 20.0  # [P] eq. 4
    delta_tau_lsd: float = 0.004  # [P]
    sigma_th: float = 0.2  # [P]
    f_accel: float = 0.95  # [P] eq. 6
    max_modules: int = 20  # [P] footnote 1
    dof_configs: tuple[int, ...] = (3, 4, 5, 6, 7, 16)  # [P] Fig. 3

    def __post_init__(self) -> None:
        if not 0 < self.alpha_r <= 1:
            raise ValueError(f"alpha_r={self.alpha_r!r} must be in (0, 1]")
        for name in ("n_lsbh", "n_lssp", "max_modules"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be at least 1")
        if not 0 < self.f_accel < 1:
            raise ValueError(f"f_accel={self.f_accel!r} must be in (0, 1)")
        for d in self.dof_configs:
            if d not in DOF_NAMES:
                raise ValueError(f"unknown DoF configuration {d!r} in dof_configs")


#: Dyna-MG at the maze level: [D] algorithms.md §5 (PostActionPS, p 20, α_p 0.1, P_min 0.1, α_m 0.1)
MAZE_DYNA = DynaConfig(n_planning=20, alpha_p=0.1, p_min=0.1, alpha_m=0.1)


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
        if self.dof not in DOF_NAMES:
            known = ", ".join(map(str, DOF_NAMES))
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
                ("crawl", 0.4), ("turn-left", 0.4), ("turn-right", 0.4))),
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
