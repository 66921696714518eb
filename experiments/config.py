"""Every parameter of a run, with the paper's value as default, in one place.

Tags as in algorithms.md: [P] paper, [S] SkyAI, [D] a design choice of ours (each [D] is also a
row of the README's "Deviations" table). Presets: ``paper`` (the defaults) and ``smoke`` (short
episodes, few of them, for tests).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from robot.dof import DOF_NAMES
from robot.sim import SimConfig
from tasks.base import TaskConfig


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


@dataclass(frozen=True)
class RunConfig:
    task: str = "crawl"
    ls: str = "fusion"  # "fusion", or a single LS ("scratch") for the single-LS agent
    dof: int = 3  # single-LS agent only
    episodes: int = 1500
    seed: int = 0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    tasks: TaskConfig = field(default_factory=TaskConfig)
    preset: str = "paper"

    def __post_init__(self) -> None:
        if self.dof not in DOF_NAMES:
            known = ", ".join(map(str, DOF_NAMES))
            raise ValueError(f"unknown DoF configuration {self.dof!r}; use one of: {known}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r} must be a non-negative integer")
        if self.episodes < 1:
            raise ValueError(f"episodes={self.episodes!r} must be at least 1")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS = ("paper", "smoke")


def preset(name: str, **overrides: Any) -> RunConfig:
    """A named preset with overrides (top-level fields only)."""
    if name == "paper":
        return RunConfig(preset="paper", **overrides)
    if name == "smoke":
        base: dict[str, Any] = {
            "episodes": 4,
            "tasks": TaskConfig(max_time=1.0),
            "preset": "smoke",
        }
        base.update(overrides)
        return RunConfig(**base)
    raise ValueError(f"unknown preset {name!r}; use one of: {', '.join(PRESETS)}")
