"""Our own NGnet BF sets: grid and bubble-packing generators and the default set per DoF.

The generators follow SkyAI's gen-grid and gen-bubble (docs/humanoid-model.md §6); they
are pure functions of their arguments (the bubble packing takes an explicit seed). The default
sets (docs/algorithms.md §1: SkyAI's sizes and widths for each DoF configuration) are generated once
by :func:`generate_default_bfsets` (``python -m lsf.learners.bfsets``), stored as .npz files in
``bfsets_data/`` and only loaded afterwards (:func:`default_bfset`).
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from lsf.learners.ngnet import NGnet
from robot.dof import STATE_JOINTS, dof_config

#: Inverse variance of a "don't care" dimension (sigma = 1000; docs/humanoid-model.md §6).
DONT_CARE_INV_SIGMA = 1e-6
DATA_DIR = Path(__file__).with_name("bfsets_data")

Bounds = Sequence[tuple[float, float]] | np.ndarray


def _bounds(bounds: Bounds) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2:
        raise ValueError(f"bounds must be (n, 2) [min, max] rows, got shape {b.shape}")
    if np.any(b[:, 0] > b[:, 1]):
        raise ValueError("bounds need min <= max in every dimension")
    return b[:, 0].copy(), b[:, 1].copy()


def _dims(dims: Sequence[int] | np.ndarray | None, n: int) -> np.ndarray:
    out = np.arange(n) if dims is None else np.asarray(dims, dtype=int).reshape(-1)
    if out.shape != (n,):
        raise ValueError(f"dims has {out.size} entries for {n} bounded dimensions")
    return out


# --------------------------------------------------------------------------------------- grid
def grid_centres(levels: Sequence[int], bounds: Bounds) -> np.ndarray:
    """(prod N_r, n) centres min_r + k (max_r - min_r)/(N_r - 1), the midpoint when N_r = 1.

    Every combination of levels is used; the first dimension changes fastest (gen-grid,
    docs/humanoid-model.md §6).
    """
    lo, hi = _bounds(bounds)
    lv = np.asarray(levels, dtype=int)
    if lv.shape != lo.shape or np.any(lv < 1):
        raise ValueError("levels must give a positive count for every bounded dimension")
    axes = [
        lo[r] + np.arange(lv[r]) * (hi[r] - lo[r]) / (lv[r] - 1)
        if lv[r] > 1
        else np.array([0.5 * (lo[r] + hi[r])])
        for r in range(lv.size)
    ]
    # 'ij' indexing makes the last listed axis fastest; list the axes reversed.
    mesh = np.meshgrid(*axes[::-1], indexing="ij")
    return np.stack([m.ravel() for m in mesh[::-1]], axis=1)


def grid_auto_inv_sigma(levels: Sequence[int], bounds: Bounds) -> np.ndarray:
    """(n,) gen-grid's "auto" widths: sigma_r = 0.375 (max_r - min_r)/(N_r - 1), as 1/sigma^2.

    A dimension with min = max (or, where gen-grid would divide by zero, a single level) gets
    the don't-care value 1e-6: its centres are all equal, so it cancels anyway.
    """
    lo, hi = _bounds(bounds)
    lv = np.asarray(levels, dtype=float)
    span = hi - lo
    flat = (span == 0) | (lv < 2)
    sigma = 0.375 * span / np.where(flat, 1.0, lv - 1)
    return np.where(flat, DONT_CARE_INV_SIGMA, 1.0 / np.where(flat, 1.0, sigma) ** 2)


def grid(
    levels: Sequence[int],
    bounds: Bounds,
    sigma: Literal["auto"] | Sequence[float] | np.ndarray = "auto",
    dims: Sequence[int] | np.ndarray | None = None,
) -> NGnet:
    """A grid NGnet (gen-grid, docs/humanoid-model.md §6), diagonal and shared by all units.

    ``sigma`` is "auto" or the per-dimension standard deviations; ``dims`` are the state
    indices the dimensions stand for (default 0..n-1).
    """
    mu = grid_centres(levels, bounds)
    if isinstance(sigma, str):
        if sigma != "auto":
            raise ValueError(f"sigma must be 'auto' or an array, got {sigma!r}")
        inv = grid_auto_inv_sigma(levels, bounds)
    else:
        s = np.broadcast_to(np.asarray(sigma, dtype=float), (mu.shape[1],))
        inv = 1.0 / s**2
    return NGnet(mu=mu, dims=_dims(dims, mu.shape[1]), inv_sigma_diag=np.tile(inv, (len(mu), 1)))


# ------------------------------------------------------------------------------------ bubbles
#: gen-bubble's constants (docs/humanoid-model.md §6).
SPRING_K = 1.0
BUBBLE_MASS, BUBBLE_DAMPING = 5.0, 2.0
RADIUS_MASS, RADIUS_DAMPING, RADIUS_FORCE = 5.0, 10.0, 0.1
STOP_WINDOW, STOP_RATIO = 100, 0.0002
#: Verlet-list skin, as a fraction of R (only a speed-up: the forces are exact).
PAIR_SKIN = 0.1


@dataclass(frozen=True)
class BubblePacking:
    """Result of :func:`pack_bubbles`: the centres, the common radius R and the run's length."""

    centres: np.ndarray
    radius: float
    steps: int
    converged: bool


