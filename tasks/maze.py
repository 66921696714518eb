"""The maze task of HumanoidMaze (paper §4): reach the goal, crawling and turning.

Known [P]: reward 10 at the goal, which ends the episode; the high-level actions are the learned
crawl, turn-left and turn-right, learned at the maze level by LS-planning (Dyna) on the action
space built by LS-hierarchy. Everything else is a design choice of algorithms.md §7 [D], all in
:class:`MazeConfig`: the arena (SkyAI def-walls map 3 scaled to L = 1 m), start and goal, the
300 s time-out, the state (x, y, cos ψ, sin ψ), Dyna's 5×5×8 BFs and the subtask durations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot.model import HUMANOID, Model, Pose
from robot.sim import Simulator, StepReward, quat_to_rot, rot_to_quat
from tasks.base import Task

Segment = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class MazeConfig:
    """Every maze parameter; all [D] (algorithms.md §7), in the README's Deviations table."""

    L: float = 1.0  # arena half-width [m]: walls on the square [-L, L]^2  # noqa: N815
    #: def-walls map 3 in unit coordinates (× L): one slanted inner wall
    inner_walls: tuple[Segment, ...] = (((-0.1, 1.0), (0.1, -0.2)),)
    wall_thickness: float = 0.02  # [m] (def-walls: 0.02·S/5; thicker so no link slips through)
    wall_height: float = 0.2  # [m] (def-walls: 1.0·S/5 with S = 5L... scaled: 0.2 m)
    start: tuple[float, float] = (-0.5, 0.5)  # × L, lying prone
    start_heading: float = -0.5 * math.pi  # ψ at the start: heading −y
    goal: tuple[float, float] = (0.5, 0.5)  # × L
    goal_radius: float = 0.2  # × L
    goal_reward: float = 10.0  # [P]
    max_time: float = 300.0  # [s] time-out (bootstraps, A9)
    bf_grid: int = 5  # 5×5 position centres ...
    bf_extent: float = 0.8  # ... on [-0.8L, 0.8L]^2
    sigma_xy_factor: float = 0.4  # σ_xy = 0.4 × spacing
    n_heading: int = 8  # heading centres (cos, sin) on the unit circle
    sigma_h: float = 0.3
    #: subtask durations T_sub [s] (starting values of §7; keep fixed within a run)
    subtask_durations: tuple[tuple[str, float], ...] = (
        ("crawl", 3.0), ("turn-left", 3.0), ("turn-right", 3.0))

    def subtask_duration(self, name: str) -> float:
        for task, t in self.subtask_durations:
            if task == name:
                return t
        raise ValueError(f"no maze subtask duration for {name!r}")


def wall_segments(cfg: MazeConfig) -> list[Segment]:
    """The outer square and the inner walls, in metres."""
    s = cfg.L
    corners = [(-s, -s), (s, -s), (s, s), (-s, s)]
    outer = [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    inner = [((x1 * s, y1 * s), (x2 * s, y2 * s)) for (x1, y1), (x2, y2) in cfg.inner_walls]
    return outer + inner


def wall_boxes(cfg: MazeConfig) -> tuple[tuple[float, ...], ...]:
    """Static ODE boxes (cx, cy, cz, lx, ly, lz, yaw), one per segment (as SkyAI def-walls)."""
    boxes = []
    for (x1, y1), (x2, y2) in wall_segments(cfg):
        length = math.hypot(x2 - x1, y2 - y1)
        boxes.append(((x1 + x2) / 2, (y1 + y2) / 2, cfg.wall_height / 2,
                      length + cfg.wall_thickness, cfg.wall_thickness, cfg.wall_height,
                      math.atan2(y2 - y1, x2 - x1)))
    return tuple(boxes)


def placed_pose(pose: Pose, xy: tuple[float, float], heading: float) -> Pose:
    """``pose`` turned about z so that its heading becomes ``heading`` and moved to ``xy``.

    The heading is ψ = atan2(R12, R02), the floor projection of the torso's z axis."""
    r = quat_to_rot(np.asarray(pose.base_quat) / np.linalg.norm(pose.base_quat))
    yaw = heading - math.atan2(r[1, 2], r[0, 2])
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = rz @ np.asarray(pose.base_pos)
    return Pose(f"{pose.name}@maze", (xy[0] + p[0], xy[1] + p[1], p[2]),
                rot_to_quat(rz @ r), pose.q)


def maze_state(sim: Simulator) -> np.ndarray:
    """X_maze = (x, y, cos ψ, sin ψ) of the base (§7: yaw is needed for a Markov maze)."""
    p, _ = sim.base_pose()
    psi = sim.heading()
    return np.array([p[0], p[1], math.cos(psi), math.sin(psi)])


def bf_layout(cfg: MazeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Dyna's BFs of X_maze: 5×5 position centres × 8 heading centres (200), and the one
    diagonal of widths σ they share (§7). LS-planning makes them an NGnet."""
    ext = cfg.bf_extent * cfg.L
    xs = np.linspace(-ext, ext, cfg.bf_grid)
    spacing = xs[1] - xs[0]
    ang = 2 * math.pi * np.arange(cfg.n_heading) / cfg.n_heading
    gx, gy, ga = np.meshgrid(xs, xs, ang, indexing="ij")
    mu = np.stack([gx.ravel(), gy.ravel(), np.cos(ga).ravel(), np.sin(ga).ravel()], axis=1)
    sig = np.array([cfg.sigma_xy_factor * spacing] * 2 + [cfg.sigma_h] * 2)
    return mu, sig


@dataclass
class Maze(Task):
    name: str = "maze"
    category: str = "maze"
    subtask_category: str | None = "locomotion"  # [D] A12: H is built from this category
    maze: MazeConfig = field(default_factory=MazeConfig)
    model: Model = HUMANOID
    x_space: str = "maze"  # X_maze, LS-planning's state space (lsf.protocols.PlanningTask)
    observe_state = staticmethod(maze_state)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.walls = wall_boxes(self.maze)
        self.segments = wall_segments(self.maze)
        m = self.maze
        self.start_pose = placed_pose(self.model.pose(self.config.start_pose),
                                      (m.start[0] * m.L, m.start[1] * m.L), m.start_heading)
        self.goal_xy = np.array(m.goal) * m.L

    def start(self, sim: Simulator) -> None:
        sim.reset(self.start_pose, walls=self.walls)
        self.attach(sim)

    def make_step_reward(self, sim: Simulator) -> Callable[[], None]:
        def on_step() -> None:  # the maze rewards only the goal, at action boundaries
            return None

        return StepReward(on_step, "none", self._acc)  # nothing for the compiled loop to add

    def at_goal(self, sim: Simulator) -> bool:
        p, _ = sim.base_pose()
        return float(np.hypot(*(p[:2] - self.goal_xy))) < self.maze.goal_radius * self.maze.L

    def goal_reward(self, sim: Simulator) -> float:
        """The maze reward of a finished high-level action: 10 if the goal is reached [P]."""
        r = self.maze.goal_reward if self.at_goal(sim) else 0.0
        self.sum_r += r
        return r

    def state_bf_layout(self) -> tuple[np.ndarray, np.ndarray]:
        return bf_layout(self.maze)

    def subtask_duration(self, name: str) -> float:
        return self.maze.subtask_duration(name)

    def done(self, sim: Simulator) -> tuple[bool, bool]:
        if self.at_goal(sim):
            return True, True
        return sim.time - self.t_start > self.maze.max_time, False

