"""Calibrated subtask durations of the maze (docs/maze.md §5).

The maze's high-level actions are the learned crawl, turn-left and turn-right, each run for a
fixed time T_sub. §5 asks for T_crawl ≈ the time of half a BF position spacing and T_turn ≈ the
time of 45° (one of the 8 heading BFs). When LS-hierarchy builds H, the subtasks' own recorded
performance over their recent episodes gives those times:

- speed v = median over the episodes of the path speed [m/s] (from the recorded displacement
  along the episode's start heading and its heading change: :func:`episode_rates`);
- turn rate ω = median of heading change / duration [rad/s], signed (+ = left).

T_crawl = crawl_distance / v and T_turn = turn_angle / (±ω), each clamped to ``duration_range``
(primitives that barely move, or turn the wrong way, get the upper end, never an absurd time).
The durations are fixed for the rest of the run (one H, one set of durations).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

CALIBRATION_RULES = ("calibrated", "fixed")


@dataclass(frozen=True)
class CalibrationConfig:
    """[D] docs/maze.md §5: how the subtask durations are set (docs/deviations.md).

    ``rule`` "calibrated": from the subtasks' recent episodes when H is built; "fixed": the
    durations of ``MazeConfig.subtask_durations`` (the behaviour before calibration existed).
    """

    rule: str = "calibrated"
    window: int = 50  # the subtask's last 50 episodes (any module)
    crawl_fraction: float = 0.5  # one crawl ≈ half the BF position spacing (§5)
    turn_angle: float = 0.25 * math.pi  # one turn ≈ 45°, one heading BF of 8 (§5)
    duration_range: tuple[float, float] = (1.0, 8.0)  # [s] clamp

    def __post_init__(self) -> None:
        if self.rule not in CALIBRATION_RULES:
            raise ValueError(f"calibration rule={self.rule!r} is unknown; use one of: "
                             + ", ".join(CALIBRATION_RULES))
        lo, hi = self.duration_range
        if not 0 < lo <= hi:
            raise ValueError(f"duration_range={self.duration_range!r} needs 0 < low <= high")
        if self.window < 1:
            raise ValueError(f"calibration window={self.window!r} must be at least 1")


@dataclass(frozen=True)
class SubtaskFigures:
    """A subtask's recorded performance: medians over its last ``episodes`` episodes."""

    task: str
    episodes: int
    speed: float  # [m/s] displacement along the start heading per second
    turn_rate: float  # [rad/s] heading change per second, + = left

    def as_row(self) -> dict[str, float | int | str]:
        return {"task": self.task, "episodes": self.episodes, "speed": self.speed,
                "turn_rate": self.turn_rate}


def episode_rates(
    durations: Sequence[float] | np.ndarray,
    displacements: Sequence[float] | np.ndarray,
    turns: Sequence[float] | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per episode of positive duration: the speed along the path and the turn rate.

    The recorded displacement is along the episode's start heading; on an arc of constant
    speed v and rate ω it is v sin(ωT)/ω, so the path speed is displacement·ω/sin(ωT) for
    |ωT| < 2.5 rad (beyond, the chord says too little: displacement/T is kept)."""
    t = np.asarray(durations, dtype=float)
    ok = t > 0
    t = t[ok]
    d = np.asarray(displacements, dtype=float)[ok]
    turn = np.asarray(turns, dtype=float)[ok]
    arc = (np.abs(turn) > 1e-6) & (np.abs(turn) < 2.5)
    factor = np.ones_like(t)
    factor[arc] = turn[arc] / np.sin(turn[arc])
    return d * factor / t, turn / t


def subtask_figures(
    task: str,
    durations: Sequence[float],
    displacements: Sequence[float],
    turns: Sequence[float],
) -> SubtaskFigures:
    """Medians of :func:`episode_rates` over the episodes of positive duration."""
    v, w = episode_rates(durations, displacements, turns)
    if v.size == 0:
        return SubtaskFigures(task, 0, 0.0, 0.0)
    return SubtaskFigures(task, int(v.size), float(np.median(v)), float(np.median(w)))


@dataclass(frozen=True)
class Calibration:
    """One subtask's duration and the figures it came from."""

    task: str
    duration: float  # [s]
    target: str  # what one action should achieve, e.g. "0.200 m" or "45.0 deg"
    figure: float  # the speed [m/s] or turn rate [rad/s] it was computed from
    clamped: bool
    episodes: int  # how many episodes the figure is the median of

    def as_row(self) -> dict[str, float | int | str | bool]:
        return {"task": self.task, "duration": self.duration, "target": self.target,
                "figure": self.figure, "clamped": self.clamped, "episodes": self.episodes}


def _clamp(t: float, lo: float, hi: float) -> tuple[float, bool]:
    if not math.isfinite(t) or t > hi:
        return hi, True
    if t < lo:
        return lo, True
    return t, False


def calibrate(
    cfg: CalibrationConfig,
    bf_spacing: float,
    figures: Mapping[str, SubtaskFigures],
    fixed: Mapping[str, float],
) -> list[Calibration]:
    """The duration of every subtask in ``fixed`` (the configured durations, by task name).

    "crawl" moves ``crawl_fraction × bf_spacing``, "turn-left"/"turn-right" turn ``turn_angle``
    (left +, right −); a subtask without figures, or any other name, or the rule "fixed",
    keeps its configured duration."""
    lo, hi = cfg.duration_range
    out = []
    for task, t_fixed in fixed.items():
        fig = figures.get(task)
        if cfg.rule == "fixed" or fig is None or fig.episodes == 0 or task not in (
                "crawl", "turn-left", "turn-right"):
            out.append(Calibration(task, float(t_fixed), "configured", math.nan, False,
                                   0 if fig is None else fig.episodes))
            continue
        if task == "crawl":
            dist = cfg.crawl_fraction * bf_spacing
            rate, target = fig.speed, f"{dist:.3f} m"
            t = dist / rate if rate > 0 else math.inf
        else:
            rate = fig.turn_rate if task == "turn-left" else -fig.turn_rate
            target = f"{math.degrees(cfg.turn_angle):.1f} deg"
            t = cfg.turn_angle / rate if rate > 0 else math.inf
        t, clamped = _clamp(t, lo, hi)
        out.append(Calibration(task, t, target, rate, clamped, fig.episodes))
    return out
