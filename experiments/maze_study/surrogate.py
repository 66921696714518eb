"""A high-level surrogate of the maze stage, for fast study (docs/maze.md; docs/algorithms.md §5).

Everything of the real maze stage except the robot: the real :class:`tasks.maze.Maze` task (arena,
walls, start, goal, reward, time-out, state x = (x, y, cos ψ, sin ψ)), its Dyna BFs, the real
LS-planning module (:func:`lsf.strategies.planning.planning_module`: :class:`lsf.module.DynaModule`
over :class:`lsf.learners.dyna.DynaMG` with Peng's Q(λ)) driven by its own ``run_episode`` and
greedy ``evaluate_episode``, and the real calibration of the subtask durations
(:func:`tasks.maze_calibration.calibrate`). Only the three primitive actions are replaced: a
:class:`KinematicModel` moves the base point (x, y, ψ) for the action's duration, in sub-steps of
``dt``, with a drift (speed along the heading, heading rate) and a spread per √s (Brownian), and
the walls stop it at a body radius from them (the normal component of a step into a wall is
removed, as a body pushing against it would slide).

The model comes from a run file (:func:`fit_model`: the ``subtasks`` table of a maze stage, or
else each primitive task's last episodes) or is :data:`DEFAULT_MODEL` (documented below).

"Plain Q(λ)" is the same module with planning off (DynaMG with 0 pops per sweep): the same BFs,
the same Q(λ) code, τ and α schedules and choice order; only planning differs.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from experiments.config import RunConfig, preset
from experiments.maze_study.surrogate_model import (  # noqa: F401  (public here too)
    DEFAULT_MODEL,
    SUBTASKS,
    ActionModel,
    KinematicModel,
    fit_model,
)
from lsf.learners.dyna import DynaConfig
from lsf.module import DynaModule, EpisodeResult
from lsf.strategies.planning import planning_module, planning_qlambda, state_bfs
from robot.sim import quat_to_rot
from tasks.maze import Maze, maze_state
from tasks.maze_calibration import Calibration, calibrate

LEARNERS = ("dyna", "qlambda")


# --------------------------------------------------------------------------- the body
_QUAT = np.array([1.0, 0.0, 0.0, 0.0])  # read only: the surrogate has no body orientation
_QUAT.flags.writeable = False
_PRONE = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
_PRONE.flags.writeable = False

class SurrogateSim:
    """The base point (x, y, ψ) with the part of the Simulator interface the maze task, the
    Odometer and LS-planning read: reset, time, physics_steps, base_pose, heading."""

    def __init__(self, segments: Sequence[tuple[tuple[float, float], tuple[float, float]]],
                 body_radius: float) -> None:
        r = body_radius
        #: per wall: its bounding box grown by the radius (a cheap test first), start point,
        #: direction and squared length (pure Python: a handful of walls)
        self._walls = [(min(x1, x2) - r, max(x1, x2) + r, min(y1, y2) - r, max(y1, y2) + r,
                        x1, y1, x2 - x1, y2 - y1, (x2 - x1) ** 2 + (y2 - y1) ** 2)
                       for (x1, y1), (x2, y2) in segments]
        self.radius = body_radius
        self.time = 0.0
        self.physics_steps = 0
        self.x = self.y = self.psi = 0.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def reset(self, pose: Any, walls: object = None) -> None:
        r = quat_to_rot(np.asarray(pose.base_quat) / np.linalg.norm(pose.base_quat))
        self.x, self.y = float(pose.base_pos[0]), float(pose.base_pos[1])
        self.psi = math.atan2(r[1, 2], r[0, 2])
        self.time = 0.0
        self.physics_steps = 0

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([self.x, self.y, 0.0]), _QUAT

    def heading(self) -> float:
        return self.psi

    def base_rotation(self) -> np.ndarray:
        """Always prone (the face down): the surrogate never flips."""
        return _PRONE

    def _hits(self, px: float, py: float) -> list[tuple[float, float, float]]:
        """(unit normal pointing to p, depth) of the walls closer to p than the body radius."""
        out = []
        for x_lo, x_hi, y_lo, y_hi, ax, ay, dx, dy, dd in self._walls:
            if not (x_lo < px < x_hi and y_lo < py < y_hi):
                continue
            s = min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / dd))
            nx, ny = px - (ax + s * dx), py - (ay + s * dy)
            dist = math.hypot(nx, ny)
            if dist < self.radius - 1e-12:
                out.append((nx / dist, ny / dist, self.radius - dist) if dist > 1e-12
                           else (0.0, 0.0, 0.0))
        return out

    def move(self, sx: float, sy: float) -> None:
        """Move by (sx, sy); a wall stops the body at its radius: the part of the step into
        the wall is taken back, the part along it stays (sliding). Blocked if that is not
        enough (a corner)."""
        px, py = self.x + sx, self.y + sy
        hits = self._hits(px, py)
        if hits:
            for nx, ny, depth in hits:
                px, py = px + depth * nx, py + depth * ny
            if self._hits(px, py):
                return  # blocked
        self.x, self.y = px, py

    def advance(self, a: ActionModel, dt: float, noise: np.random.Generator) -> None:
        rs = math.sqrt(dt)
        ds = a.speed * dt + a.speed_sd * rs * noise.standard_normal()
        dpsi = a.turn_rate * dt + a.turn_rate_sd * rs * noise.standard_normal()
        mid = self.psi + 0.5 * dpsi
        self.move(ds * math.cos(mid), ds * math.sin(mid))
        self.psi = math.remainder(self.psi + dpsi, 2 * math.pi)
        self.time += dt
        self.physics_steps += 1


def subtask_executor(
    sim: SurrogateSim, task: Maze, model: KinematicModel, durations: dict[str, float],
    actions: tuple[str, ...], noise: np.random.Generator,
) -> Callable[[Any, int, np.random.Generator], EpisodeResult]:
    """Action h: primitive ``actions[h]`` for its duration, ending at the first sub-step where
    the duration has elapsed or the maze is over (as Fusion.execute_subtask)."""

    def execute(_: Any, h: int, rng: np.random.Generator) -> EpisodeResult:
        name = actions[h]
        a, t_sub = model.action(name), durations[name]
        t0, x0, y0, psi0 = sim.time, sim.x, sim.y, sim.psi
        n = 0
        turn = 0.0
        while True:
            psi = sim.psi
            sim.advance(a, model.dt, noise)
            turn += math.remainder(sim.psi - psi, 2 * math.pi)
            n += 1
            if sim.time - t0 >= t_sub - 1e-9 or task.done(sim)[0]:  # type: ignore[arg-type]
                break
        t = sim.time - t0
        fwd = (sim.x - x0) * math.cos(psi0) + (sim.y - y0) * math.sin(psi0)
        return EpisodeResult(0.0, 0.0, t, n, n, fwd, turn)

    return execute


# --------------------------------------------------------------------------- one seed
@dataclass(frozen=True)
class SurrogateSettings:
    """Everything a surrogate study uses besides the model (all recorded in its JSON)."""

    episodes: int = 500  # [P] the maze stage's 500 episodes
    eval_every: int = 25  # greedy evaluations every 25 maze episodes and after the last
    n_eval: int = 3

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def learner_dyna(config: RunConfig, learner: str) -> DynaConfig:
    """Dyna-MG as LS-planning configures it, or the same with planning off (plain Q(λ))."""
    if learner not in LEARNERS:
        raise ValueError(f"unknown learner {learner!r}; use one of: {', '.join(LEARNERS)}")
    return config.dyna if learner == "dyna" else dataclasses.replace(config.dyna, n_planning=0)


def durations_for(config: RunConfig, model: KinematicModel) -> list[Calibration]:
    """The real calibration (tasks.maze_calibration.calibrate) applied to the model's figures."""
    m = config.maze
    return calibrate(m.calibration, m.bf_spacing, model.figures(m.calibration.window),
                     dict(m.subtask_durations))


