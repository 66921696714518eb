"""Normalised Gaussian network (NGnet) basis functions (docs/algorithms.md §1).

A BF set is K Gaussians over n state dimensions ``dims`` (indices into the state vector x of a
DoF configuration, robot/dof.py). Only those dimensions are evaluated: SkyAI's "don't care"
dimensions (inverse variance 1e-6) are almost constant over the units and cancel in the
normalisation (docs/algorithms.md §1), so a set simply leaves them out of ``dims``.

Features are phi_k(x) = G_k(x) / sum_j G_j(x) with
G_k(x) = sqrt(det Lambda_k) exp(-1/2 (x - mu_k)^T Lambda_k (x - mu_k)), Lambda_k = Sigma_k^-1,
computed as a softmax of log G_k (the (2 pi)^(-n/2) factor is common to all units and dropped).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

#: sqrt-eigenvalue (sigma) above which a direction counts as "don't care" in d_k (§1).
SIGMA_IGNORE = 500.0
#: Rows of a batch evaluated at once (bounds the (rows, K, n) temporaries to a few MiB).
_BATCH_ROWS = 256

StateDims = slice | Sequence[int] | np.ndarray
#: The quadratic forms (x - mu_k)^T Lambda_k (x - mu_k) of full inverse covariances.
_QUAD = "nkd,kde,nke->nk"


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _softmax_rows(logits: np.ndarray) -> np.ndarray:
    """Softmax over the last axis, shifted by the row maximum (no overflow, never all-zero)."""
    z = logits - logits.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z


def _as_indices(state_dims: StateDims, size: int | None = None) -> np.ndarray:
    if isinstance(state_dims, slice):
        stop = state_dims.stop if state_dims.stop is not None else size
        if stop is None:
            raise ValueError("an open-ended slice needs a known size")
        return np.arange(*slice(state_dims.start, stop, state_dims.step).indices(stop))
    return np.asarray(state_dims, dtype=int).reshape(-1)


@dataclass(frozen=True, eq=False)
class NGnet:
    """K normalised Gaussians over the state dimensions ``dims`` (docs/algorithms.md §1).

    Give exactly one of ``inv_sigma_diag`` (K, n), the diagonal of each Sigma_k^-1, or
    ``inv_sigma`` (K, n, n), the full (symmetric positive definite) Sigma_k^-1.
    """

    mu: np.ndarray
    dims: np.ndarray
    inv_sigma_diag: np.ndarray | None = None
    inv_sigma: np.ndarray | None = None
    _half_logdet: np.ndarray = field(init=False, repr=False)
    _paths: dict[int, list[Any]] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        mu = _readonly(self.mu)
        if mu.ndim != 2:
            raise ValueError(f"mu must be (K, n), got shape {mu.shape}")
        k, n = mu.shape
        dims = np.array(self.dims, dtype=int).reshape(-1)
        dims.setflags(write=False)
        if dims.shape != (n,):
            raise ValueError(f"dims has {dims.size} entries, mu has n = {n} columns")
        if (self.inv_sigma_diag is None) == (self.inv_sigma is None):
            raise ValueError("give exactly one of inv_sigma_diag and inv_sigma")
        if self.inv_sigma_diag is not None:
            lam = _readonly(np.broadcast_to(self.inv_sigma_diag, (k, n)))
            if np.any(lam <= 0):
                raise ValueError("inv_sigma_diag must be positive")
            half_logdet = 0.5 * np.log(lam).sum(axis=1)
            object.__setattr__(self, "inv_sigma_diag", lam)
        else:
            assert self.inv_sigma is not None  # exactly one of the two (checked above)
            lam = _readonly(np.broadcast_to(self.inv_sigma, (k, n, n)))
            sign, logdet = np.linalg.slogdet(lam)
            if np.any(sign <= 0):
                raise ValueError("every inv_sigma must be positive definite")
            half_logdet = 0.5 * logdet
            object.__setattr__(self, "inv_sigma", lam)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "_half_logdet", _readonly(half_logdet))

    # ----------------------------------------------------------------- shape
    @property
    def K(self) -> int:  # noqa: N802 - the paper's symbol
        return self.mu.shape[0]

    @property
    def n(self) -> int:
        return self.mu.shape[1]

    @property
    def is_diagonal(self) -> bool:
        return self.inv_sigma_diag is not None

    def covariances(self) -> np.ndarray:
        """(K, n, n) Sigma_k."""
        if self.inv_sigma_diag is not None:
            k, n = self.mu.shape
            out = np.zeros((k, n, n))
            out[:, np.arange(n), np.arange(n)] = 1.0 / self.inv_sigma_diag
            return out
        assert self.inv_sigma is not None
        return np.linalg.inv(self.inv_sigma)

    # -------------------------------------------------------------- features
    def log_gaussians_batch(self, X: np.ndarray) -> np.ndarray:  # noqa: N803
        """(N, K) log G_k(x) up to the common (2 pi)^(-n/2) factor, for states X (N, >max dim)."""
        z = np.asarray(X, dtype=float)[:, self.dims]  # (N, n)
        diff = z[:, None, :] - self.mu[None, :, :]  # (N, K, n)
        if self.inv_sigma_diag is not None:
            quad = (diff * diff * self.inv_sigma_diag[None, :, :]).sum(axis=-1)
        else:
            assert self.inv_sigma is not None
            quad = np.einsum(_QUAD, diff, self.inv_sigma, diff,
                             optimize=self._quad_path(diff.shape[0]))
        return self._half_logdet[None, :] - 0.5 * quad

    def _quad_path(self, rows: int) -> list[Any]:
        """``np.einsum``'s optimize=True contraction order of the quadratic form for ``rows``
        states, found once per row count (the search costs more than the contraction at K=600,
        and the same order gives the same result)."""
        path = self._paths.get(rows)
        if path is None:
            k, n = self.mu.shape
            assert self.inv_sigma is not None  # only full inverse covariances have one
            diff = np.empty((rows, k, n))  # the shapes of the operands
            path = self._paths[rows] = np.einsum_path(_QUAD, diff, self.inv_sigma, diff,
                                                      optimize=True)[0]
        return path

    def features_batch(self, X: np.ndarray) -> np.ndarray:  # noqa: N803
        """(N, K) phi(x) for each row of X: softmax of log G_k (docs/algorithms.md §1)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))  # noqa: N806
        out = np.empty((X.shape[0], self.K))
        for start in range(0, X.shape[0], _BATCH_ROWS):
            rows = slice(start, start + _BATCH_ROWS)
            out[rows] = _softmax_rows(self.log_gaussians_batch(X[rows]))
        return out

    def features(self, x: np.ndarray) -> np.ndarray:
        """(K,) phi(x) of one state x (the full configuration state; ``dims`` are read): the
        row of ``features_batch``, without its batching."""
        return _softmax_rows(self.log_gaussians_batch(np.asarray(x, dtype=float)[None, :]))[0]

    # ----------------------------------------------------- DCOB neighbourhood
    def positions_of(self, state_dims: StateDims) -> np.ndarray:
        """Positions within ``dims`` of the given state indices (all must be BF dims)."""
        wanted = _as_indices(state_dims, size=int(self.dims.max()) + 1 if self.n else 0)
        lookup = {int(s): i for i, s in enumerate(self.dims)}
        missing = [int(s) for s in wanted if int(s) not in lookup]
        if missing:
            raise ValueError(f"state dims {missing} are not BF dims {self.dims.tolist()}")
        return np.array([lookup[int(s)] for s in wanted], dtype=int)

    def centres(self, state_dims: StateDims) -> np.ndarray:
        """(K, len(state_dims)) the centres' coordinates on the given state dims (C_p mu_k)."""
        return self.mu[:, self.positions_of(state_dims)]

    def neighbour_distances(self, cp_dims: StateDims) -> np.ndarray:
        """(K,) DCOB's neighbour distances (docs/algorithms.md §1, used in §2 and §3):

        d_k = max(min_{k' != k} ||C_p mu_k - C_p mu_k'||_2, sqrt lambda_max(C_p Sigma_k C_p^T)).

        ``cp_dims`` are the state indices of the joint angles (e.g. ``DofConfig.cp``). Square
        roots of eigenvalues above 500 are ignored; if all are, the term is 500 (§1).
        With K = 1 the nearest-centre term is 0.
        """
        pos = self.positions_of(cp_dims)
        p = self.mu[:, pos]
        if self.K > 1:
            nearest = cKDTree(p).query(p, k=2)[0][:, 1]
        else:
            nearest = np.zeros(self.K)
        if self.inv_sigma_diag is not None:
            sd = 1.0 / np.sqrt(self.inv_sigma_diag[:, pos])  # eigenvalues of a diagonal block
        else:
            block = self.covariances()[:, pos[:, None], pos[None, :]]
            sd = np.sqrt(np.clip(np.linalg.eigvalsh(block), 0.0, None))
        kept = np.where(sd <= SIGMA_IGNORE, sd, -np.inf).max(axis=1)
        spread = np.where(np.isfinite(kept), kept, SIGMA_IGNORE)
        return np.maximum(nearest, spread)

    # ------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict[str, np.ndarray]:
        """Plain numpy arrays: ``mu``, ``dims`` and ``inv_sigma_diag`` or ``inv_sigma``."""
        out = {"mu": np.array(self.mu), "dims": np.array(self.dims)}
        if self.inv_sigma_diag is not None:
            out["inv_sigma_diag"] = np.array(self.inv_sigma_diag)
        else:
            out["inv_sigma"] = np.array(self.inv_sigma)
        return out

    @classmethod
    def from_state_dict(cls, state: dict[str, np.ndarray]) -> NGnet:
        diag = state.get("inv_sigma_diag")
        full = state.get("inv_sigma")
        return cls(
            mu=np.asarray(state["mu"]),
            dims=np.asarray(state["dims"]),
            inv_sigma_diag=None if diag is None else np.asarray(diag),
            inv_sigma=None if full is None else np.asarray(full),
        )
