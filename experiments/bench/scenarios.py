"""The simulator benchmark's scenarios: per-control-step PD targets, pure functions of a seed.

"lying" holds the lying pose; "flailing" reaches a new uniform random target every 0.1 s;
"crawling" alternates two hand-made crawling-like postures (experiments/bench/sim.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from robot.model import HUMANOID, Model

SCENARIOS = ("lying", "flailing", "crawling")

FLAIL_PERIOD = 0.1  # s between random targets
FLAIL_SHRINK = 0.2  # targets uniform within the joint limits shrunk by 20 %
FLAIL_UNLIMITED = 1.0  # rad: range of the unlimited ankles
CRAWL_HOLD = (0.25, 0.5)  # s per posture, uniform

# Two hand-made crawling-like postures: changes from the lying pose, {joint index: angle}.
# "tuck": arms pulled back under the shoulders, knees drawn up under the belly;
# "reach": arms stretched forward, legs stretched back.
CRAWL_TUCK = {1: 1.4, 4: 1.4, 3: 1.0, 6: 1.0, 8: 1.2, 13: 1.2, 9: -2.0, 14: -2.0, 10: 0.8, 15: 0.8}
CRAWL_REACH = {
    1: 2.8, 4: 2.8, 3: 0.1, 6: 0.1, 8: -0.3, 13: -0.3, 9: -0.2, 14: -0.2, 10: 0.1, 15: 0.1,
}



def _lying_q(model: Model) -> np.ndarray:
    return np.array(model.pose("lying").q, dtype=float)


def cubic(q0: np.ndarray, q_trg: np.ndarray, n: int) -> np.ndarray:
    """(n, d) samples of q_trg + (q0 - q_trg)(1 - t/T)^3 at t = 0, T/n, ..., (n-1)T/n."""
    s = (1.0 - np.arange(n) / n) ** 3
    return q_trg[None, :] + (q0 - q_trg)[None, :] * s[:, None]


def _segments(
    q0: np.ndarray, goals: Sequence[np.ndarray], lengths: Sequence[int], n: int
) -> np.ndarray:
    """Cubic transitions from q0 through ``goals``, ``lengths`` control steps each; n rows."""
    rows, q = [], q0
    for goal, k in zip(goals, lengths, strict=True):
        rows.append(cubic(q, goal, k))
        q = goal
    return np.concatenate(rows)[:n]


def flail_range(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """Per joint (lo, hi) of the random flailing targets."""
    lo, hi = [], []
    for j in model.joints:
        if j.lo is None:
            lo.append(-FLAIL_UNLIMITED)
            hi.append(FLAIL_UNLIMITED)
        else:
            assert j.hi is not None  # a limited joint has both limits
            margin = 0.5 * FLAIL_SHRINK * (j.hi - j.lo)
            lo.append(j.lo + margin)
            hi.append(j.hi - margin)
    return np.array(lo), np.array(hi)


def lying_targets(n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """PD holds the lying pose."""
    del seed
    return np.tile(_lying_q(model), (n_control, 1))


def flailing_targets(n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """From the lying pose, a new uniform random target every 0.1 s, reached by a cubic."""
    rng = np.random.default_rng(seed)
    k = round(FLAIL_PERIOD / model.control_step)
    n_seg = -(-n_control // k)
    lo, hi = flail_range(model)
    goals = [rng.uniform(lo, hi) for _ in range(n_seg)]
    return _segments(_lying_q(model), goals, [k] * n_seg, n_control)


def crawl_postures(model: Model = HUMANOID) -> tuple[np.ndarray, np.ndarray]:
    tuck, reach = _lying_q(model), _lying_q(model)
    for i, v in CRAWL_TUCK.items():
        tuck[i] = v
    for i, v in CRAWL_REACH.items():
        reach[i] = v
    return tuck, reach


def crawling_targets(n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """From the lying pose, tuck and reach alternately, each held 0.25-0.5 s, cubic transitions."""
    rng = np.random.default_rng(seed)
    postures = crawl_postures(model)
    goals: list[np.ndarray] = []
    lengths: list[int] = []
    total = 0
    while total < n_control:
        k = max(1, round(rng.uniform(*CRAWL_HOLD) / model.control_step))
        goals.append(postures[len(goals) % 2])
        lengths.append(k)
        total += k
    return _segments(_lying_q(model), goals, lengths, n_control)


GENERATORS: dict[str, Callable[[int, int, Model], np.ndarray]] = {
    "lying": lying_targets,
    "flailing": flailing_targets,
    "crawling": crawling_targets,
}


def scenario_targets(name: str, n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """(n_control, 17) float64 PD targets of scenario ``name``."""
    if name not in GENERATORS:
        raise ValueError(f"unknown scenario {name!r}; use one of: {', '.join(SCENARIOS)}")
    return np.ascontiguousarray(GENERATORS[name](n_control, seed, model), dtype=np.float64)
