"""The LS fusion engine: Algorithm 1 of the paper, one episode at a time, over a task sequence.

Per task T (episode counter n_T, 0-based, A2): every N_LSSp episodes the supplementary LSs run
(LS-hierarchy); every N_LSBh episodes the behavior LSs propose new modules for every space pair
of T, UCB-Boltzmann selection picks B_next from B_T ∪ B_new, only a selected new module joins
B_T, and B_T is capped at 20 by removing the lowest-UCB module other than B_next (footnote 1).
The episode runs with B_next, which learns; then its reward statistics are updated (eqs. 1–2).

The engine knows no task by name: the runner hands it a task per name of the sequence, and a
task with subtasks (the maze) gives LS-planning its state space (lsf.protocols.PlanningTask).

With the mixed primitive schedule (docs/maze.md §11) some primitive episodes are chained: B
runs after segments of the other primitives introduced so far (:meth:`Fusion.chain`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any, cast

import numpy as np

from lsf import engine_state, evaluation
from lsf.episode import Odometer
from lsf.learners.ngnet import NGnet
from lsf.module import BehaviorModule, DynaModule, EpisodeResult, WfDcobModule
from lsf.protocols import FusionSettings, MotorPolicy, PlanningTask
from lsf.select import lowest_ucb_except, select, tau_lsd
from lsf.strategies.accel import gen_accel
from lsf.strategies.base import (
    LS_HIERARCHY,
    Candidate,
    Context,
)
from lsf.strategies.freeing import gen_free
from lsf.strategies.hierarchy import HSpace, gen_hierarchy
from lsf.strategies.planning import gen_planning, state_bfs
from lsf.strategies.scratch import gen_scratch
from lsf.task_state import RECENT, TaskState, planning_task
from robot.dof import dof_config
from robot.sim import Simulator
from tasks.base import Task
from tasks.schedule import Schedule


def _text(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


class Fusion:
    """LS fusion over ``config.stages``; speaks the runner's agent protocol (lsf.protocols.Agent).

    :param config: the learner and fusion parameters, Dyna's and the stages (a RunConfig)
    :param make_task: the task of a name in the stages
    """

    def __init__(self, config: FusionSettings, make_task: Callable[[str], Task]) -> None:
        self.config = config
        self.schedule = Schedule.of(config.stages)
        self.states = {name: TaskState(make_task(name)) for name in self.schedule.tasks}
        self.next_id = 0
        self.next_h = 0
        self.episode_index = 0
        self.selection_event = 0
        self._events: list[tuple[str, dict[str, Any]]] = []
        self._state_bfs: dict[str, NGnet] = {}
        self._subtask_index = 0  # the number of the subtask execution within its episode
        self._recent_missing = False

    # ------------------------------------------------------------------ the protocol
    def modules_table(self) -> list[dict[str, Any]]:
        return []  # modules appear as they are selected: see drain_events

    def drain_events(self) -> list[tuple[str, dict[str, Any]]]:
        """Rows for the run file since the last call: ("modules", row), ("selection", row),
        ("removed", {"id", "episode"}), ("subtasks", row) per subtask execution (episode,
        index = its number within that episode, task, module, ls, duration, displacement,
        turn, return and R = the subtask's own Σr and Σr/T, actions = its low-level actions,
        learning) and ("calibration", row) per subtask of a new H (h_space, episode, task,
        duration, target, figure, clamped, episodes; see :meth:`calibrations`)."""
        out, self._events = self._events, []
        return out

    def calibrations(self) -> list[dict[str, Any]]:
        """The subtask durations of every H (fixed for the run): h_space, task, duration [s]
        (as the saved H spaces hold them; the figures are in the "calibration" events)."""
        return [{"h_space": h.name, "task": a, "duration": h.durations[i]}
                for st in self.states.values() for h in st.h_spaces if h.durations
                for i, a in enumerate(h.actions)]

    @property
    def needs_recent(self) -> bool:
        """True after loading a checkpoint saved before the engine kept recent episodes: call
        :meth:`fill_recent` with the run file's episode rows."""
        return self._recent_missing

    def fill_recent(self, episodes: list[dict[str, Any]]) -> None:
        """Rebuild each task's recent episodes (for calibration) from the run file's episode
        rows so far (dicts with task, duration, displacement, turn, and chained from schema 4
        on), as the engine would have kept them: chained ones are never recent (docs/maze.md
        §11)."""
        for name, st in self.states.items():
            rows = [r for r in episodes
                    if _text(r["task"]) == name and not r.get("chained", False)][-RECENT:]
            st.recent = [(float(r["duration"]), float(r["displacement"]), float(r["turn"]))
                         for r in rows]
        self._recent_missing = False

    def evaluate(self, sim: Simulator, seed: int, episode: int, n: int = 3) -> list[dict[str, Any]]:
        """``n`` greedy evaluation episodes of the maze (docs/maze.md): argmax Q at the maze
        level, each subtask's current module greedy (τ = 0) at the primitive level; no
        learning, no statistics, no selection, no episode counted, nothing of the learning
        state changed; random stream ``default_rng([seed, EVAL_STREAM, episode])`` (ties).

        ``episode`` is the run's episode count at the call (the runner calls this every 25
        maze episodes and after the last). Rows (the run file's ``evaluations`` table):
        episode, index, return, goal (bool), duration (simulated s), actions (maze-level),
        end ("goal", "time-out", "flipped", "motionless", "diverged"). [] when no task has a
        planning module yet."""
        return evaluation.evaluate(self.states, sim, seed, episode, n, self.greedy_subtask)

    def episode(self, sim: Simulator, rng: np.random.Generator) -> tuple[EpisodeResult, dict]:
        """Lines 1–15 of Algorithm 1 for the task the schedule gives this episode; line 13 is a
        chained episode (:meth:`chain`) where the mixed schedule says so."""
        name = self.schedule.task_at(self.episode_index)
        chained = self.is_chained(self.episode_index)
        st = self.states[name]
        fc = self.config.fusion
        n = st.n_t
        if n % fc.n_lssp == 0:  # lines 2–3: supplementary LSs
            self._supplementary(st)
        if n % fc.n_lsbh == 0 or st.current is None:  # lines 4–12: behavior LSs + selection
            self._select(st, rng, generate=True)
        b = st.current
        assert b is not None
        self._subtask_index = 0
        if chained:  # line 13, mixed schedule: B after segments of the primitives so far
            res = self.chain(sim, st, b, rng)
        elif isinstance(b.policy, DynaModule):  # line 13: perform the episode with B_next
            h_space = st.h_space(b.u_space)
            res = b.policy.run_episode(
                sim, st.task, rng,
                lambda s, h, r: self.execute_subtask(s, st.task, h_space, h, r),
            )
        else:
            res = cast(MotorPolicy, b.policy).run_episode(sim, st.task, rng)
        b.stats.update(res.R, fc.alpha_r)  # line 15: eqs. 1–2, σ_max
        if not chained:  # the maze calibrates from episodes from the lying start only
            st.recent = [*st.recent[1 - RECENT:], (res.duration, res.displacement, res.turn)]
        row = {"task": name, "task_episode": n, "module": b.id, "ls": b.ls, "dof": b.u_space,
               "chained": chained}
        st.n_t += 1
        self.episode_index += 1
        return res, row

    # ------------------------------------------------------------------ the mixed schedule
    def is_chained(self, episode: int) -> bool:
        """Whether the run's ``episode`` is a chained episode (tasks.schedule.Schedule.chained)."""
        primitives = {n for n, s in self.states.items() if s.task.subtask_category is None}
        return self.schedule.chained(episode, self.config.schedule, primitives)

    def chain(self, sim: Simulator, st: TaskState, b: BehaviorModule,
              rng: np.random.Generator) -> EpisodeResult:
        """A chained episode of task T = ``st`` by B = ``b`` (docs/maze.md §11): T's start, then
        segments of ``chain_segment`` s until T's max_time; each but the last a primitive drawn
        uniformly among those introduced so far, run by its task's current module, learning;
        the last T by B. Result: Σr and R = Σr/ΣT over B's own segments, the chain's time,
        actions, steps and odometry. Only B's N_epsB counts the episode, once."""
        task, cfg = st.task, self.config.schedule
        drawn = [n for n in self.schedule.introduced(self.episode_index)
                 if self.states[n].task.subtask_category is None]
        task.start(sim)
        odo, t0 = Odometer(sim), sim.time
        n_eps: dict[int, int] = {}  # each module's N_epsB before the chain
        ret = dur = 0.0
        actions = 0
        while True:
            left = task.config.max_time - (sim.time - t0)
            last = left <= cfg.chain_segment
            sub = st if last else self.states[drawn[int(rng.integers(len(drawn)))]]
            res, m = self._segment(sim, sub, left if last else cfg.chain_segment, rng, n_eps)
            actions += res.actions
            if m is b:
                ret, dur = ret + res.ret, dur + res.duration
            if last or res.diverged:
                break
        cast(WfDcobModule, b.policy).learner.n_episodes += 1
        whole = odo.result(task, actions, res.diverged, False)
        return replace(whole, ret=ret, R=ret / dur if dur > 0 else 0.0)  # paper §2.2

    def _segment(self, sim: Simulator, sub: TaskState, duration: float,
                 rng: np.random.Generator, n_eps: dict[int, int]
                 ) -> tuple[EpisodeResult, BehaviorModule]:
        """One segment of a chain: ``sub``'s current module from the robot's state, learning,
        its statistics, n_T and N_epsB as they were (a "subtasks" row)."""
        m = sub.current
        assert m is not None  # its stage has begun
        policy = cast(WfDcobModule, m.policy)
        n0 = n_eps.setdefault(m.id, policy.learner.n_episodes)
        res = policy.run_segment(sim, sub.task, rng, duration)
        policy.learner.n_episodes = n0
        self._subtask_row(sub.task.name, m, res, learning=True)
        return res, m

    def _subtask_row(self, task: str, b: BehaviorModule, res: EpisodeResult,
                     learning: bool) -> None:
        """The "subtasks" row of an execution (a maze action or a chain's segment)."""
        self._events.append(("subtasks", {
            "episode": self.episode_index, "index": self._subtask_index, "task": task,
            "module": b.id, "ls": b.ls, "duration": res.duration,
            "displacement": res.displacement, "turn": res.turn, "return": res.ret, "R": res.R,
            "actions": res.actions, "learning": learning}))
        self._subtask_index += 1

    # ------------------------------------------------------------------ Algorithm 1 parts
    def _context(self, st: TaskState) -> Context:
        return Context(st.task.name, st.pool, self.config.learner, self.config.fusion)

    def _supplementary(self, st: TaskState) -> None:
        """GEN_spl(LS-hier, T) (paper §3.5): a new H when T's subtasks (by category) changed."""
        categories = {n: s.task.category for n, s in self.states.items()}
        pools = {n: s.pool for n, s in self.states.items()}
        h = gen_hierarchy(st.task.subtask_category, categories, pools, st.h_spaces, self.next_h)
        if h is not None:
            h = self._calibrated(st, h)
            st.h_spaces.append(h)
            self.next_h += 1
            # a supplementary module: recorded beside the behavior modules, never selected
            self._events.append(("modules", {
                "id": self.next_id, "task": st.task.name, "ls": LS_HIERARCHY, "source": -1,
                "u_space": h.name, "x_space": planning_task(st.task).x_space,
                "created": self.episode_index,
                "removed": -1,
            }))
            self.next_id += 1

    def _calibrated(self, st: TaskState, h: HSpace) -> HSpace:
        """H with its subtask durations set once from the subtasks' recent episodes."""
        task = planning_task(st.task)
        cal = task.calibrate(h.actions, {a: self.states[a].recent for a in h.actions})
        for c in cal:
            self._events.append(("calibration", {"h_space": h.name, "episode": self.episode_index,
                                                 **c.as_row()}))
        return replace(h, durations=tuple(float(c.duration) for c in cal))

    def _generate(self, st: TaskState) -> list[Candidate]:
        """B_new: for each (U, X) of T, for each behavior LS (lines 7–10)."""
        ctx = self._context(st)
        out: list[Candidate] = []
        if st.task.subtask_category is None:  # motor tasks: the command pairs (Ũ_d, X_d)
            for d in self.config.fusion.dof_configs:
                name = dof_config(d).name
                out += gen_scratch(ctx, d)
                out += gen_accel(ctx, name, name)
                out += gen_free(ctx, d)
        else:  # [D] docs/maze.md §6: the maze's only pairs are (H, X_maze)
            task = planning_task(st.task)
            for h in st.h_spaces:
                out += gen_planning(ctx, h.name, task.x_space, h.actions, self.state_bfs(task),
                                    task.observe_state, self.config.dyna)
        return out

    def _select(self, st: TaskState, rng: np.random.Generator, generate: bool) -> None:
        """UCB-Boltzmann over B_T ∪ B_new (eqs. 3–4); keep a selected new module; cap B_T."""
        fc = self.config.fusion
        cands = self._generate(st) if generate else []
        options: list[BehaviorModule | Candidate] = [*st.pool, *cands]
        if not options:
            raise RuntimeError(
                f"task {st.task.name}: no behavior module exists and no LS applies"
                + (" (its subtasks must be learned first: run it after them, as the maze in "
                   "the HumanoidMaze sequence)"
                   if st.task.subtask_category else "")
            )
        ucbs = np.array([o.stats.ucb(fc.f_ucb) for o in options])
        tau = tau_lsd(st.n_t, fc.tau_lsd0, fc.delta_tau_lsd)
        idx, probs = select(ucbs, tau, rng)
        chosen = options[idx]
        if isinstance(chosen, Candidate):
            chosen = self._adopt(st, chosen)
            if len(st.pool) > fc.max_modules:  # footnote 1: never B_next
                pool_ucbs = np.array([b.stats.ucb(fc.f_ucb) for b in st.pool])
                gone = st.pool.pop(lowest_ucb_except(pool_ucbs, len(st.pool) - 1))
                self._events.append(("removed", {"id": gone.id, "episode": self.episode_index}))
        st.current = chosen
        event = self.selection_event
        self.selection_event += 1
        for i, o in enumerate(options):
            mid = o.id if isinstance(o, BehaviorModule) else (chosen.id if i == idx else -1)
            self._events.append(("selection", {
                "event": event, "episode": self.episode_index, "task": st.task.name,
                "module": mid, "ls": o.ls, "ucb": ucbs[i], "probability": probs[i],
                "chosen": i == idx,
            }))

    def _adopt(self, st: TaskState, c: Candidate) -> BehaviorModule:
        b = BehaviorModule(self.next_id, st.task.name, c.ls, c.src, c.u_space, c.x_space,
                           c.build(), c.stats, self.episode_index, c.tau0)
        self.next_id += 1
        st.pool.append(b)
        self._events.append(("modules", {
            "id": b.id, "task": b.task, "ls": b.ls, "source": -1 if b.src is None else b.src,
            "u_space": b.u_space, "x_space": b.x_space, "created": b.created, "removed": -1,
        }))
        return b

    # ------------------------------------------------------------------ LS-hierarchy at run time
    def state_bfs(self, task: PlanningTask) -> NGnet:
        """The default BFs of the task's state space (built once, shared by its modules)."""
        if task.name not in self._state_bfs:
            self._state_bfs[task.name] = state_bfs(*task.state_bf_layout())
        return self._state_bfs[task.name]

    def execute_subtask(
        self, sim: Simulator, parent: Task, h_space: HSpace, h: int, rng: np.random.Generator
    ) -> EpisodeResult:
        """Action h of H (docs/algorithms.md §6.5, A11): LS fusion on subtask S_h from the current
        state: its B_cur, re-selected by UCB-Boltzmann every N_LSBh sub-episodes (no generation),
        runs for T_sub(h) or until the parent task ends, learns, and updates its statistics.
        The maze's ``primitives`` mode may turn off the learning (frozen, reselect), the
        re-selection (frozen, fixed), and with both the statistics (frozen)."""
        fc = self.config.fusion
        sub = self.states[h_space.actions[h]]
        ptask = planning_task(parent)
        learning = ptask.subtasks_learn
        counted = learning or ptask.subtasks_reselect
        if sub.current is None or (ptask.subtasks_reselect and sub.n_t % fc.n_lsbh == 0):
            self._select(sub, rng, generate=False)
        b = sub.current
        assert b is not None
        duration = h_space.duration(h)
        if duration is None:
            duration = ptask.subtask_duration(sub.task.name)
        policy = cast(MotorPolicy, b.policy)
        if learning:
            res = policy.run_segment(sim, sub.task, rng, duration, parent.over)
        else:  # frozen or reselect: its current policy as it is
            res = policy.run_segment(sim, sub.task, rng, duration, parent.over,
                                     tau=cast(WfDcobModule, policy).learner.tau)
        if counted:  # learning, fixed, reselect: statistics and the re-selection count
            b.stats.update(res.R, fc.alpha_r)
            sub.n_t += 1
        self._subtask_row(sub.task.name, b, res, learning)
        return res

    def greedy_subtask(self, sim: Simulator, parent: Task, h_space: HSpace, h: int,
                       rng: np.random.Generator,
                       stop: Callable[[Simulator], bool] | None = None,
                       explore: bool = False) -> EpisodeResult:
        """Action h of H as a greedy evaluation runs it: the subtask's current module (its best
        by UCB if it has none yet) at τ = 0 (``explore``: at the module's current τ) from the
        robot's state, for T_sub(h) or until ``stop(sim)``; nothing learned, counted or
        selected."""
        sub = self.states[h_space.actions[h]]
        b = sub.current
        if b is None:  # only before the subtask ever ran: its best module
            b = max(sub.pool, key=lambda m: m.stats.ucb(self.config.fusion.f_ucb))
        duration = h_space.duration(h)
        if duration is None:
            duration = planning_task(parent).subtask_duration(sub.task.name)
        policy = cast(MotorPolicy, b.policy)
        tau = cast(WfDcobModule, policy).learner.tau if explore else 0.0
        return policy.run_segment(sim, sub.task, rng, duration, stop, tau=tau)

    def hierarchy(self, name: str) -> HSpace:
        """Task ``name``'s newest H; built now, as its next episode's supplementary LSs would
        (calibrated from the subtasks' recent episodes), if it has none yet."""
        st = self.states[name]
        if not st.h_spaces:
            self._supplementary(st)
        if not st.h_spaces:
            raise ValueError(f"task {name} has no hierarchical action space: its subtasks have "
                             "no behavior modules yet")
        return st.h_spaces[-1]

    # ------------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict[str, np.ndarray]:
        """Every array and counter of the engine (lsf.engine_state)."""
        return engine_state.save(self.states, self._counters())

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        counters, self._recent_missing = engine_state.load(
            state, self.states, self.config.learner, self.config.dyna)
        (self.next_id, self.next_h, self.episode_index,
         self.selection_event) = (counters[k] for k in engine_state.COUNTERS)

    def _counters(self) -> dict[str, int]:
        return {"next_id": self.next_id, "next_h": self.next_h,
                "episode_index": self.episode_index, "selection_event": self.selection_event}
