"""Behavior modules: a learner plus its spaces, run on the robot one episode at a time.

A WF-DCOB module (paper §3, [1]) lives on a command space Ũ_d and state space X_d: its features
are an NGnet over x = C_X x_w, its actions u = (g, q_trg) come from wire-fitting, it learns with
Peng's Q(λ), and its actions run on the robot through the DCOB executor (lsf.executor). A
Dyna module (LS-planning, lsf.dyna_module) chooses subtasks. A :class:`BehaviorModule` holds
either as its policy; an episode's result is lsf.episode's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lsf.dyna_module import DynaModule
from lsf.episode import EpisodeResult, Odometer
from lsf.executor import execute
from lsf.learners.ngnet import NGnet
from lsf.learners.qlambda import PengQLambda, QLambdaConfig
from lsf.learners.wirefitting import WireFitting
from lsf.protocols import Policy
from lsf.stats import RewardStats
from robot.dof import DofConfig, dof_config
from robot.sim import SimulationDiverged, Simulator
from tasks.base import Task

log = logging.getLogger(__name__)

# DynaModule and EpisodeResult are imported from here too (lsf/engine.py, lsf/strategies/).
__all__ = ["BehaviorModule", "DynaModule", "EpisodeResult", "WfDcobModule"]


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
        scale = task.abbreviation_scale  # the turns' own (SkyAI's turning agents), else ours
        return execute(sim, self.dof, task, a[0], a[1:], x[self.dof.cp], d_n,
                       self.abbreviation_scale if scale is None else scale)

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
