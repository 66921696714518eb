"""The task protocol: start pose, per-physics-step reward, per-action penalties, termination.

A task is driven by the action executor (lsf.executor): ``start(sim)`` once per episode,
``begin_action(sim)`` at every action start, ``on_step`` after every physics step (bound to the
simulator by ``start``), ``end_action(sim)`` at every action end (returns the reward summed over
the action), and ``done(sim, t, sum_r)`` at action boundaries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from robot.model import BASE, HEAD
from robot.sim import Simulator

CRAWL_REWARDS = ("cr2", "cr")


@dataclass(frozen=True)
class TaskConfig:
    """Episode rules shared by the primitive tasks (paper §4.1, docs/algorithms.md §7, A17)."""

    start_pose: str = "lying"  # [P] every task starts lying face-down and stationary
    max_time: float = 20.0  # [P] episode ends if t > 20 s ...
    min_return: float = -40.0  # [P] ... or the sum of rewards < -40
    #: [D] A17: with the lying start, fall = base contact (-4), head contact -0.1, each at most
    #: once per action ("lying", SkyAI's turning rule). "standing": SkyAI's crawl rule (-4 for base
    #: or head), for the standing start.
    fall_rule: str = "lying"
    fall_penalty: float = -4.0  # [S]
    head_penalty: float = -0.1  # [S]
    #: [D] SkyAI cr2 (speed in the head direction − |ωz|, the lying-start crawl); "cr" selectable
    crawl_reward: str = "cr2"
    #: [S] SkyAI's turning agents cut abbreviated actions at 0.5 of their length
    #: (AbbreviatingScale 0.5, turning only; docs/humanoid-model.md §7); 1.0: as crawling
    turn_abbreviation_scale: float = 0.5

    def __post_init__(self) -> None:
        if self.fall_rule not in ("lying", "standing"):
            raise ValueError(f"fall_rule={self.fall_rule!r} is unknown; use 'lying' or 'standing'")
        if self.crawl_reward not in CRAWL_REWARDS:
            raise ValueError(
                f"crawl_reward={self.crawl_reward!r} is unknown; use one of: "
                + ", ".join(CRAWL_REWARDS)
            )
        if not self.max_time > 0:
            raise ValueError(f"max_time={self.max_time!r} must be positive")
        if not self.turn_abbreviation_scale > 0:
            raise ValueError(f"turn_abbreviation_scale={self.turn_abbreviation_scale!r} must be "
                             "positive")


@dataclass
class Task:
    """Base class of the primitive tasks; subclasses define ``step_reward``."""

    config: TaskConfig = field(default_factory=TaskConfig)
    name: str = "task"
    category: str = "locomotion"
    subtask_category: str | None = None

    @property
    def abbreviation_scale(self) -> float | None:
        """The task's own scale of abbreviated actions (None: the module's)."""
        return None

    def __post_init__(self) -> None:
        #: Σ r of the current action, accumulated by the step-reward closure. A one-element list,
        #: so the closure need not refer to the task (no reference cycle through ODE objects).
        self._acc = [0.0]
        self.sum_r = 0.0
        self.t_start = 0.0

    # ----------------------------------------------------------------- episode
    def start(self, sim: Simulator) -> None:
        """Start an episode: reset the robot to the start pose, then :meth:`attach`."""
        sim.reset(self.config.start_pose)
        self.attach(sim)

    def attach(self, sim: Simulator) -> None:
        """Start accounting rewards on the robot as it is (a subtask inside the maze)."""
        self.sum_r = 0.0
        self._acc[0] = 0.0
        self.t_start = sim.time
        self.on_step = self.make_step_reward(sim)

    def make_step_reward(self, sim: Simulator) -> Callable[[], None]:
        """A closure called after every physics step that adds the step reward to _acc[0]."""
        raise NotImplementedError

    # ----------------------------------------------------------------- actions
    def begin_action(self, sim: Simulator) -> None:
        self._acc[0] = 0.0
        sim.mark_contacts()  # the fall penalties are re-armed at every action start

    def end_action(self, sim: Simulator) -> float:
        """Reward summed over the action, per-action penalties included."""
        touched = sim.touched_since_mark()
        cfg = self.config
        r = self._acc[0]
        if cfg.fall_rule == "lying":
            if touched[BASE]:
                r += cfg.fall_penalty
            if touched[HEAD]:
                r += cfg.head_penalty
        elif touched[BASE] or touched[HEAD]:
            r += cfg.fall_penalty
        self.sum_r += r
        self._acc[0] = 0.0
        return r

    def goal_reward(self, sim: Simulator) -> float:
        """The reward of a finished high-level action (a task with subtasks: the maze); adds it
        to ``sum_r``."""
        raise NotImplementedError(f"task {self.name} has no high-level actions")

    def done(self, sim: Simulator) -> tuple[bool, bool]:
        """(episode over, terminal goal reached) at an action boundary [P §4.1]."""
        over = (sim.time - self.t_start > self.config.max_time
                or self.sum_r < self.config.min_return)
        return over, False

    def over(self, sim: Simulator) -> bool:
        """Whether the episode is over (the first of :meth:`done`): what stops a subtask that
        runs inside this task's episode."""
        return self.done(sim)[0]
