"""`lsf compare`'s statistics over seeds, per agent.

:func:`summarise` gives, per agent, over its seeds:

- ``final_R_mean``: the mean over seeds of each seed's mean R over its last ``final`` (100)
  episodes; ``final_R_ci95``: a 95 % confidence interval of it across seeds, a percentile
  bootstrap of the seeds from :data:`BOOTSTRAP_FROM` (5) seeds on, Student's t below that
  (``ci_method`` says which; none with one seed);
- ``iqm``: the interquartile mean (25 % trimmed on each side) of all final-window R values of all
  seeds;
- ``episodes_to_threshold``: episodes until the ``window`` (20)-episode moving mean of the
  seed-mean R first exceeds the threshold (default: half the best agent's ``final_R_mean``),
  counted from the first full window; None if it never does; per seed as well.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.compare.agents import CompareError
from experiments.compare.curves import Curves

FINAL = 100  # episodes of the final window
WINDOW = 20  # episodes of the moving mean (threshold, figure)
BOOTSTRAP_FROM = 5  # seeds from which the band and the CI are bootstrapped
BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0  # the bootstrap's own generator: the same files give the same figures


def moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` episodes along the last axis: entry e averages episodes
    e-window+1 … e (fewer at the start); same shape as ``x``."""
    x = np.asarray(x, dtype=float)
    c = np.cumsum(x, axis=-1)
    out = c.copy()
    out[..., window:] = c[..., window:] - c[..., :-window]
    counts = np.minimum(np.arange(1, x.shape[-1] + 1), window)
    return out / counts


def bootstrap_ci(samples: np.ndarray, n_boot: int = BOOTSTRAP_SAMPLES,
                 seed: int = BOOTSTRAP_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Percentile 95 % bootstrap CI of the mean over axis 0 (seeds), for every column."""
    samples = np.asarray(samples, dtype=float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(samples), size=(n_boot, len(samples)))
    means = samples[idx].mean(axis=1)
    return np.percentile(means, 2.5, axis=0), np.percentile(means, 97.5, axis=0)


def mean_ci(values: np.ndarray) -> tuple[list[float] | None, str]:
    """95 % CI of the mean of per-seed values, and how it was made."""
    values = np.asarray(values, dtype=float)
    n = len(values)
    if n < 2:
        return None, "none (one seed)"
    if n >= BOOTSTRAP_FROM:
        lo, hi = bootstrap_ci(values[:, None])
        return [float(lo[0]), float(hi[0])], f"percentile bootstrap over {n} seeds"
    from scipy import stats

    half = float(stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n))
    m = float(values.mean())
    return [m - half, m + half], f"Student's t over {n} seeds"


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed on each side)."""
    from scipy import stats

    return float(stats.trim_mean(np.ravel(values), 0.25))


def episodes_to(R: np.ndarray, threshold: float, window: int = WINDOW) -> int | None:
    """Episodes until the ``window``-episode moving mean of ``R`` first exceeds ``threshold``
    (a count: the episode at the window's end, 1-based), None if it never does. The moving
    mean starts once ``window`` episodes exist (all of them, in a shorter run)."""
    R = np.asarray(R, dtype=float)
    w = min(window, len(R))
    smooth = moving_mean(R, w)[w - 1:]
    hit = np.nonzero(smooth > threshold)[0]
    return int(hit[0]) + w if len(hit) else None


def summarise(curves: Sequence[Curves], shared: dict[str, Any], threshold: float | None = None,
              final: int = FINAL, window: int = WINDOW) -> dict[str, Any]:
    """The comparison table (see the module docstring), as a JSON-ready dict."""
    if final < 1 or window < 1:
        raise CompareError(f"--final {final} and --window {window} must be at least 1")
    agents: dict[str, dict[str, Any]] = {}
    for c in curves:
        tail = c.R[:, -final:]
        per_seed = tail.mean(axis=1)
        ci, how = mean_ci(per_seed)
        agents[c.agent] = {"final_R_mean": float(per_seed.mean()), "final_R_ci95": ci,
                           "ci_method": how, "iqm": iqm(tail),
                           "final_R_per_seed": per_seed.tolist()}
    if threshold is None:
        threshold = 0.5 * max(a["final_R_mean"] for a in agents.values())
    for c in curves:
        a = agents[c.agent]
        a["episodes_to_threshold"] = episodes_to(c.R.mean(axis=0), threshold, window)
        a["episodes_to_threshold_per_seed"] = [episodes_to(r, threshold, window) for r in c.R]
    episodes = int(curves[0].R.shape[1]) if curves else 0
    return {
        "task": shared.get("task"),
        "agents": agents,
        "seeds": sorted({s for c in curves for s in c.seeds}),
        "episodes": episodes,
        "step_function": shared.get("physics", {}).get("step_function"),
        "preset": shared.get("preset"),
        "threshold": threshold,
        "final_window": min(final, episodes),
        "moving_mean_window": window,
    }
