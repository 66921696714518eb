"""Dyna-MG with Peng's Q(lambda) on a linear discrete action-value function (docs/algorithms.md §5,
§8-A8, §8-A9; Sutton et al. UAI 2008 Alg. 4; SkyAI td_dyna_da.cpp, models.cpp).

Per action end, in this order (§5 [D]): model update -> Q(lambda) update -> queue inserts ->
planning sweep -> only then choose the next action with the updated theta.

Observed behaviour (the maze surrogate, experiments/maze_study/surrogate.py, docs/maze.md): the
models start at F = 0 and learn by LMS, so a column F_a[:, j] reaches its full mass only after some
1/(alpha_m phi_j^2) visits of (j, a); until then planning backs theta_a(j) up towards an
underestimate of gamma V(next). With theta starting at 0 and no reward before the goal, Dyna and
plain Q(lambda) act identically until the first goal (nothing to plan with). Starting theta
optimistic (``theta_init`` > 0) makes the visited look worse than the untried, and planning spreads
that over the model, so Dyna explores the maze in far fewer episodes; fast models (alpha_m = 0.5)
and planning steps (alpha_p = 0.5) then carry the goal back quickly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lsf.learners.approximator import load_into
from lsf.learners.linear import LinearDiscreteAVF
from lsf.learners.qlambda import PengQLambda, QLambdaConfig
from lsf.learners.schedules import clamped_exp_schedule


@dataclass(frozen=True)
class DynaConfig:
    """Model and sweep parameters (§5, SkyAI defaults). The maze uses (§5 [D])
    ``DynaConfig(n_planning=20, alpha_p=0.1, p_min=0.1, alpha_m=0.1)``.

    alpha_m(N) = clamp(alpha_m e^{-alpha_m_decay N}, alpha_m_min, alpha_m);
    alpha_p(N) = clamp(alpha_p e^{-alpha_p_decay N}, alpha_p_min, alpha_p).
    """

    alpha_m: float = 0.05
    alpha_m_decay: float = 1e-4
    alpha_m_min: float = 0.0
    alpha_p: float = 0.05
    alpha_p_decay: float = 0.002
    alpha_p_min: float = 0.005
    p_min: float = 0.3  # DynaPSStateTrProbMin
    n_planning: int = 5  # DynaPSPlanningCount, pops per sweep
    phi_insert_min: float = 0.2  # DynaPSFeatureValMin: insert s if phi_s(x_start) > this
    #: [D] initial action values θ_a(j) (0: SkyAI's zero start); > 0 is optimistic, so that
    #: the unvisited states and actions are tried first (docs/maze.md)
    theta_init: float = 0.0
    #: [D] the maze-level Boltzmann temperature τ = τ0 e^{-δτ N} of LS-planning's Q(λ);
    #: None: LS-scratch's τ0 = 2, δτ = 0.02 (lsf.strategies.planning.planning_qlambda)
    tau0: float | None = None
    tau_decay: float | None = None


class LinearModels:
    """Per-action linear models (SkyAI MSimpleDynamicsModel / MSimpleRewardModel, §5):
    F (A, K, K) with F[a, i, j] = "feature j now -> feature i after action a", b (A, K)."""

    def __init__(self, n_actions: int, n_features: int) -> None:
        #: stored transposed, Ft[a, j, i] = F[a, i, j], so that a predecessor j's predicted
        #: next features F_a[:, j] (planning's inner loop) are one contiguous row
        self.Ft = np.zeros((n_actions, n_features, n_features))
        self.F = self.Ft.transpose(0, 2, 1)  # a view
        self.b = np.zeros((n_actions, n_features))

    @property
    def n_actions(self) -> int:
        return self.F.shape[0]

    @property
    def n_features(self) -> int:
        return self.F.shape[1]

    def update(
        self,
        phi: np.ndarray,
        a: int,
        reward: float,
        phi_next: np.ndarray | None,
        alpha_m: float,
    ) -> None:
        """One LMS step on action a's models; ``phi_next=None`` is a terminal transition and
        uses phi' = 0 (§5 [D], §8-A9).

        F_a += alpha_m (phi' - F_a phi) phi^T, entries clipped to [0, 1], any column whose sum
        exceeds 1 rescaled to sum 1;  b_a += alpha_m (R - b_a^T phi) phi.
        """
        ft = self.Ft[a]  # (j, i)
        err = -(phi @ ft)
        if phi_next is not None:
            err += phi_next
        ft += np.multiply.outer(phi, alpha_m * err)
        np.clip(ft, 0.0, 1.0, out=ft)
        col = ft.sum(axis=1)  # column sums of F_a
        over = col > 1.0
        if np.any(over):
            ft[over] /= col[over, None]
        ba = self.b[a]
        ba += (alpha_m * (reward - ba @ phi)) * phi

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"F": self.F.copy(), "b": self.b.copy()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        load_into(self.F, state["F"], "F")
        load_into(self.b, state["b"], "b")


class FeatureQueue:
    """Priority queue over feature indices 0..K-1, one entry per feature (inserting an element
    that is already there overwrites its priority, §5). Stored densely: -inf = absent; pop
    returns the highest priority (lowest index among ties)."""

    def __init__(self, n_features: int) -> None:
        self.priority = np.full(n_features, -np.inf)

    def __len__(self) -> int:
        return int(np.count_nonzero(np.isfinite(self.priority)))

    def push(self, idx: np.ndarray | int, priority: np.ndarray | float) -> None:
        self.priority[idx] = priority

    def pop(self) -> int | None:
        i = int(np.argmax(self.priority))
        if not np.isfinite(self.priority[i]):
            return None
        self.priority[i] = -np.inf
        return i

    def clear(self) -> None:
        self.priority.fill(-np.inf)


class DynaMG:
    """Dyna-MG with Peng's Q(lambda) on theta_a (A, K): Q(x, a) = theta_a^T phi(x).

    Driven like PengQLambda: ``start_episode(phi0, rng)``, ``step(R, phi_next, rng)``,
    ``end_episode(R, phi_final, terminal)``. Actions are ints 0..A-1. ``models`` may be given
    to share one model set (the H pair's, docs/algorithms.md §6.5); otherwise it owns one.
    """

    def __init__(
        self,
        n_actions: int,
        n_features: int,
        config: DynaConfig | None = None,
        qlambda: QLambdaConfig | None = None,
        models: LinearModels | None = None,
    ) -> None:
        self.config = config if config is not None else DynaConfig()
        self.avf = LinearDiscreteAVF(n_actions, n_features)
        self.avf.theta.fill(self.config.theta_init)
        self.learner = PengQLambda(self.avf, qlambda)
        if models is None:
            models = LinearModels(n_actions, n_features)
        if (models.n_actions, models.n_features) != (n_actions, n_features):
            raise ValueError("models do not match (n_actions, n_features)")
        self.models = models
        self.queue = FeatureQueue(n_features)
        self._phi: np.ndarray | None = None  # phi(x_start) of the running action

    # ------------------------------------------------------------------ views
    @property
    def theta(self) -> np.ndarray:
        """(A, K) action-value weights (a view)."""
        return self.avf.theta

    @property
    def n_episodes(self) -> int:
        return self.learner.n_episodes

    @property
    def alpha_m(self) -> float:
        """Model step size alpha_m(N) (§5)."""
        c = self.config
        return clamped_exp_schedule(
            self.n_episodes, c.alpha_m, c.alpha_m_decay, c.alpha_m_min, c.alpha_m
        )

    @property
    def alpha_p(self) -> float:
        """Planning step size alpha_p(N) (§5)."""
        c = self.config
        return clamped_exp_schedule(
            self.n_episodes, c.alpha_p, c.alpha_p_decay, c.alpha_p_min, c.alpha_p
        )

    # ------------------------------------------------------------------ episode API
    def start_episode(self, phi0: np.ndarray, rng: np.random.Generator) -> int:
        a = self.learner.start_episode(phi0, rng)
        self._phi = np.array(phi0, dtype=float)
        return a

    def step(
        self,
        reward: float,
        phi_next: np.ndarray,
        rng: np.random.Generator,
        duration: float | None = None,
    ) -> int:
        """Model update -> Q(lambda) update -> queue inserts -> planning -> choose a' (§5)."""
        self._learn(reward, phi_next, self.avf.value(phi_next), duration)
        return self.select(phi_next, rng)

    def end_episode(
        self,
        reward: float,
        phi_final: np.ndarray | None,
        terminal: bool,
        duration: float | None = None,
    ) -> float:
        """Last real step: a goal (``terminal``) uses phi' = 0 in the model and Vn = 0; a
        time-out bootstraps from V(x_final) (§8-A9). N += 1. Returns the last dQ."""
        if terminal:
            d_q = self._learn(reward, None, 0.0, duration)
        else:
            if phi_final is None:
                raise ValueError("a non-terminal episode end needs phi_final to bootstrap")
            d_q = self._learn(reward, phi_final, self.avf.value(phi_final), duration)
        self.learner.finish_episode()
        self._phi = None
        return d_q

    def select(self, phi: np.ndarray, rng: np.random.Generator) -> int:
        """Choose the next action without learning (a frozen module, or evaluation)."""
        a = self.learner.select(phi, rng)
        self._phi = np.array(phi, dtype=float)
        return a

    def abort_episode(self) -> None:
        """End the episode without an update (no valid next state, e.g. the physics diverged);
        N += 1."""
        self.learner.finish_episode()
        self._phi = None

    def _learn(
        self,
        reward: float,
        phi_next: np.ndarray | None,
        v_next: float,
        duration: float | None,
    ) -> float:
        if self._phi is None:
            raise RuntimeError("no episode in progress: call start_episode first")
        phi, a = self._phi, int(self.learner.action)
        self.models.update(phi, a, reward, phi_next, self.alpha_m)
        d_q = self.learner.td_update(reward, v_next, duration)
        # queue inserts: every s with phi_s(x_start) > 0.2, priority |dQ phi_s|
        s = np.flatnonzero(phi > self.config.phi_insert_min)
        self.queue.push(s, np.abs(d_q * phi[s]))
        self.plan()
        return d_q

    # ------------------------------------------------------------------ planning
    def plan(self, n_pops: int | None = None) -> int:
        """Prioritized sweep of up to ``n_pops`` (default config.n_planning) pops (§5):

            i <- pop;  for each j != i: a = argmax_a F_a[i,j], P = F_a[i,j], skip if P < P_min;
            phi_hat = F_a[:, j];  delta = b_a(j) + gamma max_a' theta_a'^T phi_hat - theta_a(j);
            theta_a(j) += alpha_p delta;  insert j with |delta P|.

        The j loop is vectorised: all predecessors of one popped i are backed up together
        from the theta before that pop (SkyAI does them one after another). Returns the
        number of pops done."""
        n_pops = self.config.n_planning if n_pops is None else n_pops
        theta, f, ft, b = self.avf.theta, self.models.F, self.models.Ft, self.models.b
        gamma, alpha_p, p_min = self.learner.config.gamma, self.alpha_p, self.config.p_min
        done = 0
        for _ in range(n_pops):
            i = self.queue.pop()
            if i is None:
                break
            done += 1
            fi = f[:, i, :]  # (A, K): P(i next | j now, a)
            a_j = fi.argmax(axis=0)  # most probable action per predecessor j
            p = fi.max(axis=0)
            keep = p >= p_min
            keep[i] = False
            j = np.flatnonzero(keep)
            if j.size == 0:
                continue
            a = a_j[j]
            phi_hat = ft[a, j]  # (n, K): predicted next features F_a[:, j] from BF j under a
            v_hat = (phi_hat @ theta.T).max(axis=1)
            delta = b[a, j] + gamma * v_hat - theta[a, j]
            theta[a, j] += alpha_p * delta
            self.queue.push(j, np.abs(delta * p[j]))
        return done

    def init_theta_from_reward_model(self) -> None:
        """theta_a(j) = b_a(j) (SkyAI DynaInitAVFByRewardModel, optional, §5)."""
        self.avf.theta[...] = self.models.b

    # ------------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict[str, np.ndarray]:
        out: dict[str, Any] = {f"qlambda/{k}": v for k, v in self.learner.state_dict().items()}
        out.update({f"models/{k}": v for k, v in self.models.state_dict().items()})
        out["queue/priority"] = self.queue.priority.copy()
        if self._phi is not None:
            out["phi_start"] = self._phi.copy()
        return out

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.learner.load_state_dict(
            {k[len("qlambda/") :]: v for k, v in state.items() if k.startswith("qlambda/")}
        )
        self.models.load_state_dict({"F": state["models/F"], "b": state["models/b"]})
        load_into(self.queue.priority, state["queue/priority"], "queue/priority")
        phi = state.get("phi_start")
        self._phi = None if phi is None else np.array(phi, dtype=float)