@dataclass
class _BubbleState:
    """Positions, velocities, radius and a Verlet list of the pairs that can overlap."""

    c: np.ndarray  # (K, n) centres
    v: np.ndarray  # (K, n) velocities
    r: float  # common radius
    rv: float = 0.0  # radius speed
    #: (P, K) incidence of the candidate pairs (i, j): +1 in column i, -1 in column j, so that
    #: pairs @ c = c_i - c_j and pairs.T @ f scatters a pair force onto both bubbles.
    pairs: sparse.csr_array | None = None
    pairs_t: sparse.csr_array | None = None
    c_built: np.ndarray | None = None  # centres when the list was built
    r_built: float = 0.0
    skin_built: float = 0.0

    def refresh_pairs(self) -> None:
        """Rebuild the candidate pairs (distance < 2R + skin) once a pair could have moved in.

        Two centres approach by at most twice the largest displacement since the build, and
        the contact distance grows by 2 dR, so the list stays exact while their sum < skin.
        """
        if self.c_built is not None:
            moved = float(np.sqrt(((self.c - self.c_built) ** 2).sum(axis=1)).max())
            if 2.0 * moved + 2.0 * max(self.r - self.r_built, 0.0) < self.skin_built:
                return
        skin = PAIR_SKIN * self.r
        ij = cKDTree(self.c).query_pairs(2.0 * self.r + skin, output_type="ndarray")
        p = len(ij)
        rows = np.repeat(np.arange(p), 2)
        vals = np.tile([1.0, -1.0], p)
        shape = (p, len(self.c))
        self.pairs = sparse.csr_array((vals, (rows, ij.ravel())), shape=shape)
        self.pairs_t = self.pairs.T.tocsr()
        self.c_built, self.r_built, self.skin_built = self.c.copy(), self.r, skin


def _contact_forces(s: _BubbleState) -> tuple[np.ndarray, float]:
    """Pair repulsion k(2R - dist) along the line of centres; also the largest overlap force."""
    s.refresh_pairs()
    diff = s.pairs @ s.c  # c_i - c_j
    dist = np.sqrt(np.einsum("pd,pd->p", diff, diff))
    overlap = np.clip(2.0 * s.r - dist, 0.0, None)
    f = diff * (SPRING_K * overlap / np.maximum(dist, 1e-12))[:, None]  # on i, away from j
    return s.pairs_t @ f, SPRING_K * float(overlap.max(initial=0.0))


def _boundary_forces(
    c: np.ndarray, r: float, lo: np.ndarray, hi: np.ndarray, margin: float
) -> tuple[np.ndarray, float]:
    """Push-back k x excess past min + mR / max - mR; none in dimensions with min = max."""
    free = lo < hi
    below = np.where(free, np.clip(lo + margin * r - c, 0.0, None), 0.0)
    above = np.where(free, np.clip(c - (hi - margin * r), 0.0, None), 0.0)
    biggest = max(float(below.max(initial=0.0)), float(above.max(initial=0.0)))
    return SPRING_K * (below - above), SPRING_K * biggest


