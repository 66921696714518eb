"""UCB-Boltzmann selection of a behavior module (paper §2.3, eq. 4; docs/algorithms.md §6.2–6.3).

    π(B) ∝ exp(R_UCB(B) / τ_lsd) = exp((R_UCB(B) − max_B' R_UCB(B')) / τ_lsd)      (eq. 4)
    τ_lsd = τ_lsd0 exp(−δ_τlsd n_T)

with n_T the **per-task** 0-based episode counter (docs/algorithms.md §8-A2). The temperature is
absolute, so it is to be matched by the reward scale, not rescaled (A15). The module cap
(paper footnote 1) removes the module of minimum UCB other than B_next (``lowest_ucb_except``).
"""

from __future__ import annotations

import math

import numpy as np

from lsf.learners.approximator import boltzmann_index, boltzmann_probabilities


def tau_lsd(n_t: int, tau_lsd0: float, delta: float) -> float:
    """τ_lsd = τ_lsd0 exp(−δ_τlsd n_T) (paper §2.3, eq. 4), n_T the task's episode counter (A2)."""
    if n_t < 0:
        raise ValueError(f"episode counter n_t={n_t!r} must be non-negative")
    return tau_lsd0 * math.exp(-delta * n_t)


def _as_ucbs(ucbs: np.ndarray | list[float]) -> np.ndarray:
    u = np.asarray(ucbs, dtype=float)
    if u.ndim != 1 or u.size == 0:
        raise ValueError(f"ucbs must be a non-empty 1-D sequence, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"ucbs must be finite, got {u}")
    return u


def ucb_boltzmann_probabilities(ucbs: np.ndarray | list[float], tau: float) -> np.ndarray:
    """π(B) ∝ exp((R_UCB(B) − max R_UCB)/τ_lsd) (eq. 4); τ_lsd <= 0 (e.g. an underflowed
    schedule) gives the greedy distribution, uniform over the maximisers."""
    return boltzmann_probabilities(_as_ucbs(ucbs), tau)


def select(
    ucbs: np.ndarray | list[float], tau: float, rng: np.random.Generator
) -> tuple[int, np.ndarray]:
    """Draw B_next ~ π (eq. 4) with one uniform of ``rng``; returns (index, π)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
    u = _as_ucbs(ucbs)
    index = boltzmann_index(u, tau, rng)
    return index, boltzmann_probabilities(u, tau)


def lowest_ucb_except(ucbs: np.ndarray | list[float], keep_index: int) -> int:
    """Index of the module to remove when |B_T| exceeds the cap (paper footnote 1): the minimum
    R_UCB among all modules except ``keep_index`` (B_next); ties go to the lowest index."""
    u = _as_ucbs(ucbs)
    if not 0 <= keep_index < u.size:
        raise IndexError(f"keep_index={keep_index!r} out of range for {u.size} modules")
    if u.size < 2:
        raise ValueError("no module to remove: only B_next remains")
    others = np.delete(np.arange(u.size), keep_index)
    return int(others[np.argmin(u[others])])  # argmin: first (lowest) index among ties