def run_seed(config: RunConfig, model: KinematicModel, learner: str, seed: int,
             settings: SurrogateSettings) -> dict[str, Any]:
    """One maze stage on the surrogate: learning episodes, and greedy evaluations (their own
    random streams) every ``eval_every`` episodes and after the last."""
    task = Maze(config=config.tasks, maze=config.maze)
    bfs = state_bfs(*task.state_bf_layout())
    qcfg = planning_qlambda(config.learner, config.dyna)  # LS-planning's Q(λ)
    module: DynaModule = planning_module(SUBTASKS, bfs, maze_state, learner_dyna(config, learner),
                                         qcfg)
    sim = SurrogateSim(task.segments, model.body_radius)
    durations = {c.task: c.duration for c in durations_for(config, model)}
    rng = np.random.default_rng(seed)
    noise = np.random.default_rng([seed, 2])
    execute = subtask_executor(sim, task, model, durations, SUBTASKS, noise)
    first_goal = None
    goals, evals = [], []
    for ep in range(settings.episodes):
        res = module.run_episode(sim, task, rng, execute)  # type: ignore[arg-type]
        goals.append(bool(res.goal))
        if res.goal and first_goal is None:
            first_goal = ep + 1
        if (ep + 1) % settings.eval_every == 0 or ep + 1 == settings.episodes:
            e_rng = np.random.default_rng([seed, 1, ep])
            e_exec = subtask_executor(sim, task, model, durations, SUBTASKS,
                                      np.random.default_rng([seed, 3, ep]))
            hits = [bool(module.evaluate_episode(sim, task, e_rng, e_exec).goal)  # type: ignore[arg-type]
                    for _ in range(settings.n_eval)]
            evals.append({"episode": ep + 1, "goals": sum(hits)})
    final = evals[-1]["goals"] if evals else 0
    return {"seed": seed, "first_goal": first_goal, "goal_rate": float(np.mean(goals)),
            "final_eval_goals": final, "final_eval_success": final >= 2,
            "evaluations": evals}


