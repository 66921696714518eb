"""The paper's DoF configurations (Fig. 3): command couplings C_U, state maps C_X, freeing.

A configuration's command u (dimension d) drives the 17 joint targets through q*_w = C_U u; its
state is x = C_X x_w in the layout (z, qw, qx, qy, qz | q (d) | v (3), w (3) | dq (d)), 11 + 2d
values, where x_w is the simulator's full 45-value state (robot.sim.Simulator.full_state).

C_X follows docs/algorithms.md A6: its joint blocks are pinv(C_U), so that C_X^# has C_U as joint
blocks and the freeing matrices are exact (SkyAI's C_X only selects the left joint of each
coupled group; A6 explains why that breaks LS-freeing).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

N_JOINTS = 17
N_BASE_POSE = 5  # z, qw, qx, qy, qz
N_BASE_VEL = 6  # vx, vy, vz, wx, wy, wz
FULL_STATE_DIM = N_BASE_POSE + N_JOINTS + N_BASE_VEL + N_JOINTS  # 45

#: Command dimension -> [(joint, sign), ...] for each configuration (docs/algorithms.md §2,
#: docs/humanoid-model.md §4).
COUPLINGS: dict[int, tuple[tuple[tuple[int, int], ...], ...]] = {
    3: (((1, 1), (3, 1), (4, 1), (6, 1)), ((8, 1), (13, 1)),
        ((9, 1), (14, 1), (10, -1), (15, -1))),
    4: (((1, 1), (3, 1)), ((4, 1), (6, 1)), ((8, 1), (9, -1), (10, 1)),
        ((13, 1), (14, -1), (15, 1))),
    5: (((1, 1), (4, 1)), ((3, 1), (6, 1)), ((8, 1), (13, 1)), ((9, 1), (14, 1)),
        ((10, 1), (15, 1))),
    6: (((1, 1), (4, 1)), ((3, 1), (6, 1)), ((7, 1), (12, -1)), ((8, 1), (13, 1)),
        ((9, 1), (14, 1)), ((10, 1), (15, 1))),
    7: (((1, 1), (4, 1)), ((2, 1), (5, -1)), ((3, 1), (6, 1)), ((7, 1), (12, -1)),
        ((8, 1), (13, 1)), ((9, 1), (14, 1)), ((10, 1), (15, 1))),
    16: tuple(((j, 1),) for j in range(1, 17)),
}

#: SkyAI's state joints (the left joint standing for each coupled group): used for naming and for
#: the BF-set bounds, not for the state map (see module docstring).
STATE_JOINTS: dict[int, tuple[int, ...]] = {
    3: (1, 8, 9),
    4: (1, 4, 10, 15),
    5: (1, 3, 8, 9, 10),
    6: (1, 3, 7, 8, 9, 10),
    7: (1, 2, 3, 7, 8, 9, 10),
    16: tuple(range(1, 17)),
}

#: The DoF configurations, by their number of DoF d (3, 4, 5, 6, 7, 16; Fig. 3).
DOF_CONFIGS = tuple(COUPLINGS)

#: Freeing directions (docs/algorithms.md A7): the exact inclusions among the configurations.
FREEING_DIRECTIONS: tuple[tuple[int, int], ...] = ((3, 5), (5, 6), (5, 7), (6, 7), (4, 16), (7, 16))


def _block_diag(*blocks: np.ndarray) -> np.ndarray:
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r += b.shape[0]
        c += b.shape[1]
    return out


@dataclass(frozen=True, eq=False)
class DofConfig:
    """One command/state space pair (Ũ_d, X_d)."""

    d: int
    C_U: np.ndarray  # (17, d)

    @property
    def name(self) -> str:
        return f"{self.d}dof"

    @property
    def state_dim(self) -> int:
        return 11 + 2 * self.d

    @property
    def C_X(self) -> np.ndarray:
        """(11 + 2d, 45): x = C_X x_w, joint blocks pinv(C_U) (A6)."""
        return _c_x(self.d)

    @property
    def cp(self) -> slice:
        """Where C_p(x), the joint angles, sit in x."""
        return slice(N_BASE_POSE, N_BASE_POSE + self.d)

    @property
    def cd(self) -> slice:
        """Where C_d(x), the joint rates, sit in x."""
        return slice(N_BASE_POSE + self.d + N_BASE_VEL, self.state_dim)

    @property
    def state_joints(self) -> tuple[int, ...]:
        return STATE_JOINTS[self.d]

    def to_full(self, u: np.ndarray) -> np.ndarray:
        """The 17 joint targets q*_w = C_U u; joints not driven get 0."""
        return self.C_U @ np.asarray(u, dtype=float)

    def from_full(self, x_w: np.ndarray) -> np.ndarray:
        """x = C_X x_w."""
        return self.C_X @ np.asarray(x_w, dtype=float)

    def joint_bounds(self, limits: list[tuple[float, float]]) -> np.ndarray:
        """(d, 2): the range of each command dimension, from its state joint's limits."""
        return np.array([limits[j] for j in self.state_joints])


@cache
def _c_u(d: int) -> np.ndarray:
    c = np.zeros((N_JOINTS, d))
    for k, group in enumerate(COUPLINGS[d]):
        for joint, sign in group:
            c[joint, k] = sign
    c.setflags(write=False)
    return c


@cache
def _c_x(d: int) -> np.ndarray:
    p = np.linalg.pinv(_c_u(d))
    c = _block_diag(np.eye(N_BASE_POSE), p, np.eye(N_BASE_VEL), p)
    c.setflags(write=False)
    return c


@cache
def dof_config(d: int) -> DofConfig:
    """The configuration with d commanded DoF (3, 4, 5, 6, 7 or 16)."""
    if d not in COUPLINGS:
        known = ", ".join(map(str, DOF_CONFIGS))
        raise ValueError(f"unknown DoF configuration {d!r}; use one of: {known}")
    return DofConfig(d=d, C_U=_c_u(d))


def all_configs() -> list[DofConfig]:
    return [dof_config(d) for d in DOF_CONFIGS]


@cache
def freeing(src: int, dst: int) -> tuple[np.ndarray, np.ndarray]:
    """Freeing matrices (eq. 7): D_U = C_U,dst^# C_U,src and D_X = C_X,dst C_X,src^#."""
    if (src, dst) not in FREEING_DIRECTIONS:
        known = ", ".join(f"{a}->{b}" for a, b in FREEING_DIRECTIONS)
        raise ValueError(f"no freeing direction {src}->{dst}; the directions are: {known}")
    s, t = dof_config(src), dof_config(dst)
    d_u = np.linalg.pinv(t.C_U) @ s.C_U
    d_x = t.C_X @ np.linalg.pinv(s.C_X)
    for m in (d_u, d_x):
        m[np.abs(m) < 1e-12] = 0.0  # exact zeros where the inclusion has them
        m.setflags(write=False)
    return d_u, d_x
