"""The action-value approximator protocol the Q(lambda) core (qlambda.py) drives, and helpers.

An approximator owns its parameters in ONE flat float vector ``params``; its named arrays
(theta, U, ...) are reshaped views into it, so the core can apply Delta and keep the trace e
as flat vectors of the same length without copying per-parameter arrays. ``grad`` writes the
gradient of Q(phi, a) with respect to ``params`` into a flat buffer of that length.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ActionValueApproximator(Protocol):
    """Q(x, a) on features phi (K,), with actions of whatever type ``choose`` returns."""

    #: default replacing-trace clamp |e| <= trace_max on params[trace_slice] (None: no clamp)
    default_trace_max: float | None
    #: default gradient norm clip ||grad|| <= grad_max (None: no clip)
    default_grad_max: float | None

    @property
    def params(self) -> np.ndarray:
        """Flat view of all learnable parameters (writes go into the approximator)."""
        ...

    @property
    def trace_slice(self) -> slice:
        """Part of ``params`` whose trace is clamped (docs/algorithms.md §4 replacing trace)."""
        ...

    def values(self, phi: np.ndarray) -> np.ndarray:
        """The values ``choose`` and ``evaluate`` start from (wire values q_i, or Q(x, .)); pass
        them to both (``values=``) to compute them once for one phi and one parameter vector."""
        ...

    def value(self, phi: np.ndarray) -> float:
        """V(x) = max_a Q(x, a)."""
        ...

    def q(self, phi: np.ndarray, a: Any) -> float:
        """Q(x, a)."""
        ...

    def grad(self, phi: np.ndarray, a: Any, out: np.ndarray | None = None) -> np.ndarray:
        """Flat dQ(x, a)/dparams (unclipped), written into ``out`` if given."""
        ...

    def evaluate(self, phi: np.ndarray, a: Any, grad_out: np.ndarray,
                 values: np.ndarray | None = None) -> tuple[float, float]:
        """(Q(x, a), V(x)) and the gradient into ``grad_out``, in one pass."""
        ...

    def choose(self, phi: np.ndarray, tau: float, rng: np.random.Generator,
               values: np.ndarray | None = None) -> Any:
        """An action drawn by the approximator's Boltzmann policy at temperature tau."""
        ...

    def constrain(self) -> None:
        """Project the parameters back onto their feasible set after an update."""
        ...

    def state_dict(self) -> dict[str, np.ndarray]: ...

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None: ...


def boltzmann_probabilities(values: np.ndarray, tau: float) -> np.ndarray:
    """pi(i) ∝ exp((v_i - v_max)/tau) (docs/algorithms.md §3 Exploration); tau <= 0 gives the greedy
    distribution (uniform over the maximisers)."""
    v = np.asarray(values, dtype=float)
    vmax = v.max()
    if tau <= 0.0:
        p = (v == vmax).astype(float)
    else:
        p = np.exp((v - vmax) / tau)
    return p / p.sum()


def boltzmann_index(values: np.ndarray, tau: float, rng: np.random.Generator) -> int:
    """One index drawn from ``boltzmann_probabilities(values, tau)`` with one uniform of rng."""
    cdf = np.cumsum(boltzmann_probabilities(values, tau))
    i = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
    return min(i, cdf.size - 1)


def clip_norm(g: np.ndarray, max_norm: float | None) -> np.ndarray:
    """In place: scale g so that ||g||_2 <= max_norm (SkyAI GradientMax, docs/algorithms.md §3)."""
    clipped_norm(g, max_norm)
    return g


def clipped_norm(g: np.ndarray, max_norm: float | None) -> float:
    """:func:`clip_norm` in place; returns ||g||_2 as computed before the clip, or inf when no
    clip applies (a bound on max_i |g_i| after it, with ``max_norm``, see qlambda.py)."""
    if max_norm is not None and max_norm > 0.0:
        norm = float(np.sqrt(np.dot(g, g)))
        if norm > max_norm:
            g *= max_norm / norm
        return norm
    return math.inf


def load_into(dst: np.ndarray, src: Any, name: str) -> None:
    """Copy ``src`` into the existing array ``dst`` (keeps views valid), checking the shape."""
    src = np.asarray(src, dtype=float)
    if src.shape != dst.shape:
        raise ValueError(f"{name}: shape {src.shape} does not match {dst.shape}")
    dst[...] = src
