"""Behavior modules: a learner plus its spaces, run on the robot one episode at a time.

A WF-DCOB module (paper §3, [1]) lives on a command space Ũ_d and state space X_d: its features
are an NGnet over x = C_X x_w, its actions u = (g, q_trg) come from wire-fitting, it learns with
Peng's Q(λ), and its actions run on the robot through the DCOB executor (lsf.executor). A
Dyna module (LS-planning) chooses subtasks. A :class:`BehaviorModule` holds either as its policy.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lsf.executor import execute
from lsf.learners.dyna import DynaMG
from lsf.learners.ngnet import NGnet
from lsf.learners.qlambda import PengQLambda, QLambdaConfig
from lsf.learners.wirefitting import WireFitting
from lsf.protocols import Policy
from lsf.stats import RewardStats
from robot.dof import DofConfig, dof_config
from robot.sim import SimulationDiverged, Simulator
from tasks.base import Task

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeResult:
    ret: float  # Σ r
    R: float  # Σ r / T (paper §2.2)
    duration: float  # T [s]
    actions: int
    steps: int  # physics steps
    displacement: float  # base displacement along the start heading [m]
    turn: float  # heading change [rad] (unwrapped over actions)
    diverged: bool = False
    goal: bool = False


class Odometer:
    """Displacement along the start heading and the (unwrapped) heading change of an episode."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.t0, self.steps0 = sim.time, sim.physics_steps
        self.p0, _ = sim.base_pose()
        self.psi0 = self.psi = sim.heading()
        self.turn = 0.0

    def update(self) -> None:
        """At every action boundary: accumulate the heading change."""
        psi = self.sim.heading()
        self.turn += math.remainder(psi - self.psi, 2 * math.pi)
        self.psi = psi

    def result(self, task: Task, actions: int, diverged: bool, goal: bool) -> EpisodeResult:
        sim = self.sim
        p1, _ = sim.base_pose()
        forward = np.array([math.cos(self.psi0), math.sin(self.psi0)])
        t = sim.time - self.t0
        return EpisodeResult(
            ret=task.sum_r,
            R=task.sum_r / t if t > 0 else 0.0,  # paper §2.2
            duration=t,
            actions=actions,
            steps=sim.physics_steps - self.steps0,
            displacement=float((p1 - self.p0)[:2] @ forward),
            turn=self.turn,
            diverged=diverged,
            goal=goal,
        )


