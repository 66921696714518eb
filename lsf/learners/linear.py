"""Linear action-value function over a discrete action set (SkyAI avf_linear_discaction).

Q(x, a) = theta_a^T phi(x), gradient phi in block a, Boltzmann over Q(x, .) (docs/algorithms.md §4,
last item). Used by Dyna-MG (dyna.py) and as a plain linear Q(lambda) learner.
"""

from __future__ import annotations

import numpy as np

from lsf.learners.approximator import boltzmann_index, load_into


class LinearDiscreteAVF:
    """theta (A, K): one weight vector per discrete action, stored as a view of ``params``."""

    #: SkyAI linear discrete AVF: replacing trace, elements clamped to <= TraceMax = 1 (§4)
    default_trace_max: float | None = 1.0
    default_grad_max: float | None = None

    def __init__(self, n_actions: int, n_features: int, theta: np.ndarray | None = None) -> None:
        if n_actions < 1 or n_features < 1:
            raise ValueError("need at least one action and one feature")
        self._params = np.zeros(n_actions * n_features)
        self.theta = self._params.reshape(n_actions, n_features)  # view
        if theta is not None:
            load_into(self.theta, theta, "theta")

    @property
    def n_actions(self) -> int:
        return self.theta.shape[0]

    @property
    def n_features(self) -> int:
        return self.theta.shape[1]

    @property
    def params(self) -> np.ndarray:
        return self._params

    @property
    def trace_slice(self) -> slice:
        return slice(None)

    def action_values(self, phi: np.ndarray) -> np.ndarray:
        """(A,) Q(x, .)."""
        return self.theta @ phi

    values = action_values  # the approximator protocol's name

    def value(self, phi: np.ndarray) -> float:
        return float(np.max(self.theta @ phi))

    def q(self, phi: np.ndarray, a: int) -> float:
        return float(self.theta[a] @ phi)

    def greedy(self, phi: np.ndarray) -> int:
        return int(np.argmax(self.theta @ phi))

    def grad(self, phi: np.ndarray, a: int, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            out = np.empty_like(self._params)
        g = out.reshape(self.theta.shape)
        g.fill(0.0)
        g[a] = phi
        return out

    def evaluate(self, phi: np.ndarray, a: int, grad_out: np.ndarray,
                 values: np.ndarray | None = None) -> tuple[float, float]:
        qa = self.theta @ phi if values is None else values
        self.grad(phi, a, grad_out)
        return float(qa[a]), float(qa.max())

    def choose(self, phi: np.ndarray, tau: float, rng: np.random.Generator,
               values: np.ndarray | None = None) -> int:
        return boltzmann_index(self.theta @ phi if values is None else values, tau, rng)

    def constrain(self) -> None:
        """No constraint on a linear AVF."""

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"theta": self.theta.copy()}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        load_into(self.theta, state["theta"], "theta")
