"""Wire-fitting action-value function of WF-DCOB (docs/algorithms.md §3; Baird & Klopf; SkyAI
avf_wire_fitting_smpl.cpp / avf_wire_fitting_disc.cpp).

W wires, wire i = k*N_I + j for BF k and interval option j. Wire i has value weights theta_i
(K,), so q_i(x) = theta_i^T phi(x), and a constant action U_i = (g_i, q_trg,i) in R^{1+D}.
Q(x, a) is the wire-fitting interpolation of the q_i, V(x) = max_i q_i, the greedy action is
U_m with m = argmax_i q_i. After every parameter update ``constrain`` keeps g_i in its own
interval range I_R[j] and q_trg,i within d_k of its BF centre C_p mu_k (SkyAI dckSpheres).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from lsf.learners.approximator import boltzmann_index, boltzmann_probabilities, load_into

#: WF-DCOB interval ranges I_R [P §4.2, S]
DEFAULT_I_R: tuple[tuple[float, float], ...] = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.3))
#: SkyAI humanoid SmoothingFactor c and Tiny eps (docs/algorithms.md §3, §8-A16)
DEFAULT_C = 1e-3
DEFAULT_EPS = 1e-4


class Interpolation(NamedTuple):
    """Intermediate quantities of the interpolator at (x, a) (docs/algorithms.md §3)."""

    q: np.ndarray  # (W,) wire values q_i
    m: int  # argmax_i q_i
    inv_d: np.ndarray  # (W,) 1/D_i(a)
    s: float  # S = sum_i 1/D_i
    value: float  # Q(x, a)


class WireFitting:
    """Wire-fitting AVF with parameters theta (W, K) and U (W, 1+D), views of one flat vector.

    Constraint data, per wire: ``g_range`` (W, 2) = I_R[j] of wire i, ``centres`` (W, D) =
    C_p mu_k of its BF, ``radii`` (W,) = d_k of its BF.
    """

    #: SkyAI WF: only theta's trace is clamped, TraceMax = 1e10 (so traces accumulate) (§4)
    default_trace_max: float | None = 1e10
    #: SkyAI GradientMax = 1.0 on the full (theta, U) gradient (§3)
    default_grad_max: float | None = 1.0

    def __init__(
        self,
        theta: np.ndarray,
        u: np.ndarray,
        g_range: np.ndarray,
        centres: np.ndarray,
        radii: np.ndarray,
        c: float = DEFAULT_C,
        eps: float = DEFAULT_EPS,
        metric: np.ndarray | None = None,
    ) -> None:
        theta = np.asarray(theta, dtype=float)
        u = np.asarray(u, dtype=float)
        if theta.ndim != 2 or u.ndim != 2 or u.shape[0] != theta.shape[0] or u.shape[1] < 2:
            raise ValueError(f"need theta (W, K) and U (W, 1+D), got {theta.shape}, {u.shape}")
        w, k = theta.shape
        d = u.shape[1] - 1
        self._params = np.empty(w * k + w * (1 + d))
        self.theta = self._params[: w * k].reshape(w, k)  # view
        self.U = self._params[w * k :].reshape(w, 1 + d)  # view
        self.theta[...] = theta
        self.U[...] = u
        self.g_range = np.array(np.broadcast_to(g_range, (w, 2)), dtype=float)
        self.centres = np.array(np.broadcast_to(centres, (w, d)), dtype=float)
        self.radii = np.array(np.broadcast_to(radii, (w,)), dtype=float)
        if np.any(self.g_range[:, 0] > self.g_range[:, 1]):
            raise ValueError("g_range rows must be (low, high)")
        self.c = float(c)
        self.eps = float(eps)
        #: Action metric M of ||a - U_i||_M^2 (None: the identity, SkyAI's). [D] LS-freeing sets
        #: it so that distances between mapped actions equal the source's (eqs. 9–10 exact).
        self.metric = None if metric is None else np.array(metric, dtype=float)
        if self.metric is not None and self.metric.shape != (1 + d, 1 + d):
            raise ValueError(f"metric must be ({1 + d}, {1 + d}), got {self.metric.shape}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dcob(
        cls,
        centres: np.ndarray,
        d_k: np.ndarray,
        i_r: Sequence[tuple[float, float]] = DEFAULT_I_R,
        c: float = DEFAULT_C,
        eps: float = DEFAULT_EPS,
    ) -> WireFitting:
        """Initialise from DCOB (docs/algorithms.md §3 Initialization): theta = 0 and wire
        i = k*N_I + j has U_i = (midpoint of I_R[j], C_p mu_k).

        ``centres`` (K, D) are the BF centres in joint-angle space C_p mu_k, ``d_k`` (K,) their
        neighbour distances (NGnet.centres / NGnet.neighbour_distances give both).
        """
        centres = np.atleast_2d(np.asarray(centres, dtype=float))
        k, _ = centres.shape
        d_k = np.broadcast_to(np.asarray(d_k, dtype=float), (k,))
        ranges = np.asarray(i_r, dtype=float).reshape(-1, 2)
        n_i = ranges.shape[0]
        g_range = np.tile(ranges, (k, 1))  # row k*N_I + j = I_R[j]
        wire_centres = np.repeat(centres, n_i, axis=0)
        u = np.hstack([g_range.mean(axis=1, keepdims=True), wire_centres])
        return cls(
            theta=np.zeros((k * n_i, k)),
            u=u,
            g_range=g_range,
            centres=wire_centres,
            radii=np.repeat(d_k, n_i),
            c=c,
            eps=eps,
        )

    @classmethod
    def from_state_dict(cls, state: dict[str, np.ndarray]) -> WireFitting:
        return cls(
            theta=state["theta"],
            u=state["U"],
            g_range=state["g_range"],
            centres=state["centres"],
            radii=state["radii"],
            c=float(state["c"]),
            eps=float(state["eps"]),
            metric=state.get("metric"),
        )

    # ------------------------------------------------------------------ shapes
    @property
    def n_wires(self) -> int:
        return self.theta.shape[0]

    @property
    def n_features(self) -> int:
        return self.theta.shape[1]

    @property
    def action_dim(self) -> int:
        """1 + D."""
        return self.U.shape[1]

    @property
    def params(self) -> np.ndarray:
        return self._params

    @property
    def trace_slice(self) -> slice:
        """The theta part of ``params`` (only its trace is clamped, §4)."""
        return slice(0, self.theta.size)

    # ------------------------------------------------------------------ values
    def wire_values(self, phi: np.ndarray) -> np.ndarray:
        """(W,) q_i(x) = theta_i^T phi(x)."""
        return self.theta @ phi

    values = wire_values  # the approximator protocol's name

    def interpolate(self, phi: np.ndarray, a: np.ndarray,
                    values: np.ndarray | None = None) -> Interpolation:
        """The interpolator at (x, a) (docs/algorithms.md §3):
        D_i = ||a - U_i||^2 + c (q_max - q_i) + eps, Q = (sum_i q_i/D_i) / (sum_i 1/D_i).
        ``values``: q = wire_values(phi) if already computed with these parameters."""
        q = self.theta @ phi if values is None else values
        m = int(np.argmax(q))
        diff = self.U - np.asarray(a, dtype=float)
        if self.metric is None:
            dist = np.einsum("ij,ij->i", diff, diff)
        else:
            dist = np.einsum("ij,ij->i", diff @ self.metric, diff)
        inv_d = 1.0 / (dist + self.c * (q[m] - q) + self.eps)
        s = float(inv_d.sum())
        return Interpolation(q, m, inv_d, s, float(q @ inv_d) / s)

    def value(self, phi: np.ndarray) -> float:
        """V(x) = q_max."""
        return float(np.max(self.theta @ phi))

    def q(self, phi: np.ndarray, a: np.ndarray) -> float:
        """Q(x, a) by the interpolator."""
        return self.interpolate(phi, a).value

    def greedy_wire(self, phi: np.ndarray) -> int:
        """m = argmax_i q_i(x); the greedy action is U_m and its value is q_max = V(x)."""
        return int(np.argmax(self.theta @ phi))

    def greedy(self, phi: np.ndarray) -> tuple[np.ndarray, float]:
        """(a* = U_m, V(x) = q_max): SkyAI's greedy output, whose value is q_max itself (§3)."""
        q = self.theta @ phi
        m = int(np.argmax(q))
        return self.U[m].copy(), float(q[m])

    # ------------------------------------------------------------------ gradient
    def _grad_from(
        self, phi: np.ndarray, a: np.ndarray, it: Interpolation, out: np.ndarray
    ) -> np.ndarray:
        """Exact dQ/dtheta (W, K) and dQ/dU (W, 1+D) at (x, a), vectorised over wires (§3):
        dQ/dq_j = (1/S)[1/D_j + c(q_j - Q)/D_j^2 + c[j=m](Q sum_i 1/D_i^2 - sum_i q_i/D_i^2)],
        dQ/dtheta_j = dQ/dq_j phi,   dQ/dU_j = 2/(S D_j^2) (Q - q_j)(U_j - a)."""
        q, m, inv_d, s, qa = it
        inv_d2 = inv_d * inv_d
        dq = inv_d + self.c * (q - qa) * inv_d2
        dq[m] += self.c * (qa * inv_d2.sum() - q @ inv_d2)
        dq /= s
        w, k = self.theta.shape
        g_theta = out[: w * k].reshape(w, k)
        np.multiply.outer(dq, phi, out=g_theta)
        g_u = out[w * k :].reshape(self.U.shape)
        np.subtract(self.U, np.asarray(a, dtype=float), out=g_u)
        if self.metric is not None:
            g_u[...] = g_u @ self.metric  # d||U_j - a||_M^2 / dU_j = 2 M (U_j - a)
        g_u *= ((2.0 / s) * inv_d2 * (qa - q))[:, None]
        return out

    def grad(self, phi: np.ndarray, a: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Flat (theta, U) gradient of Q(x, a), unclipped (the Q(lambda) core clips it)."""
        if out is None:
            out = np.empty_like(self._params)
        return self._grad_from(phi, a, self.interpolate(phi, a), out)

    def grad_theta_u(self, phi: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dQ/dtheta (W, K), dQ/dU (W, 1+D)) as separate arrays (views of one new buffer)."""
        g = self.grad(phi, a)
        w, k = self.theta.shape
        return g[: w * k].reshape(w, k), g[w * k :].reshape(self.U.shape)

    def evaluate(self, phi: np.ndarray, a: np.ndarray, grad_out: np.ndarray,
                 values: np.ndarray | None = None) -> tuple[float, float]:
        it = self.interpolate(phi, a, values)
        self._grad_from(phi, a, it, grad_out)
        return it.value, float(it.q[it.m])

    # ------------------------------------------------------------------ policy
    def boltzmann_probabilities(self, phi: np.ndarray, tau: float) -> np.ndarray:
        """(W,) pi(i) ∝ exp((q_i - q_max)/tau) (§3 Exploration)."""
        return boltzmann_probabilities(self.theta @ phi, tau)

    def boltzmann(self, phi: np.ndarray, tau: float, rng: np.random.Generator,
                  values: np.ndarray | None = None) -> int:
        """A wire index i ~ pi(i) ∝ exp((q_i - q_max)/tau); no action noise (§3)."""
        return boltzmann_index(self.theta @ phi if values is None else values, tau, rng)

    def choose(self, phi: np.ndarray, tau: float, rng: np.random.Generator,
               values: np.ndarray | None = None) -> np.ndarray:
        """The action a = U_i (a copy, (1+D,)) of a Boltzmann-drawn wire i."""
        return self.U[self.boltzmann(phi, tau, rng, values)].copy()

    # ------------------------------------------------------------------ constraint
    def constrain(self) -> None:
        """SkyAI dckSpheres (§3): g_i clipped to I_R[j]; q_trg,i pulled back onto the L2
        sphere of radius d_k around C_p mu_k when it is outside."""
        g = self.U[:, 0]
        np.clip(g, self.g_range[:, 0], self.g_range[:, 1], out=g)
        offset = self.U[:, 1:] - self.centres
        norm = np.sqrt(np.einsum("ij,ij->i", offset, offset))
        out = norm > self.radii
        if np.any(out):
            scale = self.radii[out] / norm[out]
            self.U[out, 1:] = self.centres[out] + offset[out] * scale[:, None]

    # ------------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "theta": self.theta.copy(),
            "U": self.U.copy(),
            "g_range": self.g_range.copy(),
            "centres": self.centres.copy(),
            "radii": self.radii.copy(),
            "c": np.array(self.c),
            "eps": np.array(self.eps),
            **({} if self.metric is None else {"metric": self.metric.copy()}),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Load into this object (sizes must match; use ``from_state_dict`` otherwise)."""
        load_into(self.theta, state["theta"], "theta")
        load_into(self.U, state["U"], "U")
        load_into(self.g_range, state["g_range"], "g_range")
        load_into(self.centres, state["centres"], "centres")
        load_into(self.radii, state["radii"], "radii")
        self.c = float(state["c"])
        self.eps = float(state["eps"])
        metric = state.get("metric")
        self.metric = None if metric is None else np.array(metric, dtype=float)