@dataclass
class WfDcobModule:
    """WF-DCOB + Peng's Q(λ) on one DoF configuration."""

    dof: DofConfig
    bfs: NGnet
    learner: PengQLambda
    abbreviation: bool = True
    abbreviation_scale: float = 1.0
    d_k: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.d_k = self.bfs.neighbour_distances(range(self.dof.cp.start, self.dof.cp.stop))

    @property
    def wf(self) -> WireFitting:
        return self.learner.approx  # type: ignore[return-value]

    @classmethod
    def scratch(
        cls,
        dof: DofConfig,
        bfs: NGnet,
        qcfg: QLambdaConfig,
        i_r: tuple[tuple[float, float], ...],
        c: float,
        eps: float,
        abbreviation: bool = True,
        abbreviation_scale: float = 1.0,
    ) -> WfDcobModule:
        """A module learning from scratch: wires as WF-DCOB's (docs/algorithms.md §3)."""
        cp = range(dof.cp.start, dof.cp.stop)
        wf = WireFitting.from_dcob(bfs.centres(cp), bfs.neighbour_distances(cp), i_r, c, eps)
        return cls(dof, bfs, PengQLambda(wf, qcfg), abbreviation, abbreviation_scale)

    # ------------------------------------------------------------------ running
    def observe(self, sim: Simulator) -> tuple[np.ndarray, np.ndarray]:
        """(x, φ(x)) of the current robot state."""
        x = self.dof.from_full(sim.full_state())
        return x, self.bfs.features(x)

    def act(self, sim: Simulator, task: Task, x: np.ndarray, phi: np.ndarray, a: np.ndarray):
        """Execute action a = (g, q_trg) from state x (with abbreviation by d_n = Σ φ_k d_k)."""
        d_n = float(phi @ self.d_k) if self.abbreviation else None
        return execute(sim, self.dof, task, a[0], a[1:], x[self.dof.cp], d_n,
                       self.abbreviation_scale)

    def run_episode(
        self, sim: Simulator, task: Task, rng: np.random.Generator, learn: bool = True
    ) -> EpisodeResult:
        """One episode of ``task`` from its start pose, learning at every action boundary."""
        task.start(sim)
        return self._run(sim, task, rng, learn)

    def run_segment(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        duration: float,
        stop: Callable[[Simulator], bool] | None = None,
        learn: bool = True,
        tau: float | None = None,
    ) -> EpisodeResult:
        """A sub-episode of ``task`` from the robot's current state (docs/algorithms.md §6.5): it
        ends at the first action boundary where ``duration`` has elapsed, ``stop(sim)`` holds
        (the maze ended) or the task itself ends; its last update bootstraps (not terminal).

        ``tau`` given: a fixed policy, Boltzmann at that temperature (0: greedy) with no call
        to the learner at all, so no learning state changes (frozen primitives, evaluations)."""
        task.attach(sim)
        t0 = sim.time

        def until(s: Simulator) -> bool:
            return s.time - t0 >= duration or (stop is not None and stop(s))

        if tau is not None:
            return self._run_fixed(sim, task, rng, tau, until)
        return self._run(sim, task, rng, learn, until)

    def _run_fixed(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        tau: float,
        until: Callable[[Simulator], bool],
    ) -> EpisodeResult:
        """Run the current policy (Boltzmann at ``tau``) without touching the learner."""
        odo = Odometer(sim)
        x, phi = self.observe(sim)
        wf = self.wf
        n_actions = 0
        diverged = goal = False
        while True:
            try:
                self.act(sim, task, x, phi, wf.choose(phi, tau, rng))
            except SimulationDiverged as e:
                log.warning("sub-episode ended: simulation diverged (%s)", e)
                diverged = True
                break
            n_actions += 1
            x, phi = self.observe(sim)
            odo.update()
            over, goal = task.done(sim)
            if over or until(sim):
                break
        return odo.result(task, n_actions, diverged, goal)

    def _run(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        learn: bool,
        until: Callable[[Simulator], bool] | None = None,
    ) -> EpisodeResult:
        odo = Odometer(sim)
        x, phi = self.observe(sim)
        learner = self.learner
        a = learner.start_episode(phi, rng)
        n_actions = 0
        diverged = goal = False
        while True:
            try:
                res = self.act(sim, task, x, phi, a)
            except SimulationDiverged as e:
                log.warning("episode ended: simulation diverged (%s)", e)
                learner.finish_episode()  # no valid next state: no update from this action
                diverged = True
                break
            n_actions += 1
            x, phi = self.observe(sim)
            odo.update()
            over, goal = task.done(sim)
            if not over and until is not None:
                over = until(sim)
            if over:
                if learn:
                    learner.end_episode(res.reward, phi, terminal=goal, duration=res.duration)
                else:
                    learner.finish_episode()
                break
            a = (
                learner.step(res.reward, phi, rng, duration=res.duration)
                if learn
                else learner.select(phi, rng)
            )
        return odo.result(task, n_actions, diverged, goal)

    # ------------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict[str, np.ndarray]:
        out: dict[str, Any] = {f"learner/{k}": v for k, v in self.learner.state_dict().items()}
        out.update({f"bfs/{k}": v for k, v in self.bfs.state_dict().items()})
        out["dof"] = np.array(self.dof.d)
        out["abbreviation"] = np.array(self.abbreviation)
        out["abbreviation_scale"] = np.array(self.abbreviation_scale)
        return out

    @classmethod
    def from_state_dict(cls, state: dict[str, np.ndarray], qcfg: QLambdaConfig) -> WfDcobModule:
        sub = {k[len("learner/approx/"):]: v for k, v in state.items()
               if k.startswith("learner/approx/")}
        learner = PengQLambda(WireFitting.from_state_dict(sub), qcfg)
        learner.load_state_dict({k[len("learner/"):]: v for k, v in state.items()
                                 if k.startswith("learner/")})
        bfs = NGnet.from_state_dict({k[4:]: v for k, v in state.items() if k.startswith("bfs/")})
        return cls(dof_config(int(state["dof"])), bfs, learner, bool(state["abbreviation"]),
                   float(state["abbreviation_scale"]))


