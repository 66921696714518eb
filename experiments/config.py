"""Every parameter of a run, with the paper's value as default, in one place.

Tags as in docs/algorithms.md: [P] paper, [S] SkyAI, [D] a design choice of ours (each [D] is also a
row of docs/deviations.md). Presets: ``paper`` (the defaults) and ``smoke`` (short
episodes, few of them, for tests).
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from typing import Any

from lsf.config import FusionConfig, LearnerConfig
from lsf.learners.dyna import DynaConfig
from robot.dof import DOF_CONFIGS
from robot.sim import SimConfig
from tasks.base import TaskConfig
from tasks.maze import MazeConfig
from tasks.maze_calibration import CalibrationConfig
from tasks.schedule import PAPER_SEQUENCE, ScheduleConfig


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
#: seeds 100-119, bench/results/maze-surrogate.json): p 20 pops per action, α_p 0.5, P_min 0.1,
#: α_m 0.5, θ starting at 10 (optimistic, the goal reward: the untried is tried first), maze-level
#: τ0 0.2 (δτ 0.02; optimism explores). Before: p 20, α_p 0.1, α_m 0.1, θ 0, τ0 2.
MAZE_DYNA = DynaConfig(n_planning=20, alpha_p=0.5, p_min=0.1, alpha_m=0.5, theta_init=10.0,
                       tau0=0.2)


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
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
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
        if self.schedule.mixed and self.task != "maze":
            raise ValueError("--primitive-schedule mixed chains the primitives of the "
                             "HumanoidMaze sequence: use it with the task maze")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS = ("paper", "short", "smoke")


#: The smoke preset's HumanoidMaze: every LS gets its chance in a few seconds of CPU.
SMOKE_SEQUENCE = (("crawl", 16), ("turn-left", 8), ("turn-right", 8), ("maze", 4))
#: [D] The short preset's HumanoidMaze: the paper's sequence and every paper value, with fewer
#: crawl and maze episodes (crawl 700, turns 1000 each as in the paper, maze 300), to study the
#: maze stage in three quarters of a paper run. Not a paper result. The turns were 400 each
#: until a 1000-episode turn-left run showed a turn learned only at about episode 800
#: (docs/results.md); the crawl is learned by about episode 400.
SHORT_SEQUENCE = (("crawl", 700), ("turn-left", 1000), ("turn-right", 1000), ("maze", 300))
SEQUENCES = {"paper": PAPER_SEQUENCE, "short": SHORT_SEQUENCE, "smoke": SMOKE_SEQUENCE}


def truncate_stages(stages: tuple[tuple[str, int], ...], n: int) -> tuple[tuple[str, int], ...]:
    """The stages cut to their first ``n`` episodes."""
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
                calibration=CalibrationConfig(duration_range=(0.2, 0.4)),
                final_evaluations=4),  # [D] tests: 4 final evaluations, not 10 (time)
            dyna=DynaConfig(n_planning=5, alpha_p=0.1, p_min=0.1, alpha_m=0.1),
            schedule=ScheduleConfig(chain_segment=0.15),  # 3-4 segments in a 0.5 s episode
        )
    if task == "maze":
        stages = SEQUENCES[name]
        if episodes is not None:
            stages = truncate_stages(stages, episodes)
    else:
        default = dict(SEQUENCES[name]).get(task, 1500) if not smoke else 8
        stages = ((task, default if episodes is None else episodes),)
    base.update(task=task, stages=stages, episodes=sum(n for _, n in stages))
    base.update(overrides)
    return RunConfig(**base)


# ----------------------------------------------------------------------------- resume compatibility
#: The config fields (dotted JSON paths) of checkpoint format 0, the first lsf release: a run saved
#: then has exactly these. A field added since must have an entry in LEGACY_VALUES.
FIELDS_V0 = frozenset("""
task ls dof episodes seed stages physics.step_function physics.quick_iterations learner.gamma
learner.lam learner.alpha0 learner.alpha_decay learner.alpha_min learner.alpha_form
learner.tau0_scratch learner.tau0_transfer learner.delta_tau learner.i_r learner.wf_c learner.wf_eps
learner.grad_max learner.abbreviation learner.abbreviation_scale fusion.f_ucb fusion.alpha_r
fusion.n_lsbh fusion.n_lssp fusion.tau_lsd0 fusion.delta_tau_lsd fusion.sigma_th fusion.f_accel
fusion.max_modules fusion.dof_configs tasks.start_pose tasks.max_time tasks.min_return
tasks.fall_rule tasks.fall_penalty tasks.head_penalty tasks.crawl_reward maze.L maze.inner_walls
maze.wall_thickness maze.wall_height maze.start maze.start_heading maze.goal maze.goal_radius
maze.goal_reward maze.max_time maze.bf_grid maze.bf_extent maze.sigma_xy_factor maze.n_heading
maze.sigma_h maze.subtask_durations dyna.alpha_m dyna.alpha_m_decay dyna.alpha_m_min dyna.alpha_p
dyna.alpha_p_decay dyna.alpha_p_min dyna.p_min dyna.n_planning dyna.phi_insert_min preset
""".split())

#: For every config field added after a run may have been saved: the value that reproduces the
#: behaviour from before the field existed. A run resumed or branched from a checkpoint that lacks
#: the field takes this value, never the new default.
LEGACY_VALUES: dict[str, Any] = {
    # the maze (MAZE engineer): fixed subtask durations, no stuck rule, primitives learning,
    # Dyna's θ starting at 0
    "maze.calibration.rule": "fixed",
    "maze.calibration.window": 50,
    "maze.calibration.crawl_fraction": 0.5,
    "maze.calibration.turn_angle": 0.25 * math.pi,
    "maze.calibration.duration_range": [1.0, 8.0],
    "maze.primitives": "learning",
    "maze.stuck_rule": "none",
    "maze.stuck_time": 30.0,
    "maze.stuck_distance": 0.05,
    "maze.stuck_angle": 0.35,
    "maze.flip_z": 0.5,
    "dyna.theta_init": 0.0,
    "dyna.tau0": None,
    "dyna.tau_decay": None,
    "tasks.turn_abbreviation_scale": 1.0,
    # greedy evaluations (issue 18): the fixed start, 3 final evaluations, 2 of 3 a success
    "maze.eval_every": 25,
    "maze.eval_episodes": 3,
    "maze.final_evaluations": 3,
    "maze.eval_start_radius": 0.0,
    "maze.eval_start_heading": 0.0,
    "maze.success_fraction": 2 / 3,
    # the primitive schedule (issue 19): the paper's sequential one
    "schedule.primitive_schedule": "sequential",
    "schedule.mixed_share": 0.25,
    "schedule.chain_segment": 2.0,
}

#: Fields that the CLI sets and that must match for --resume (the rest is the run's own).
IDENTITY_FIELDS = ("task", "ls", "dof", "seed", "preset", "physics.step_function",
                   "physics.quick_iterations")

#: Config sections that shape only the maze stage: a --branch taken before the maze may change them.
MAZE_ONLY_SECTIONS = ("maze", "dyna")

#: Fields (or whole sections) that shape only some tasks (besides MAZE_ONLY_SECTIONS): a --branch
#: taken before every stage of those tasks may change them. The schedule shapes no episode
#: before the turn-left stage's (the first stage has no chained episodes).
TASK_SCOPED_FIELDS: dict[str, tuple[str, ...]] = {
    "tasks.turn_abbreviation_scale": ("turn-left", "turn-right"),
    "schedule": ("turn-left", "turn-right"),
}

#: Sections a --branch takes from its source unless its options set them (the maze-only
#: sections and the primitive schedule): a branch compares no other settings by accident.
SOURCE_SECTIONS = (*MAZE_ONLY_SECTIONS, "schedule")


def leaf_paths(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{dotted path: value} of a nested config dict."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(leaf_paths(v, path))
        else:
            out[path] = v
    return out


def with_legacy_values(saved: dict[str, Any]) -> dict[str, Any]:
    """``saved`` (a config dict of any lsf release) with every field added since filled with
    its LEGACY_VALUES entry."""
    out = json.loads(json.dumps(saved))
    have = leaf_paths(out)
    for path, value in LEGACY_VALUES.items():
        if path in have:
            continue
        *parents, leaf = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = json.loads(json.dumps(value))
    return out


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _build(cls: type, d: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue  # the class default
        t = hints[f.name]
        v = d[f.name]
        kwargs[f.name] = _build(typing.cast(type, t), v) if dataclasses.is_dataclass(t) \
            else _tuples(v)
    return cls(**kwargs)


def config_from_dict(d: dict[str, Any]) -> RunConfig:
    """The RunConfig of a saved config dict (the JSON of ``RunConfig.to_dict``): fields it
    lacks take LEGACY_VALUES, then the defaults. ValueError if it holds an unknown field."""
    full = with_legacy_values(d)
    known = leaf_paths(json.loads(json.dumps(RunConfig().to_dict())))
    unknown = sorted(set(leaf_paths(full)) - set(known))
    if unknown:
        raise ValueError(f"the saved config has fields this lsf does not know: "
                         f"{', '.join(unknown[:3])}; update lsf")
    return typing.cast(RunConfig, _build(RunConfig, full))
