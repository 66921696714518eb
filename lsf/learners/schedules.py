"""Step-size and temperature schedules of the learners, as functions of an episode count N.

N is always the learner's (behavior module's) own count of completed episodes (docs/algorithms.md
§8-A3), 0 during its first episode.
"""

from __future__ import annotations

import math
from typing import Literal

AlphaForm = Literal["max", "min"]


def alpha_schedule(
    n: int,
    alpha0: float = 0.3,
    decay: float = 0.002,
    alpha_min: float = 0.05,
    form: AlphaForm = "max",
) -> float:
    """Q(lambda) step size (docs/algorithms.md §4, §8-A1).

    ``form="max"`` (default, SkyAI): clamp(alpha0 e^{-decay N}, alpha_min, alpha0), i.e.
    max(alpha_min, alpha0 e^{-decay N}). ``form="min"``: the paper's printed
    min(alpha_min, alpha0 e^{-decay N}).
    """
    a = alpha0 * math.exp(-decay * n)
    if form == "max":
        return max(alpha_min, a)
    if form == "min":
        return min(alpha_min, a)
    raise ValueError(f"unknown alpha form {form!r}")


def tau_schedule(n: int, tau0: float = 2.0, tau_decay: float = 0.02) -> float:
    """Boltzmann temperature tau = tau0 e^{-delta_tau N} (§3 Exploration, P §4.2)."""
    return tau0 * math.exp(-tau_decay * n)


def clamped_exp_schedule(n: int, base: float, decay: float, lo: float, hi: float) -> float:
    """clamp(base e^{-decay N}, lo, hi): Dyna's model and planning rates alpha_m, alpha_p (§5)."""
    return min(hi, max(lo, base * math.exp(-decay * n)))
