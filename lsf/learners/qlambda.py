"""Peng's Q(lambda) for variable-duration actions, in SkyAI's order (docs/algorithms.md §4; SkyAI
td_generic_fa.cpp update_with_ql), over any ``ActionValueApproximator`` (approximator.py).

One TD update happens at each action boundary (semi-MDP: a constant gamma per decision, R the
plain sum of the rewards inside the action, §8-A10):

    choose a' at x' with the pre-update parameters; Qn, Vn, gn = Q(x',a'), V(x'), clip(grad)
    dV = R + gamma Vn - Vold;  dQ = R + gamma Vn - Qold
    params += alpha dV e + alpha dQ g_old;  e <- gamma lam (e + g_old), clamped;  constrain
    (Qold, Vold, g_old) <- (Qn, Vn, gn)

Driving it::

    a = learner.start_episode(phi0, rng)
    a = learner.step(R, phi_next, rng)                     # at every action boundary
    learner.end_episode(R, phi_final, terminal=goal_reached)

``td_update`` and ``select`` are the two halves of ``step`` for learners that need another
order (Dyna-MG: update, plan, then choose with the updated parameters, §5).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lsf.learners.approximator import ActionValueApproximator, clipped_norm
from lsf.learners.schedules import AlphaForm, alpha_schedule, tau_schedule


@dataclass(frozen=True)
class QLambdaConfig:
    """Peng's Q(lambda) parameters (docs/algorithms.md §4; P §4.2 for gamma, lam, tau0, tau_decay).

    ``trace_max`` / ``grad_max``: None takes the approximator's default (WF: 1e10 on theta only
    and 1.0; linear: 1.0 and none); math.inf disables the clamp / clip.
    ``gamma_per_second``: discount gamma^(T / gamma_t0) for an action of duration T instead of
    gamma per decision (§8-A10 option, off by default; then ``duration`` must be given).
    """

    gamma: float = 0.9
    lam: float = 0.9
    alpha0: float = 0.3
    alpha_decay: float = 0.002
    alpha_min: float = 0.05
    alpha_form: AlphaForm = "max"
    tau0: float = 2.0
    tau_decay: float = 0.02
    trace_max: float | None = None
    grad_max: float | None = None
    gamma_per_second: bool = False
    gamma_t0: float = 1.0


#: The episode buffers between episodes (read-only, empty).
NO_EPISODE = np.empty(0)
NO_EPISODE.flags.writeable = False
#: Relative slack of the bounds on |g_i| and |e_i| (rounding: at most n u, u = 2^-53, in the
#: norm of n values, and (1 + u)^2 per trace update; 1e-6 covers n up to 4e9).
_BOUND_SLACK = 1.0 + 1e-6

#: Elements per block of td_update's four elementwise passes over (params, e, g_old): 3 x 256
#: KiB, in cache from one pass to the next (16-DoF modules have 1.1 M parameters). A multiple
#: of every BLAS daxpy unroll, so that each element takes the kernel path it takes on the whole
#: vector (the same bits; tests/test_learners.py).
TD_BLOCK = 1 << 15

@functools.cache
def _daxpy() -> Any:
    """scipy's BLAS daxpy, imported on first use (scipy.linalg costs `lsf` start-up 0.3 s)."""
    from scipy.linalg.blas import daxpy

    return daxpy


def _axpy(a: float, x: np.ndarray, y: np.ndarray) -> None:
    """y += a x in place, without a temporary of x's size (BLAS daxpy)."""
    if a != 0.0:
        _daxpy()(x, y, a=a)


def _blocks(n: int) -> list[slice]:
    """[0, n) in slices of TD_BLOCK elements."""
    return [slice(start, start + TD_BLOCK) for start in range(0, n, TD_BLOCK)]