def _bubble_step(
    s: _BubbleState, lo: np.ndarray, hi: np.ndarray, margin: float, dt: float
) -> float:
    """One explicit-Euler step of the damped bubble dynamics; returns the largest acceleration."""
    f_pair, worst_pair = _contact_forces(s)
    f_wall, worst_wall = _boundary_forces(s.c, s.r, lo, hi, margin)
    f_radius = RADIUS_FORCE - max(worst_pair, worst_wall) - RADIUS_DAMPING * s.rv
    force = f_pair + f_wall - BUBBLE_DAMPING * s.v
    s.r += dt * s.rv
    s.rv += dt * f_radius / RADIUS_MASS
    s.c += dt * s.v
    s.v += (dt / BUBBLE_MASS) * force
    s.r = max(s.r, 0.0)
    acc_bubbles = float(np.sqrt((force * force).sum(axis=1)).max()) / BUBBLE_MASS
    return max(abs(f_radius) / RADIUS_MASS, acc_bubbles)


def pack_bubbles(
    n: int,
    bounds: Bounds,
    margin: float = 0.2,
    seed: int = 0,
    step: float = 0.1,
    max_steps: int = 50_000,
) -> BubblePacking:
    """Bubble packing (gen-bubble, docs/humanoid-model.md §6) of n equal spheres in a box.

    Start: centres uniform in the box, R = 0.5 (mean range) / n^(1/dim). Then damped dynamics
    (explicit Euler, ``step``) until the 100-step moving average of the largest acceleration
    falls below 0.0002 x the first step's, or ``max_steps``.

    The walls are springs, so a bubble pressed by its neighbours (overlap up to ~0.1, where the
    radius force settles) can end up to ~0.1 - mR past a bound. SkyAI leaves it there; we clip
    the final centres into the box, which changes nothing unless mR < ~0.1 (the default sets
    have mR >= 0.11 and lie 0.01-0.15 inside their bounds).
    """
    lo, hi = _bounds(bounds)
    if n < 1:
        raise ValueError("need at least one bubble")
    rng = np.random.default_rng(seed)
    c0 = lo + (hi - lo) * rng.random((n, lo.size))
    r0 = 0.5 * float(np.mean(hi - lo)) / n ** (1.0 / lo.size)
    s = _BubbleState(c=c0, v=np.zeros_like(c0), r=r0, rv=0.0)
    first = _bubble_step(s, lo, hi, margin, step)
    window = np.full(STOP_WINDOW, first)  # the moving average starts filled with the first
    steps, converged = 1, False
    while steps < max_steps:
        window[steps % STOP_WINDOW] = _bubble_step(s, lo, hi, margin, step)
        steps += 1
        if window.mean() < STOP_RATIO * first:
            converged = True
            break
    centres = np.clip(s.c, lo, hi)  # the walls are soft (see the docstring)
    return BubblePacking(centres=centres, radius=s.r, steps=steps, converged=converged)


def bubble(
    n: int,
    bounds: Bounds,
    sratio: float = 0.6,
    margin: float = 0.2,
    seed: int = 0,
    dims: Sequence[int] | np.ndarray | None = None,
    step: float = 0.1,
    max_steps: int = 50_000,
) -> NGnet:
    """A bubble-packed NGnet: centres from :func:`pack_bubbles`, sigma = sratio R for every unit
    and dimension (don't-care 1e-6 where min = max; docs/humanoid-model.md §6)."""
    packing = pack_bubbles(n, bounds, margin=margin, seed=seed, step=step, max_steps=max_steps)
    if not packing.converged:
        warnings.warn(
            f"bubble packing of {n} units stopped at max_steps={max_steps} before settling",
            RuntimeWarning,
            stacklevel=2,
        )
    lo, hi = _bounds(bounds)
    inv = np.where(lo < hi, 1.0 / (sratio * packing.radius) ** 2, DONT_CARE_INV_SIGMA)
    return NGnet(
        mu=packing.centres,
        dims=_dims(dims, lo.size),
        inv_sigma_diag=np.tile(inv, (n, 1)),
    )


# ------------------------------------------------------------------------------- default sets
QY_STATE_INDEX = 3
QY_RANGE = (-1.0, 1.0)
#: Centre ranges per joint: the rounded joint limits (docs/humanoid-model.md §1.2) that SkyAI's
#: grid files span (q1 [-1.57, 3.14], ..., q9 [-2.45, 0.18], q10 +-3.14); q2 and q7 from §1.2.
JOINT_RANGES: dict[int, tuple[float, float]] = {
    1: (-1.57, 3.14),
    2: (-3.11, 0.26),
    3: (-1.57, 1.57),
    4: (-1.57, 3.14),
    7: (-1.57, 0.35),
    8: (-1.57, 1.57),
    9: (-2.45, 0.18),
    10: (-3.14, 3.14),
    15: (-3.14, 3.14),
}


