"""The configuration of the learners and of LS fusion, beside the code it configures.

Tags as in docs/algorithms.md: [P] paper, [S] SkyAI, [D] a design choice of ours (each [D] is also a
row of docs/deviations.md). The run configuration that composes these
(``experiments.config.RunConfig``) keeps them under its ``learner`` and ``fusion`` keys;
Dyna-MG's configuration is :class:`lsf.learners.dyna.DynaConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot.dof import DOF_CONFIGS


@dataclass(frozen=True)
class LearnerConfig:
    """WF-DCOB with Peng's Q(λ) (paper §4.2, docs/algorithms.md §2–4)."""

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
            if d not in DOF_CONFIGS:
                raise ValueError(f"unknown DoF configuration {d!r} in dof_configs")