class PengQLambda:
    """Peng's Q(lambda) over ``approx``; N = ``n_episodes`` completed episodes drives alpha, tau.

    The trace and gradient buffers (each as large as the parameters) exist only during an
    episode, so idle learners hold only their approximator.
    """

    def __init__(
        self,
        approx: ActionValueApproximator,
        config: QLambdaConfig | None = None,
        n_episodes: int = 0,
    ) -> None:
        self.approx = approx
        self.config = config if config is not None else QLambdaConfig()
        cfg = self.config
        self.trace_max = approx.default_trace_max if cfg.trace_max is None else cfg.trace_max
        self.grad_max = approx.default_grad_max if cfg.grad_max is None else cfg.grad_max
        self.n_episodes = int(n_episodes)
        self.in_episode = False
        #: the episode's buffers: the trace e and the clipped gradients at the running and the
        #: next (x, a); empty between episodes
        self.trace: np.ndarray = NO_EPISODE
        self._g_old: np.ndarray = NO_EPISODE
        self._g_new: np.ndarray = NO_EPISODE
        #: upper bounds on max |e_i| over the clamped part and on max |g_i| of g_old, g_new
        #: (inf: unknown), so that the clamp, a no-op below trace_max, runs only when it can
        #: change something (it is a pass over every parameter, see td_update)
        self._trace_bound = math.inf
        self._g_old_bound = self._g_new_bound = math.inf
        self.q_old = 0.0
        self.v_old = 0.0
        self.action: Any = None  # the action being executed (chosen at the last decision)
        self.td_error = 0.0  # last dQ

    @property
    def g_old(self) -> np.ndarray:
        """The clipped gradient of Q at the running (x, a) (read it, do not write it)."""
        return self._g_old

    # ------------------------------------------------------------------ schedules
    @property
    def alpha(self) -> float:
        """alpha(N) (docs/algorithms.md §4 Step size, §8-A1)."""
        c = self.config
        return alpha_schedule(self.n_episodes, c.alpha0, c.alpha_decay, c.alpha_min, c.alpha_form)

    @property
    def tau(self) -> float:
        """tau(N) = tau0 e^{-delta_tau N} (docs/algorithms.md §3 Exploration)."""
        return tau_schedule(self.n_episodes, self.config.tau0, self.config.tau_decay)

    def discount(self, duration: float | None = None) -> float:
        """gamma per decision, or gamma^(T/T0) with ``gamma_per_second`` (§8-A10)."""
        c = self.config
        if not c.gamma_per_second:
            return c.gamma
        if duration is None:
            raise ValueError("gamma_per_second needs the action duration")
        return c.gamma ** (duration / c.gamma_t0)

    # ------------------------------------------------------------------ episode API
    def start_episode(self, phi0: np.ndarray, rng: np.random.Generator) -> Any:
        """e <- 0; choose a0 at x0; store Qold, Vold, g_old. Returns a0."""
        n = self.approx.params.size
        self.trace = np.zeros(n)
        self._g_old = np.empty(n)
        self._g_new = np.empty(n)
        self._trace_bound = 0.0
        self.in_episode = True
        return self.select(phi0, rng)

    def step(
        self,
        reward: float,
        phi_next: np.ndarray,
        rng: np.random.Generator,
        duration: float | None = None,
    ) -> Any:
        """One TD update at an action boundary (SkyAI order: a' is chosen with the pre-update
        parameters). ``reward`` is the sum over the finished action. Returns a'."""
        self._require_episode()
        approx = self.approx
        values = approx.values(phi_next)  # once for both: the parameters are the same
        a_next = approx.choose(phi_next, self.tau, rng, values=values)
        q_next, v_next = approx.evaluate(phi_next, a_next, self._g_new, values=values)
        self._g_new_bound = self._grad_bound(clipped_norm(self._g_new, self.grad_max))
        self.td_update(reward, v_next, duration)
        self._g_old, self._g_new = self._g_new, self._g_old
        self._g_old_bound = self._g_new_bound
        self.q_old, self.v_old, self.action = q_next, v_next, a_next
        return a_next

    def end_episode(
        self,
        reward: float,
        phi_final: np.ndarray | None,
        terminal: bool,
        duration: float | None = None,
    ) -> float:
        """Last update and N += 1 (docs/algorithms.md §8-A9): a true terminal goal uses Vn = 0, a
        time-out or fall bootstraps from V(x_final). Returns the last dQ."""
        self._require_episode()
        if terminal:
            v_next = 0.0
        else:
            if phi_final is None:
                raise ValueError("a non-terminal episode end needs phi_final to bootstrap")
            v_next = self.approx.value(phi_final)
        d_q = self.td_update(reward, v_next, duration)
        self.finish_episode()
        return d_q

    def finish_episode(self) -> None:
        """Count the episode and drop the episode buffers (no update)."""
        self.n_episodes += 1
        self.in_episode = False
        self.trace = self._g_old = self._g_new = NO_EPISODE
        self.action = None

    # ------------------------------------------------------------------ the two halves
    def select(self, phi: np.ndarray, rng: np.random.Generator) -> Any:
        """Choose a at x with the current parameters; store Qold, Vold, g_old = clip(grad)."""
        self._require_episode()
        values = self.approx.values(phi)  # once for both: the parameters are the same
        a = self.approx.choose(phi, self.tau, rng, values=values)
        self.q_old, self.v_old = self.approx.evaluate(phi, a, self._g_old, values=values)
        self._g_old_bound = self._grad_bound(clipped_norm(self._g_old, self.grad_max))
        self.action = a
        return a

    def _grad_bound(self, norm: float) -> float:
        """A bound on max_i |g_i| of a gradient after clipped_norm gave ``norm`` (inf: none)."""
        if not math.isfinite(norm):  # no clip (clipped_norm gives inf), or NaN
            return math.inf
        assert self.grad_max is not None  # a finite norm: the clip applied
        return min(norm, self.grad_max) * _BOUND_SLACK

    def td_update(self, reward: float, v_next: float, duration: float | None = None) -> float:
        """Peng's update with the stored (Qold, Vold, g_old) and target R + gamma Vn (§4).
        Returns dQ = R + gamma Vn - Qold."""
        self._require_episode()
        gamma = self.discount(duration)
        alpha = self.alpha
        target = reward + gamma * v_next
        d_v = target - self.v_old  # state-value TD error (Peng)
        d_q = target - self.q_old  # action TD error
        params, e, g = self.approx.params, self.trace, self._g_old
        a_v, a_q, decay = alpha * d_v, alpha * d_q, gamma * self.config.lam
        for block in _blocks(params.size):  # elementwise: by blocks, each stays in cache
            p_b, e_b, g_b = params[block], e[block], g[block]
            # params += alpha dV e + alpha dQ g_old
            _axpy(a_v, e_b, p_b)
            _axpy(a_q, g_b, p_b)
            # e <- gamma lam (e + g_old), then (below) the replacing-trace clamp
            e_b += g_b
            e_b *= decay
        if self.trace_max is not None and math.isfinite(self.trace_max):
            # |e_i| <= (|e_i| + |g_i|) |gamma lam| (rounding aside): the clamp is skipped while
            # that bound stays below trace_max (it could change nothing; NaN stays NaN)
            self._trace_bound = (self._trace_bound + self._g_old_bound) * abs(decay) * _BOUND_SLACK
            if not self._trace_bound <= self.trace_max:
                sl = e[self.approx.trace_slice]
                np.clip(sl, -self.trace_max, self.trace_max, out=sl)
                self._trace_bound = self.trace_max
        self.approx.constrain()
        self.td_error = d_q
        return d_q

    def _require_episode(self) -> None:
        if not self.in_episode:
            raise RuntimeError("no episode in progress: call start_episode first")

    # ------------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict[str, np.ndarray]:
        """Approximator arrays under ``approx/``, ``n_episodes`` (0-d) and, only during an
        episode, the episode state (trace, g_old, q_old, v_old, action)."""
        out = {f"approx/{k}": v for k, v in self.approx.state_dict().items()}
        out["n_episodes"] = np.array(self.n_episodes)
        out["in_episode"] = np.array(self.in_episode)
        if self.in_episode:
            out["trace"] = self.trace.copy()
            out["g_old"] = self._g_old.copy()
            out["q_old"] = np.array(self.q_old)
            out["v_old"] = np.array(self.v_old)
            out["action"] = np.array(self.action)
        return out

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.approx.load_state_dict(
            {k[len("approx/") :]: v for k, v in state.items() if k.startswith("approx/")}
        )
        self.n_episodes = int(state["n_episodes"])
        self.in_episode = bool(state.get("in_episode", False))
        if self.in_episode:
            n = self.approx.params.size
            self.trace = np.array(state["trace"], dtype=float).reshape(n)
            self._g_old = np.array(state["g_old"], dtype=float).reshape(n)
            self._g_new = np.empty(n)
            self._trace_bound = self._g_old_bound = self._g_new_bound = math.inf
            self.q_old = float(state["q_old"])
            self.v_old = float(state["v_old"])
            a = np.asarray(state["action"])
            self.action = int(a) if a.ndim == 0 and np.issubdtype(a.dtype, np.integer) else a.copy()
        else:
            self.trace = self._g_old = self._g_new = NO_EPISODE
            self.action = None