@dataclass
class DynaModule:
    """Dyna-MG with Q(λ) on a discrete action space H of subtasks (LS-planning, paper §3.4).

    Its features are an NGnet over the task's own state (the maze: x, y, cos ψ, sin ψ); its
    action h runs subtask ``actions[h]`` through ``execute`` (LS-hierarchy, paper §3.5), which the
    engine supplies, and its reward is the task's reward over that high-level action.
    """

    bfs: NGnet
    dyna: DynaMG
    actions: tuple[str, ...]
    observe_state: Callable[[Simulator], np.ndarray]

    def observe(self, sim: Simulator) -> np.ndarray:
        return self.bfs.features(self.observe_state(sim))

    def run_episode(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        execute: Callable[[Simulator, int, np.random.Generator], EpisodeResult],
        learn: bool = True,
    ) -> EpisodeResult:
        """One episode: choose h, run the subtask, learn from the task's reward, repeat."""
        task.start(sim)
        odo = Odometer(sim)
        phi = self.observe(sim)
        dyna = self.dyna
        h = dyna.start_episode(phi, rng)
        n_actions = 0
        diverged = goal = False
        while True:
            sub = execute(sim, h, rng)
            n_actions += 1
            if sub.diverged:
                dyna.abort_episode()
                diverged = True
                break
            r = task.goal_reward(sim)
            phi = self.observe(sim)
            odo.update()
            over, goal = task.done(sim)
            if over:
                if learn:
                    dyna.end_episode(r, phi, terminal=goal, duration=sub.duration)
                else:
                    dyna.abort_episode()
                break
            h = dyna.step(r, phi, rng, duration=sub.duration) if learn else dyna.select(phi, rng)
        return odo.result(task, n_actions, diverged, goal)

    def evaluate_episode(
        self,
        sim: Simulator,
        task: Task,
        rng: np.random.Generator,
        execute: Callable[[Simulator, int, np.random.Generator], EpisodeResult],
    ) -> EpisodeResult:
        """One greedy episode (argmax_h Q, ties by ``rng``) with no call to the learner: nothing
        of the module changes (greedy evaluations, docs/maze.md)."""
        task.start(sim)
        odo = Odometer(sim)
        phi = self.observe(sim)
        avf = self.dyna.avf
        n_actions = 0
        diverged = goal = False
        while True:
            sub = execute(sim, avf.choose(phi, 0.0, rng), rng)
            n_actions += 1
            if sub.diverged:
                diverged = True
                break
            task.goal_reward(sim)
            phi = self.observe(sim)
            odo.update()
            over, goal = task.done(sim)
            if over:
                break
        return odo.result(task, n_actions, diverged, goal)

    def state_dict(self) -> dict[str, np.ndarray]:
        out: dict[str, Any] = {f"dyna/{k}": v for k, v in self.dyna.state_dict().items()}
        out.update({f"bfs/{k}": v for k, v in self.bfs.state_dict().items()})
        return out

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.dyna.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("dyna/")})


@dataclass
class BehaviorModule:
    """A behavior module B: Task^(B), LS^(B), Src^(B), U^(B), X^(B), its learner and stats."""

    id: int
    task: str
    ls: str
    src: int | None
    u_space: str
    x_space: str
    policy: Policy  # WfDcobModule or DynaModule
    stats: RewardStats
    created: int  # the run's episode index at creation
    tau0: float = 0.0
