"""Reward statistics of a behavior module (paper §2.2, eqs. 1–3; docs/algorithms.md §6.2).

The per-episode evaluation R = Σ_t r_t / T (``episode_R``) is used **for selection only**
(docs/algorithms.md §8-A14): it feeds these statistics, the UCB of eq. 3 and the "trained enough"
test of the transfer LSs. The learners themselves learn from the ordinary reward r_t.

After every episode of a module B (Algorithm 1, line 15; A4):

    R̄  ← α_R R  + (1 − α_R) R̄          (eq. 1)
    R̄² ← α_R R² + (1 − α_R) R̄²         (eq. 2)
    σ̄  = sqrt(max(0, R̄² − R̄·R̄))
    σ_max ← max(σ_max, σ̄)               (running maximum over the module's life, A4)

UCB(B) = R̄ + f_UCB σ̄ (eq. 3). Initialization (§6.2, A5): LS-scratch and LS-planning modules
start from zero (``RewardStats.zero()``); LS-accel and LS-free modules copy R̄, R̄² and σ_max
from their source (``source.copy()``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np


def episode_R(sum_r: float, T: float) -> float:
    """R = Σ_t r_t / T (paper §2.2), T the episode duration; 0.0 for an empty episode (T = 0).

    Selection only (docs/algorithms.md §8-A14): the learners use the ordinary reward.
    """
    if T < 0.0:
        raise ValueError(f"episode duration T={T!r} must be non-negative")
    if T == 0.0:
        return 0.0
    return float(sum_r) / float(T)


@dataclass
class RewardStats:
    """R̄ (``r_mean``), R̄² (``r2_mean``), σ̄_max (``sigma_max``) and the number ``n`` of
    episodes observed (bookkeeping only; no formula uses it)."""

    r_mean: float = 0.0  # R̄, eq. 1
    r2_mean: float = 0.0  # R̄², eq. 2
    sigma_max: float = 0.0  # σ̄_max, running maximum of σ̄ (A4)
    n: int = 0  # episodes observed

    @classmethod
    def zero(cls) -> RewardStats:
        """Statistics of a new LS-scratch or LS-planning module: all 0, so UCB = 0 (§6.2)."""
        return cls()

    def copy(self) -> RewardStats:
        """An independent copy (R̄, R̄², σ_max and n) for LS-accel / LS-free children (A5)."""
        return dataclasses.replace(self)

    @property
    def sigma(self) -> float:
        """σ̄ = sqrt(max(0, R̄² − R̄·R̄)) (paper §2.2; the max guards against rounding below 0)."""
        return math.sqrt(max(0.0, self.r2_mean - self.r_mean * self.r_mean))

    def update(self, R: float, alpha_r: float) -> None:
        """Fold in one episode's R (eqs. 1–2), then σ_max ← max(σ_max, σ̄) (A4)."""
        if not 0.0 < alpha_r <= 1.0:
            raise ValueError(f"alpha_r={alpha_r!r} must be in (0, 1]")
        R = float(R)
        if not math.isfinite(R):
            raise ValueError(f"R={R!r} must be finite")
        self.r_mean = alpha_r * R + (1.0 - alpha_r) * self.r_mean  # eq. 1
        self.r2_mean = alpha_r * R * R + (1.0 - alpha_r) * self.r2_mean  # eq. 2
        self.sigma_max = max(self.sigma_max, self.sigma)  # A4
        self.n += 1

    def ucb(self, f_ucb: float) -> float:
        """R_UCB = R̄ + f_UCB σ̄ (eq. 3)."""
        return self.r_mean + f_ucb * self.sigma

    def trained_enough(self, sigma_th: float) -> bool:
        """σ_max > 0 and σ̄/σ_max < σ_th (paper §3.2 condition (2); docs/algorithms.md §6.2, A4)."""
        return self.sigma_max > 0.0 and self.sigma / self.sigma_max < sigma_th

    def state_dict(self) -> dict[str, np.ndarray]:
        """The four fields as 0-d numpy arrays."""
        return {
            "r_mean": np.array(self.r_mean, dtype=float),
            "r2_mean": np.array(self.r2_mean, dtype=float),
            "sigma_max": np.array(self.sigma_max, dtype=float),
            "n": np.array(self.n, dtype=np.int64),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.r_mean = float(state["r_mean"])
        self.r2_mean = float(state["r2_mean"])
        self.sigma_max = float(state["sigma_max"])
        self.n = int(state["n"])