@dataclass(frozen=True)
class DefaultSpec:
    """How a default set is made: SkyAI's layout and size (docs/algorithms.md §1)."""

    kind: Literal["grid", "bubble"]
    size: int | tuple[int, ...]  # bubble count, or grid levels
    with_qy: bool = False
    seed: int = 0


DEFAULT_SPECS: dict[int, DefaultSpec] = {
    3: DefaultSpec("bubble", 60, seed=3),  # like ngnet_bq3dof60
    4: DefaultSpec("grid", (4, 4, 4, 4)),  # like ngnet_4asym_g4
    5: DefaultSpec("bubble", 300, seed=5),  # like ngnet_bq01
    6: DefaultSpec("bubble", 300, with_qy=True, seed=6),  # like ngnet_bq6dof01
    7: DefaultSpec("bubble", 600, with_qy=True, seed=7),  # like ngnet_bq7dof04
}
#: Configurations without a default set (the paper's footnote 2: 16-DoF).
NO_DEFAULT = frozenset({16})


def default_dims_and_bounds(d: int) -> tuple[np.ndarray, np.ndarray]:
    """The state dims a default set reads (qy for 6/7-DoF, then C_p) and their centre bounds."""
    cp = dof_config(d).cp
    dims = list(range(cp.start, cp.stop))
    bounds = [JOINT_RANGES[j] for j in STATE_JOINTS[d]]
    if DEFAULT_SPECS[d].with_qy:
        dims = [QY_STATE_INDEX, *dims]
        bounds = [QY_RANGE, *bounds]
    return np.array(dims), np.array(bounds, dtype=float)


def build_default_bfset(d: int) -> NGnet | None:
    """Generate (not load) the default set of the d-DoF configuration; None for 16-DoF."""
    if d in NO_DEFAULT:
        return None
    if d not in DEFAULT_SPECS:
        raise ValueError(f"no BF-set specification for {d}-DoF")
    spec = DEFAULT_SPECS[d]
    dims, bounds = default_dims_and_bounds(d)
    if spec.kind == "grid":
        assert isinstance(spec.size, tuple)  # levels per dimension
        return grid(spec.size, bounds, dims=dims)
    assert isinstance(spec.size, int)  # the bubble count
    return bubble(spec.size, bounds, seed=spec.seed, dims=dims)


def default_bfset_path(d: int, directory: Path = DATA_DIR) -> Path:
    return Path(directory) / f"ngnet_{d}dof.npz"


def generate_default_bfsets(
    outdir: Path | str = DATA_DIR, verbose: bool = False
) -> dict[int, Path]:
    """Generate every default set and write it as ``ngnet_<d>dof.npz`` into ``outdir``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    written = {}
    for d in DEFAULT_SPECS:
        start = time.perf_counter()
        net = build_default_bfset(d)
        assert net is not None
        path = default_bfset_path(d, outdir)
        arrays: dict[str, Any] = net.state_dict()
        np.savez_compressed(path, **arrays)
        written[d] = path
        if verbose and net.inv_sigma_diag is not None:
            sigma = 1.0 / np.sqrt(net.inv_sigma_diag.min(axis=0))
            print(
                f"{d}-DoF: K={net.K}, sigma={np.unique(sigma.round(5)).tolist()}, "
                f"{time.perf_counter() - start:.1f} s -> {path}"
            )
    return written


@cache
def default_bfset(d: int) -> NGnet | None:
    """The stored default BF set of the d-DoF configuration (None for 16-DoF, footnote 2)."""
    if d in NO_DEFAULT:
        return None
    path = default_bfset_path(d)
    if d not in DEFAULT_SPECS:
        raise ValueError(f"no default BF set for {d}-DoF")
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `python -m lsf.learners.bfsets`")
    with np.load(path) as data:
        return NGnet.from_state_dict({k: data[k] for k in data.files})


def _main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=generate_default_bfsets.__doc__)
    parser.add_argument("outdir", nargs="?", default=str(DATA_DIR))
    args = parser.parse_args(argv)
    start = time.perf_counter()
    generate_default_bfsets(args.outdir, verbose=True)
    print(f"done in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    _main()