def summarize(runs: list[dict[str, Any]], episodes: int) -> dict[str, Any]:
    """Median episodes to the first goal (a seed that never reached it counts as more than
    ``episodes``) and the share of seeds whose final greedy evaluations succeeded."""
    fg = [r["first_goal"] if r["first_goal"] is not None else math.inf for r in runs]
    med = float(np.median(fg))
    points = [e["episode"] for e in runs[0]["evaluations"]] if runs else []
    by_episode = {str(p): float(np.mean([r["evaluations"][k]["goals"] >= 2 for r in runs]))
                  for k, p in enumerate(points)}
    first_ok = [next((e["episode"] for e in r["evaluations"] if e["goals"] >= 2), math.inf)
                for r in runs]
    med_ok = float(np.median(first_ok)) if runs else math.inf
    return {
        "first_goal_median": med if math.isfinite(med) else None,
        "first_goal": [r["first_goal"] for r in runs],
        "never_reached": sum(r["first_goal"] is None for r in runs),
        "final_eval_success": float(np.mean([r["final_eval_success"] for r in runs])),
        "final_eval_goals": [r["final_eval_goals"] for r in runs],
        #: share of seeds whose greedy evaluations reach the goal in >= 2 of 3, per point
        "eval_success_by_episode": by_episode,
        "first_eval_success_median": med_ok if math.isfinite(med_ok) else None,
        "goal_rate_mean": float(np.mean([r["goal_rate"] for r in runs])),
        "runs": runs,
    }


def _one(args: tuple[RunConfig, KinematicModel, str, int, SurrogateSettings]) -> dict[str, Any]:
    return run_seed(*args)


def study(
    seeds: Sequence[int],
    config: RunConfig | None = None,
    model: KinematicModel = DEFAULT_MODEL,
    settings: SurrogateSettings | None = None,
    jobs: int = 1,
    learners: Sequence[str] = LEARNERS,
) -> dict[str, Any]:
    """Both learners over ``seeds``; the result with every setting used."""
    config = config or preset("paper", task="maze")
    settings = settings or SurrogateSettings()
    t0 = time.perf_counter()
    work = [(config, model, lr, s, settings) for lr in learners for s in seeds]
    if jobs > 1:
        from multiprocessing import get_context

        with get_context("spawn").Pool(jobs) as pool:
            done = pool.map(_one, work, chunksize=1)
    else:
        done = [_one(w) for w in work]
    out: dict[str, Any] = {"seeds": list(seeds)}
    for lr in learners:
        out[lr] = summarize([r for w, r in zip(work, done, strict=True) if w[2] == lr],
                            settings.episodes)
    d, q = out.get("dyna"), out.get("qlambda")
    if d and q and d["first_goal_median"] and q["first_goal_median"]:
        out["first_goal_ratio"] = d["first_goal_median"] / q["first_goal_median"]
    out["settings"] = {
        "study": settings.to_dict(),
        "maze": dataclasses.asdict(config.maze),
        "dyna": dataclasses.asdict(config.dyna),
        "qlambda": {**dataclasses.asdict(learner_dyna(config, "qlambda")),
                    "note": "the same Dyna-MG module with 0 pops per sweep"},
        "learner": dataclasses.asdict(planning_qlambda(config.learner, config.dyna)),
        "durations": [c.as_row() for c in durations_for(config, model)],
        "model": model.to_dict(),
    }
    out["wall_s"] = time.perf_counter() - t0
    return out
