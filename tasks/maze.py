"""The maze task of HumanoidMaze (paper §4): reach the goal, crawling and turning.

Known [P]: reward 10 at the goal, which ends the episode; the high-level actions are the learned
crawl, turn-left and turn-right, learned at the maze level by LS-planning (Dyna) on the action
space built by LS-hierarchy. Everything else is a design choice of docs/maze.md [D], all in
:class:`MazeConfig`: the arena (SkyAI def-walls map 3 scaled to L = 1 m), start and goal, the
time-out, the state (x, y, cos ψ, sin ψ), Dyna's 5×5×8 BFs and the subtask durations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot.model import HUMANOID, Model, Pose
from robot.sim import Simulator, StepReward, quat_to_rot, rot_to_quat
from tasks.base import Task
from tasks.maze_calibration import Calibration, CalibrationConfig, calibrate, subtask_figures

Segment = tuple[tuple[float, float], tuple[float, float]]
#: [D] how the primitives serve as maze actions: (learn, re-select) of each mode
PRIMITIVE_MODES = {"learning": (True, True), "frozen": (False, False),
                   "fixed": (True, False), "reselect": (False, True)}
MAZE_PRIMITIVES = tuple(PRIMITIVE_MODES)
STUCK_RULES = ("flipped-or-motionless", "none")


@dataclass(frozen=True)
class MazeConfig:
    """Every maze parameter; all [D] (docs/maze.md), in docs/deviations.md."""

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
    #: [s] time-out (bootstraps, A9); [D] 60 s, chosen with the surrogate (was 300 s): ~2x
    #: the time of a good path, so exploring episodes cost less robot time
    max_time: float = 60.0
    bf_grid: int = 5  # 5×5 position centres ...
    bf_extent: float = 0.8  # ... on [-0.8L, 0.8L]^2
    sigma_xy_factor: float = 0.4  # σ_xy = 0.4 × spacing
    n_heading: int = 8  # heading centres (cos, sin) on the unit circle
    sigma_h: float = 0.3
    #: subtask durations T_sub [s] (starting values of §5; keep fixed within a run); with
    #: ``calibration.rule`` "calibrated" only the fallback of a subtask without episodes
    subtask_durations: tuple[tuple[str, float], ...] = (
        ("crawl", 3.0), ("turn-left", 3.0), ("turn-right", 3.0))
    #: [D] T_sub from the subtasks' recorded performance when H is built (docs/maze.md)
    calibration: CalibrationConfig = CalibrationConfig()
    #: [D] "learning" (the paper's reading, A11): the subtasks' modules go on learning and are
    #: re-selected every N_LSBh sub-episodes; "frozen": the current module of each subtask runs
    #: as it is (Boltzmann at its current τ, no update, no statistics, no re-selection);
    #: "fixed": the module current at the maze's start serves throughout and learns (its
    #: statistics are updated but switch nothing); "reselect": re-selection from statistics
    #: that the executions update, no learning
    primitives: str = "learning"
    #: [D] greedy evaluations (docs/maze.md §8): ``eval_episodes`` every ``eval_every`` maze
    #: episodes, ``final_evaluations`` after the last; each from a varied start, the maze's
    #: start moved by a uniform random point of a disc of radius ``eval_start_radius`` [m] and
    #: turned by a uniform angle in ±``eval_start_heading`` [deg] (0 and 0: the fixed start)
    eval_every: int = 25
    eval_episodes: int = 3
    final_evaluations: int = 10
    eval_start_radius: float = 0.05  # [m]
    eval_start_heading: float = 10.0  # [deg]
    #: [D] a run's maze success: the goal in at least this fraction of its final evaluations
    success_fraction: float = 0.5
    #: [D] stuck rule: "flipped-or-motionless" ends the episode as a time-out (bootstrapping)
    #: when the torso lies on its back (its x axis, the face direction, has a world z above
    #: ``flip_z``; lying prone it is -0.99) or the base moved less than ``stuck_distance`` and
    #: turned less than ``stuck_angle`` in the last ``stuck_time`` seconds; "none": only goal
    #: and time-out end it
    stuck_rule: str = "flipped-or-motionless"
    stuck_time: float = 30.0  # [s]
    stuck_distance: float = 0.05  # [m]
    stuck_angle: float = 0.35  # [rad] (20°)
    flip_z: float = 0.5

    def __post_init__(self) -> None:
        if self.primitives not in MAZE_PRIMITIVES:
            raise ValueError(f"maze primitives={self.primitives!r} is unknown; use one of: "
                             + ", ".join(MAZE_PRIMITIVES))
        if self.stuck_rule not in STUCK_RULES:
            raise ValueError(f"stuck_rule={self.stuck_rule!r} is unknown; use one of: "
                             + ", ".join(STUCK_RULES))
        if not self.max_time > 0:
            raise ValueError(f"maze max_time={self.max_time!r} must be positive")
        if min(self.eval_every, self.eval_episodes, self.final_evaluations) < 1:
            raise ValueError("maze eval_every, eval_episodes and final_evaluations must be at "
                             "least 1")
        if self.eval_start_radius < 0 or self.eval_start_heading < 0:
            raise ValueError("maze eval_start_radius and eval_start_heading must be >= 0")
        if not 0 < self.success_fraction <= 1:
            raise ValueError(f"maze success_fraction={self.success_fraction!r} must be in (0, 1]")

    @property
    def bf_spacing(self) -> float:
        """The distance between neighbouring BF position centres [m] (0.4 m)."""
        return 2 * self.bf_extent * self.L / (self.bf_grid - 1)

    def subtask_duration(self, name: str) -> float:
        for task, t in self.subtask_durations:
            if task == name:
                return t
        raise ValueError(f"no maze subtask duration for {name!r}")


def evaluation_start(cfg: MazeConfig, rng: np.random.Generator) -> tuple[float, float, float]:
    """(x [m], y [m], ψ [rad]) of a greedy evaluation episode's start: the maze's start moved
    by a uniform random point of the disc of radius ``eval_start_radius`` and turned by a
    uniform angle in ±``eval_start_heading``; the fixed start, drawing nothing, if both are 0."""
    x, y, psi = cfg.start[0] * cfg.L, cfg.start[1] * cfg.L, cfg.start_heading
    if cfg.eval_start_radius == 0 and cfg.eval_start_heading == 0:
        return x, y, psi
    u_r, u_a, u_h = rng.random(3)
    r, a = cfg.eval_start_radius * math.sqrt(u_r), 2 * math.pi * u_a  # uniform on the disc
    return (x + r * math.cos(a), y + r * math.sin(a),
            psi + math.radians(cfg.eval_start_heading) * (2 * u_h - 1))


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
    """X_maze = (x, y, cos ψ, sin ψ) of the base (§4: yaw is needed for a Markov maze)."""
    p, _ = sim.base_pose()
    psi = sim.heading()
    return np.array([p[0], p[1], math.cos(psi), math.sin(psi)])


def bf_layout(cfg: MazeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Dyna's BFs of X_maze: 5×5 position centres × 8 heading centres (200), and the one
    diagonal of widths σ they share (§4). LS-planning makes them an NGnet."""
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

    @property
    def subtasks_learn(self) -> bool:
        """Whether the subtasks' modules learn while they serve as maze actions."""
        return PRIMITIVE_MODES[self.maze.primitives][0]

    @property
    def subtasks_reselect(self) -> bool:
        """Whether the subtasks' modules are re-selected while they serve as maze actions."""
        return PRIMITIVE_MODES[self.maze.primitives][1]

    def start(self, sim: Simulator) -> None:
        sim.reset(self.start_pose, walls=self.walls)
        self.attach(sim)

    def evaluation_start(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A greedy evaluation's start (x, y, ψ): see :func:`evaluation_start`."""
        return evaluation_start(self.maze, rng)

    def start_from(self, sim: Simulator, where: tuple[float, float, float]) -> None:
        """Start an episode lying at ``where`` = (x, y, ψ) instead of the maze's start."""
        pose = placed_pose(self.model.pose(self.config.start_pose), where[:2], where[2])
        sim.reset(pose, walls=self.walls)
        self.attach(sim)

    def attach(self, sim: Simulator) -> None:
        """Start an episode on the robot as it is: rewards, time-out and the stuck rule."""
        super().attach(sim)
        self.end_reason = ""  # "goal", "time-out", "flipped" or "motionless" once over
        self._anchor = self._where(sim)

    @staticmethod
    def _where(sim: Simulator) -> tuple[float, float, float, float]:
        p, _ = sim.base_pose()
        return sim.time, float(p[0]), float(p[1]), sim.heading()

    def stuck(self, sim: Simulator) -> str:
        """"flipped", "motionless" or "" (the stuck rule; called at action boundaries)."""
        m = self.maze
        if m.stuck_rule == "none":
            return ""
        if sim.base_rotation()[2, 0] > m.flip_z:
            return "flipped"
        now = self._where(sim)
        t0, x0, y0, psi0 = self._anchor
        if (math.hypot(now[1] - x0, now[2] - y0) >= m.stuck_distance
                or abs(math.remainder(now[3] - psi0, 2 * math.pi)) >= m.stuck_angle):
            self._anchor = now
            return ""
        return "motionless" if now[0] - t0 >= m.stuck_time else ""

    def make_step_reward(self, sim: Simulator) -> Callable[[], None]:
        def on_step() -> None:  # the maze rewards only the goal, at action boundaries
            return None

        return StepReward(on_step, "none", self._acc)  # nothing for the compiled loop to add

    def at_goal(self, sim: Simulator) -> bool:
        p, _ = sim.base_pose()
        g = self.goal_xy
        return math.hypot(p[0] - g[0], p[1] - g[1]) < self.maze.goal_radius * self.maze.L

    def goal_reward(self, sim: Simulator) -> float:
        """The maze reward of a finished high-level action: 10 if the goal is reached [P]."""
        r = self.maze.goal_reward if self.at_goal(sim) else 0.0
        self.sum_r += r
        return r

    def state_bf_layout(self) -> tuple[np.ndarray, np.ndarray]:
        return bf_layout(self.maze)

    def subtask_duration(self, name: str) -> float:
        return self.maze.subtask_duration(name)

    def calibrate(self, actions: tuple[str, ...],
                  history: dict[str, list[tuple[float, float, float]]]) -> list[Calibration]:
        """T_sub of each action from its task's last ``calibration.window`` episodes
        ((duration, displacement, heading change) each; tasks.maze_calibration)."""
        m = self.maze
        w = m.calibration.window
        figures = {}
        for a in actions:
            rows = history.get(a, [])[-w:]
            if rows:
                t, d, turn = zip(*rows, strict=True)
                figures[a] = subtask_figures(a, t, d, turn)
        return calibrate(m.calibration, m.bf_spacing, figures,
                         {a: m.subtask_duration(a) for a in actions})

    def done(self, sim: Simulator) -> tuple[bool, bool]:
        """(over, goal): the goal; the time-out; the stuck rule (ends as a time-out)."""
        if self.at_goal(sim):
            self.end_reason = "goal"
            return True, True
        if sim.time - self.t_start > self.maze.max_time:
            self.end_reason = "time-out"
            return True, False
        why = self.stuck(sim)
        if why:
            self.end_reason = why
            return True, False
        return False, False

